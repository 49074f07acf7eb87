"""The control panel of one session: folders of labelled inputs bound to a ``LabSession``.

Every input's callback hands the raw client value to ``LabSession.set_value``, which
validates it (type, finiteness, range, buildable controller) before anything changes. A
refused value raises a notification in that browser and the input is put back to the
session's value; the loop keeps running. Values set from code (``client is None``) are
the panel refreshing itself and are ignored.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any

import viser

from fjmpc_lab.app.session import LabSession
from fjmpc_lab.app.specs import CONTROLS, USES, format_weights
from fjmpc_lab.errors import FjmpcLabError

_PRESETS = {"Table I gains of this controller": "table-i", "Paper defaults (joint + every Table I)": "paper"}
MAX_UPLOAD = 100_000  # largest parameter file accepted [B]


class ControlPanel:
    """Inputs for ``session`` in the current GUI container of ``client``.

    Attributes
    ----------
    inputs : dict
        Control name -> viser handle (``specs.CONTROLS`` names).
    refused : deque
        The last refusal messages sent to this client (newest last).
    """

    def __init__(self, client: viser.ClientHandle, session: LabSession, on_change: Callable[[], None]) -> None:
        self.client, self.session, self.on_change = client, session, on_change
        self.inputs: dict[str, Any] = {}
        self.refused: collections.deque[str] = collections.deque(maxlen=50)
        self._lock = threading.RLock()
        gui = client.gui
        with gui.add_folder("Run"):
            self._add("controller")
            self._add("reference")
            self._add("amplitude")
            self.pause = gui.add_button("Pause", hint="pause or resume the loop")
            self.pause.on_click(self._on_pause)
            self.reset = gui.add_button("Reset", hint="start over at rest at t = 0")
            self.reset.on_click(self._guard(lambda _e: session.reset()))
            self._add("speed")
            self._add("max_speed")
            self._add("safety")
        with gui.add_folder("Pendulum impact (Fig. 9)"):
            self.release = gui.add_button("Release pendulum", hint="it swings down and strikes the link")
            self.release.on_click(self._guard(lambda _e: session.release_pendulum()))
            self._add("m_p")
            self._add("release_angle")
        with gui.add_folder("Plant (eqs. 1–2)"):
            for name in ("K", "B", "M", "tau_max"):
                self._add(name)
        with gui.add_folder("SP torque loop"):
            self._add("gamma_rf")
            self._add("zeta_f")
        with gui.add_folder("Outer loop"):
            self._add("omega_n")
            self._add("zeta")
        with gui.add_folder("MPC"):
            for name in ("N_P", "N_C", "Q_y", "Q_u", "solver", "terminal_cost", "slow_inertia"):
                self._add(name)
        with gui.add_folder("Presets"):
            self.preset = gui.add_dropdown("Preset", tuple(_PRESETS), hint="Table I of the paper")
            self.apply_preset = gui.add_button("Apply preset")
            self.apply_preset.on_click(self._on_preset)
        with gui.add_folder("Data", expand_by_default=False):
            self.export = gui.add_button("Export run as CSV", hint="the kept history, as `fjmpc-lab run`")
            self.export.on_click(self._guard(self._on_export))
            self.save = gui.add_button("Save parameters (JSON)")
            self.save.on_click(self._guard(self._on_save))
            self.load = gui.add_upload_button("Load parameters (JSON)", mime_type="application/json")
            self.load.on_upload(self._guard(self._on_load))
        with gui.add_folder("View"):
            self._add("exaggeration")
        self.refresh()

    # ---- building ------------------------------------------------------------------------

    def _add(self, name: str) -> None:
        c, gui, value = CONTROLS[name], self.client.gui, self.session.value(name)
        h: Any
        if c.kind in ("float", "int"):
            cast = int if c.kind == "int" else float
            h = gui.add_slider(c.label, min=cast(c.lo), max=cast(c.hi), step=cast(c.step),
                               initial_value=cast(value), hint=c.hint)  # fmt: skip
        elif c.kind == "bool":
            h = gui.add_checkbox(c.label, initial_value=bool(value), hint=c.hint)
        elif c.kind == "choice":
            options = self.session.solvers if name == "solver" else c.choices
            h = gui.add_dropdown(c.label, options, initial_value=value, hint=c.hint)
        else:  # weights
            h = gui.add_text(c.label, initial_value=format_weights(value), hint=c.hint)
        self.inputs[name] = h

        def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # set from code: our own refresh
                return
            # callbacks run on a thread pool, possibly out of order: one at a time, each
            # reading the newest value, so the last value sent is the one that stays
            with self._lock:
                self._apply(name, h.value)

        h.on_update(on_update)

    # ---- applying ------------------------------------------------------------------------

    def _apply(self, name: str, raw: Any, *, from_input: bool = True) -> None:
        before = self._shown_values()
        try:
            self.session.set_value(name, raw)
        except FjmpcLabError as exc:
            self.refuse(str(exc))
            self.refresh((name,))  # put this input back to the session's value
        except Exception as exc:  # anything else must not escape into viser's pool either
            self.refuse(f"{name}: {type(exc).__name__}: {exc}")
            self.refresh((name,))
        else:
            # show only what the change changed elsewhere (a controller's gains, a reference's
            # amplitude): rewriting an untouched input could clobber a value still in flight
            after = self._shown_values()
            skip = name if from_input else None  # the input that sent it already shows it
            self.refresh(tuple(n for n in after if n != skip and after[n] != before[n]))
        self.on_change()

    def _shown_values(self) -> dict[str, Any]:
        return {n: self.session.value(n) for n in self.inputs}

    def refuse(self, message: str) -> None:
        """Tell this client a value was refused (the session carries on unchanged)."""
        self.refused.append(message)
        self.client.add_notification("Value refused", message, auto_close_seconds=8.0, color="red")

    def _guard(self, fn: Callable[[Any], Any]) -> Callable[[Any], None]:
        def run(event: Any) -> None:
            with self._lock:
                self._run_guarded(fn, event)

        return run

    def _run_guarded(self, fn: Callable[[Any], Any], event: Any) -> None:
        try:
            fn(event)
        except FjmpcLabError as exc:
            self.refuse(str(exc))
        except Exception as exc:
            self.refuse(f"{type(exc).__name__}: {exc}")
        self.refresh()
        self.on_change()

    def refresh(self, names: tuple[str, ...] | None = None) -> None:
        """Show the session's values of ``names`` (all if None), and which gains are in use."""
        s = self.session
        uses = USES[s.controller_name]
        for name, h in self.inputs.items():
            if names is None or name in names:
                v = s.value(name)
                if CONTROLS[name].kind == "weights":
                    v = format_weights(v)
                if h.value != v:
                    h.value = v
            gain = name in USES["mpc-slow"] or name in USES["sp"]
            disabled = gain and name not in uses
            if h.disabled != disabled:
                h.disabled = disabled
        label = "Resume" if s.paused else "Pause"
        if self.pause.label != label:
            self.pause.label = label

    # ---- buttons -------------------------------------------------------------------------

    def _on_pause(self, _event: Any) -> None:
        with self._lock:
            self._apply("paused", not self.session.paused, from_input=False)

    def _on_preset(self, _event: Any) -> None:
        key = _PRESETS.get(self.preset.value)
        if key is None:
            self.refuse(f"unknown preset {self.preset.value!r}")
        else:
            self._guard(lambda _e: self.session.apply_preset(key))(None)

    def _on_export(self, _event: Any) -> None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.client.send_file_download(f"fjmpc_lab_run_{stamp}.csv", self.session.csv_bytes(), save_immediately=True)

    def _on_save(self, _event: Any) -> None:
        self.client.send_file_download("fjmpc_lab_parameters.json", self.session.to_json().encode(),
                                       save_immediately=True)  # fmt: skip

    def _on_load(self, _event: Any) -> None:
        f = self.load.value
        content = getattr(f, "content", b"")
        if not isinstance(content, bytes) or len(content) > MAX_UPLOAD:
            self.refuse(f"parameter file must be JSON of at most {MAX_UPLOAD} bytes")
            return
        self.session.load_json(content)
        self.client.add_notification("Parameters loaded", getattr(f, "name", "file"), auto_close_seconds=4.0)
