"""Helpers shared by the lab's tests (not a test module)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait(cond: Callable[[], object], timeout: float = 20.0, step: float = 0.02) -> float:
    """Poll ``cond`` until it is true; returns the seconds it took, or fails after ``timeout`` [s]."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return time.monotonic() - t0
        time.sleep(step)
    raise AssertionError("condition not met in time")
