"""Helpers shared by the lab's tests (not a test module)."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from typing import Any

from fjmpc_lab.app.infra.viser_adapter import handle_id


def wait(cond: Callable[[], object], timeout: float = 20.0, step: float = 0.02) -> float:
    """Poll ``cond`` until it is true; returns the seconds it took, or fails after ``timeout`` [s]."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return time.monotonic() - t0
        time.sleep(step)
    raise AssertionError("condition not met in time")


def pick(rc: Any, handle: Any, value: Any) -> None:
    """Send ``value`` for the GUI element ``handle`` from the raw client ``rc``, as a browser would."""
    rc.send_gui_value(handle_id(handle), value)


def stop_process(p: subprocess.Popen) -> None:
    """Stop a server started as a subprocess: SIGTERM, then SIGKILL if it has not ended in 30 s."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
