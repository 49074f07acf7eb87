"""The lab server's heap: when the garbage collector runs, and freed memory going back to the OS.

With 100 sessions (``fjmpc-lab bench --sessions 100``) CPython's default policy took 3.5 s
of every 20 s of the one core that steps the sessions and builds and sends their frames:
17 full collections of about 120 ms each, which scanned every tab's objects again though
they live as long as the tab, and 2,000 young ones, which promoted the frames' messages
(alive until sent) to be scanned again later. The policy here (1.3 s of 20 s):

- a tab's objects, once it is built, go to the permanent generation (``gc.freeze``), which
  no collection scans;
- a young collection every ``YOUNG`` allocations of containers, not 700;
- after tabs closed, one full collection of everything (their reference cycles are freed)
  and the freed heap handed back to the OS, at most every ``TRIM_S`` (the server's hook).
"""

from __future__ import annotations

import ctypes
import gc

YOUNG = 20_000  #: container allocations between young collections (CPython's default: 700)


def release_memory() -> None:
    """Hand freed heap back to the OS (glibc keeps it per thread arena: RSS grew by
    hundreds of MB over thousands of closed tabs although nothing was reachable)."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to do
        pass


class Heap:
    """The collector's policy while a server runs (process-wide; ``stop`` restores it)."""

    def __init__(self) -> None:
        self._threshold = gc.get_threshold()

    def start(self) -> None:
        """What exists now lives as long as the server: out of the collections' scans."""
        gc.collect()
        gc.freeze()
        gc.set_threshold(YOUNG, *self._threshold[1:])

    def settle(self) -> None:
        """A tab was built: its objects (and all others alive now) are no longer scanned."""
        gc.freeze()

    def trim(self) -> None:
        """Tabs closed: collect everything once (frozen cycles included), then give memory back."""
        gc.unfreeze()
        gc.collect()
        gc.freeze()
        release_memory()

    def stop(self) -> None:
        """Restore the collector as it was, every object scanned again."""
        gc.unfreeze()
        gc.set_threshold(*self._threshold)
