"""Cheap streaming updates of viser handles: several properties in one message.

Assigning ``handle.prop = value`` in viser 1.1 casts the value through its type hints
(≈200 µs for a uPlot data tuple) and sends one message per property. The lab streams
plots at 24 Hz and scene poses at 36 Hz for up to 30 sessions in one process, so here the
props are stored and queued as one update message directly. If the handle internals
differ (another viser version) it falls back to plain assignment, which is always right.
"""

from __future__ import annotations

from typing import Any

from viser import _messages

_fast_ok = True


def push(handle: Any, **props: Any) -> None:
    """Set ``props`` on a viser GUI or scene handle and send them in one message.

    Values must already have the wire types (float32 arrays for batched poses, float64
    arrays for uPlot data) and must not be mutated by the caller afterwards.
    """
    global _fast_ok
    if _fast_ok:
        try:
            impl = handle._impl
            for name, value in props.items():
                setattr(impl.props, name, value)
            if hasattr(impl, "gui_api"):
                impl.gui_api._websock_interface.queue_message(_messages.GuiUpdateMessage(impl.uuid, props))
            else:
                impl.api._queue_scene_message(_messages.SceneNodeUpdateMessage(impl.name, props))
            return
        except AttributeError:
            _fast_ok = False
    for name, value in props.items():
        setattr(handle, name, value)
