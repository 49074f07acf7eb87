"""The analysis maps of the lab, owned by the server: computed in worker processes, cached, rendered.

``AnalysisMaps`` is created and stopped by ``LabServer``: one worker *process* (spawned)
per kind of map ("validity", "feasibility"), so the maps' CPU work never holds the lab's
GIL, a long feasibility measurement does not delay a new validity map, and QP timings are
not disturbed by the lab's own threads. Each map is computed once per key
(``fjmpc_lab.analysis.live``), rendered once with matplotlib (no pyplot) in that process,
and kept (at most ``MAX_CACHED``); only the image and its small pixel maps cross to the
server, whose loop never waits for matplotlib. Moving the session's marker only paints a
few pixels into a copy of the rendered image. Other background jobs go through ``submit``
(the Analysis tab's sweeps: kind "sweep", one process for the whole server at a lowered
priority, so the sweeps of many tabs queue and never take more than one core).
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fjmpc_lab.analysis import live
from fjmpc_lab.analysis.feasibility import FeasibilityMap, border_line, outside_veil
from fjmpc_lab.analysis.validity import ValidityMap
from fjmpc_lab.app.infra.worker import ProcessWorker
from fjmpc_lab.engine.params import Gains, JointParams

MAX_CACHED = 32  #: rendered maps kept (oldest dropped first)
#: the maps' size [in] and resolution [dpi]: drawn for the ≈380 px of the side panel, where a
#: point is ≈1.4 px (text 9 pt ≈ 12 px; the 4.6 in figures at 100 dpi had ≈7 px text), at
#: twice that in pixels so viser's enlarged view (hover, ⤢) stays sharp
FIGSIZE, DPI = (3.8, 3.3), 200
FONT = 9  #: [pt] tick labels, axis labels, titles
_RENDERING = threading.Lock()  #: held while a map renders (the maps of two kinds finish in two threads)
log = logging.getLogger("fjmpc_lab.app")
#: niceness added to a kind's worker process: the live loops and the pages come first (a map
#: computed at normal priority took a core for 15 s as the first tab opened). The feasibility
#: map's solve times are thus those of what the live loops leave over.
NICE = {"sweep": 10, "validity": 5, "feasibility": 5}
ORPHAN_CHECK_S = 1.0  #: how often a worker process checks that its server is still there [s]

Compute = Callable[[tuple, JointParams, Gains], ValidityMap | FeasibilityMap]


class AnalysisMaps:
    """Cache, worker processes and waiters of the lab's maps and jobs; ``stop()`` ends every worker.

    One worker per kind ("validity", "feasibility", and the jobs of ``submit``, e.g. "sweep").

    Args:
        compute: the function that computes a map (``live.compute_data``; tests pass a
            smaller one).
        processes: run it in spawned processes (else in threads, e.g. for tests).
    """

    def __init__(self, compute: Compute = live.compute_data, *, processes: bool = True) -> None:
        self._compute = compute
        self._processes = processes
        self._lock = threading.RLock()
        self._cache: dict[tuple, RenderedMap] = {}
        self._pending: dict[tuple, Future] = {}
        self._pools: dict[str, Executor] = {}
        self._waiters: dict[tuple, dict[int, Callable[..., None]]] = {}  # key -> owner -> done
        self._failures: dict[tuple, int] = {}  # a map whose computation keeps failing is not retried forever
        self._asked: dict[tuple[int, str], tuple] = {}  # (owner, kind) -> the map it asked for last, while pending
        self._jobs = itertools.count()
        self._stopped = False

    def _executor(self, kind: str) -> Executor:
        pool = self._pools.get(kind)
        if pool is None:
            pool = None
            if self._processes:
                try:
                    start = (NICE.get(kind, 0), os.getpid())  # (its niceness, and the server it ends with)
                    pool = ProcessWorker(_worker_start, start, name=f"fjmpc-{kind}-feeder")
                except (OSError, ValueError):  # no process support here
                    pool = None
            if pool is None:
                pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"fjmpc-{kind}")
            self._pools[kind] = pool
        return pool

    def _run(self, kind: str, fn: Callable[..., Any], *args: Any) -> Future:
        """``fn(*args)`` on the worker of ``kind`` (the caller holds the lock)."""
        try:
            return self._executor(kind).submit(fn, *args)
        except RuntimeError:  # a broken pool (BrokenProcessPool is one): start afresh, in a thread
            self._processes = False  # a process that died once (or could not start) would again
            self._pools.pop(kind, None)
            return self._executor(kind).submit(fn, *args)

    def submit(
        self,
        kind: str,
        fn: Callable[..., Any],
        *args: Any,
        owner: int = 0,
        done: Callable[[Future], None] | None = None,
    ) -> Future:
        """Run ``fn(*args)`` on the worker process of ``kind`` (jobs of one kind queue on it).

        ``fn`` and ``args`` must pickle (a module-level function). ``done(future)`` (one waiter,
        of ``owner``, dropped by ``release(owner)``) is called from a pool thread when it ends;
        the future itself holds no reference to the waiter. Raises RuntimeError once stopped.
        """
        with self._lock:
            if self._stopped:
                raise RuntimeError("the analysis workers are stopped")
            fut = self._run(kind, fn, *args)
            key = ("job", kind, next(self._jobs))
            if done is not None:
                self._waiters[key] = {owner: done}
        if done is not None:
            fut.add_done_callback(partial(self._job_done, key))
        return fut

    def _job_done(self, key: tuple, fut: Future) -> None:
        with self._lock:
            waiters = list(self._waiters.pop(key, {}).values())
        for w in waiters:
            try:
                w(fut)
            except Exception:  # a closed client must not break the others
                pass

    def get_map(
        self, key: tuple, joint: JointParams, gains: Gains, *, owner: int = 0, done: Callable[[], None] | None = None
    ) -> RenderedMap | None:
        """The rendered map for ``key``, or None after queueing its computation; ``done``
        (one per ``owner``) is then called from a pool thread once it is ready."""
        with self._lock:
            if key in self._cache:
                return self._cache[key]
            if self._stopped or self._failures.get(key, 0) >= 2:
                return None
            last = self._asked.get((owner, key[0]))
            if last is not None and last != key:  # a newer request replaces the owner's queued one
                self._withdraw(owner, last)
            self._asked[(owner, key[0])] = key
            if done is not None:  # first: a map that is done at once is stored (and its waiters told) below
                self._waiters.setdefault(key, {})[owner] = done
            if key not in self._pending:
                fut = self._run(key[0], computed_and_rendered, self._compute, key, joint, gains)
                self._pending[key] = fut
                fut.add_done_callback(partial(self._store, key))
        return None

    def _withdraw(self, owner: int, key: tuple) -> None:
        """``owner`` no longer waits for ``key``; a map nobody waits for that has not started is
        dropped from the queue (the caller holds the lock). So a tab that asks for map after map
        (a slider dragged across ω_n) has at most one queued and one computing, and another tab's
        map waits for those, not for all it asked for."""
        waiters = self._waiters.get(key)
        if waiters is not None:
            waiters.pop(owner, None)
        if self._asked.get((owner, key[0])) == key:
            del self._asked[(owner, key[0])]
        if not waiters and key in self._pending and key not in self._asked.values():
            if self._pending[key].cancel():  # (False once it runs: then it is cached when done)
                del self._pending[key]
                self._waiters.pop(key, None)

    def _store(self, key: tuple, fut: Future) -> None:
        if fut.cancelled():  # withdrawn before it started (``_withdraw``): not a failure
            return
        rendered = None
        exc = fut.exception()
        if exc is None:
            rendered = fut.result()
        elif not self._stopped:  # a failed computation or render is a failed map: its waiters are told all the same
            log.error("the map %s failed: %s", key[0], f"{type(exc).__name__}: {exc}"[:200])
        with self._lock:
            if rendered is None:
                self._failures[key] = self._failures.get(key, 0) + 1
            if self._pending.get(key) is fut:
                del self._pending[key]
            for asker in [a for a, k in self._asked.items() if k == key]:
                del self._asked[asker]
            waiters = list(self._waiters.pop(key, {}).values())
            if rendered is not None:
                self._cache[key] = rendered
                while len(self._cache) > MAX_CACHED:
                    self._cache.pop(next(iter(self._cache)))
        for w in waiters:
            try:
                w()
            except Exception:  # a closed client must not break the others
                pass

    def forget(self, key: tuple) -> None:
        """Drop a cached map (e.g. to re-measure feasibility)."""
        with self._lock:
            self._cache.pop(key, None)

    def release(self, owner: int) -> None:
        """Drop every waiter of ``owner`` (its tab closed): nothing keeps the tab reachable."""
        with self._lock:
            for asker in [a for a in self._asked if a[0] == owner]:
                self._withdraw(owner, self._asked[asker])
            for waiters in self._waiters.values():
                waiters.pop(owner, None)

    def waiting(self, owner: int | None = None) -> int:
        """Waiters registered now, of ``owner`` or of all (a closed tab must leave none)."""
        with self._lock:
            return sum(len(w) if owner is None else int(owner in w) for w in self._waiters.values())

    def stop(self) -> None:
        """Stop every worker now (pending maps and jobs are dropped, worker processes terminated)."""
        with self._lock:
            self._stopped = True
            pools = list(self._pools.values())
            self._pools.clear()
            self._pending.clear()
            self._waiters.clear()
            self._asked.clear()
        for pool in pools:
            pool.shutdown(wait=True, cancel_futures=True)


def _worker_start(nice: int, server: int) -> None:
    """A worker process's initializer: run ``nice`` steps below the lab (POSIX; else nothing),
    and end when the server process ``server`` is gone (killed, not stopped: a pool worker
    waits on its queue for ever, and two orphans hold each other's pipe ends open)."""
    if nice:
        try:
            os.nice(nice)
        except (AttributeError, OSError):
            pass
    threading.Thread(target=_exit_with, args=(server,), name="fjmpc-orphan-watch", daemon=True).start()


def _exit_with(server: int, period: float = ORPHAN_CHECK_S) -> None:
    while os.getppid() == server:
        time.sleep(period)
    os._exit(0)


def placeholder(shape: tuple[int, int] = (120, 460)) -> np.ndarray:
    """A light grey frame of ``shape`` (rows, columns) pixels, shown until an image is ready."""
    img = np.full(shape + (3,), 245, np.uint8)
    img[:2], img[-2:], img[:, :2], img[:, -2:] = 200, 200, 200, 200
    return img


def render(data: ValidityMap | FeasibilityMap) -> RenderedMap:
    """Render a map once (matplotlib, no pyplot)."""
    if isinstance(data, ValidityMap):
        return RenderedMap.of_validity(data)
    return RenderedMap.of_feasibility(data)


@dataclass
class RenderedMap:
    """A rendered map: RGB pixels, and per panel a function data → pixel (row, col)."""

    rgb: np.ndarray
    to_pixel: list[Callable[[float, float], tuple[float, float]]]
    data: object
    lookup: Callable[[float, float], str] | None = None
    parts: dict[str, RenderedMap] = field(default_factory=dict)  #: one map per MPC structure (feasibility)

    def marked(self, points: list[tuple[float, float]]) -> np.ndarray:
        """Copy of the image with a ring-and-cross marker at each panel's point (x, y)."""
        img = self.rgb.copy()
        for to_px, (x, y) in zip(self.to_pixel, points, strict=True):
            r, c = to_px(x, y)
            _paint_marker(img, int(round(r)), int(round(c)), radius=7 * DPI // 100)
        return img

    @classmethod
    def of_validity(cls, vm: ValidityMap) -> RenderedMap:
        fig = Figure(figsize=FIGSIZE, dpi=DPI)
        ax = fig.add_subplot()
        KK, GG = np.meshgrid(vm.K, vm.gamma_rf)
        err = np.log10(np.clip(vm.mean_abs_error[0], 1e-3, 1e2))
        im = ax.pcolormesh(KK, GG, err, cmap="magma_r", vmin=-3, vmax=1, shading="auto")
        ax.contour(KK, GG, np.minimum(vm.mean_abs_error[0], 10.0), levels=[vm.threshold], colors="c", linewidths=2)
        ax.contour(KK, GG, vm.stable[0].astype(float), levels=[0.5], colors="w", linestyles="--", linewidths=1)
        ax.contour(KK, GG, vm.separated[0].astype(float), levels=[0.5], colors="w", linestyles=":", linewidths=1)
        ax.set_xscale("log")
        ax.set_xlabel("K [N·m/rad]", fontsize=FONT)
        ax.set_ylabel("γ_rf", fontsize=FONT)
        ax.tick_params(labelsize=FONT)
        title = (
            f"SP validity, ω_n = {vm.omega_n[0]:g} rad/s\n"
            f"cyan: mean |e| = {vm.threshold:g} rad\nwhite --: stability, ··: separation"
        )
        ax.set_title(title, fontsize=FONT)
        bar = fig.colorbar(im, ax=ax)
        bar.set_label("log10 mean |e| [rad]", fontsize=FONT)
        bar.ax.tick_params(labelsize=FONT)
        fig.tight_layout()
        rgb, px = _render(fig, [ax])
        box = (float(vm.K[0]), float(vm.K[-1]), float(vm.gamma_rf[0]), float(vm.gamma_rf[-1]))
        return cls(rgb, [_Clamped(px[0], box)], vm, _ValidityLookup(vm, box))

    @classmethod
    def of_feasibility(cls, fm: FeasibilityMap) -> RenderedMap:
        """One readable map per MPC structure (``parts``, with a colour bar each); the map
        itself is the first structure's."""
        ok = fm.feasible()
        xs, ys = np.arange(len(fm.N_C)), np.arange(len(fm.N_P))
        lookup = _FeasibilityLookup(fm)
        maps: dict[str, RenderedMap] = {}
        for s, name in enumerate(fm.structures):
            fig = Figure(figsize=FIGSIZE, dpi=DPI)
            ax = fig.add_subplot()
            im = ax.imshow(
                np.log10(fm.p99[s, 0] * 1e6), origin="lower", cmap="viridis", aspect="auto", vmin=0.5, vmax=4.0
            )
            top = fm.border(s, 0).astype(float)  # every cell inside is feasible
            ax.imshow(outside_veil(top, ok.shape[2:]), origin="lower", aspect="auto")  # outside: faded
            ax.plot(*border_line(top), color="r", lw=2)
            late = np.isfinite(fm.p99[s, 0]) & ~ok[s, 0]  # measured and over the limit: crossed
            for a, b in zip(*np.nonzero(late), strict=True):
                ax.plot(b, a, "x", color="w", ms=5, mew=1.2)
            ax.set_xticks(xs, [str(n) for n in fm.N_C], fontsize=FONT)  # labels as matplotlib would print them
            ax.set_yticks(ys, [str(n) for n in fm.N_P], fontsize=FONT)
            ax.set_xlabel("control horizon N_C [steps]", fontsize=FONT)
            ax.set_ylabel("prediction horizon N_P [steps]", fontsize=FONT)
            limit = f"{fm.margin * fm.Ts * 1e3:g} ms"
            ax.set_title(f"{name}: p99 QP time, {fm.solvers[0]}\nred: all ≤ {limit} inside; ×: over it", fontsize=FONT)
            bar = fig.colorbar(im, ax=ax)
            bar.set_label("log10 p99 QP [µs] (3 = 1 ms)", fontsize=FONT)
            bar.ax.tick_params(labelsize=FONT)
            fig.tight_layout()
            rgb, px = _render(fig, [ax])
            maps[name] = cls(rgb, [_OnGrid(px[0], tuple(fm.N_C), tuple(fm.N_P))], fm, lookup)
        first = maps[fm.structures[0]]
        return cls(first.rgb, first.to_pixel, fm, lookup, maps)


def _render(fig: Figure, axes: list) -> tuple[np.ndarray, list[_DataToPixel]]:
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return rgb, [_DataToPixel(ax.transData.frozen(), rgb.shape[0]) for ax in axes]


# A rendered map crosses from the worker process that drew it: what maps its data to pixels
# and what reads it out are small picklable callables, not closures.


@dataclass(frozen=True)
class _DataToPixel:
    """Data (x, y) → pixel (row, col) through an axes' frozen transform, in an image ``h`` rows high."""

    trans: Any
    h: int

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        X, Y = self.trans.transform((x, y))
        return self.h - Y, X


@dataclass(frozen=True)
class _Clamped:
    """``f`` of the point moved into the box (x_lo, x_hi, y_lo, y_hi): a marker stays on the map."""

    f: _DataToPixel
    box: tuple[float, float, float, float]

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        x_lo, x_hi, y_lo, y_hi = self.box
        return self.f(min(max(x, x_lo), x_hi), min(max(y, y_lo), y_hi))


@dataclass(frozen=True)
class _OnGrid:
    """``f`` at the fractional cell of (N_P, N_C) on the feasibility map's log-spaced grids."""

    f: _DataToPixel
    N_C: tuple[int, ...]
    N_P: tuple[int, ...]

    @staticmethod
    def index(v: float, grid: tuple[int, ...]) -> float:
        return float(np.interp(np.log(max(v, 1e-9)), np.log(grid), np.arange(len(grid))))

    def __call__(self, npv: float, ncv: float) -> tuple[float, float]:
        return self.f(self.index(ncv, self.N_C), self.index(npv, self.N_P))


@dataclass(frozen=True)
class _ValidityLookup:
    """The validity map's words for the nearest grid point to (K, γ_rf)."""

    vm: ValidityMap
    box: tuple[float, float, float, float]

    def __call__(self, K: float, gamma: float) -> str:
        vm, (x_lo, x_hi, y_lo, y_hi) = self.vm, self.box
        k = int(np.argmin(np.abs(np.log(vm.K) - np.log(K))))
        g = int(np.argmin(np.abs(vm.gamma_rf - gamma)))
        e = vm.mean_abs_error[0, g, k]
        where = "" if x_lo <= K <= x_hi and y_lo <= gamma <= y_hi else " (outside the map: nearest edge)"
        verdict = "invalid" if e > vm.threshold else "valid"
        return f"simulated mean |e| ≈ {e:.3g} rad → SP {verdict} (nearest grid point{where})"


@dataclass(frozen=True)
class _FeasibilityLookup:
    """The feasibility map's p99 QP times at the nearest (N_P, N_C), every structure."""

    fm: FeasibilityMap

    def __call__(self, N_P: float, N_C: float) -> str:
        fm = self.fm
        a = int(np.argmin(np.abs(np.log(fm.N_P) - np.log(N_P))))
        b = int(np.argmin(np.abs(np.log(fm.N_C) - np.log(N_C))))
        parts = []
        for s, st in enumerate(fm.structures):
            v = fm.p99[s, 0, a, b]
            parts.append(f"{st} {v * 1e6:.0f} µs" if np.isfinite(v) else f"{st} –")
        return f"p99 QP at N_P={fm.N_P[a]}, N_C={fm.N_C[b]} (nearest): " + ", ".join(parts)


def computed_and_rendered(compute: Compute, key: tuple, joint: JointParams, gains: Gains) -> RenderedMap:
    """A map computed and rendered where it runs (the kind's worker process): the server's
    process never draws a map, whose matplotlib layout held its GIL 0.1-0.25 s each time."""
    with _RENDERING:  # matplotlib's text parser is not thread-safe (the thread pool's fallback)
        return render(compute(key, joint, gains))


def _paint_marker(img: np.ndarray, r: int, c: int, radius: int = 7) -> None:
    h, w = img.shape[:2]
    rr, cc = np.ogrid[-radius - 2 : radius + 3, -radius - 2 : radius + 3]
    d = np.sqrt(rr**2 + cc**2)
    ring = (d >= radius - 1.5) & (d <= radius + 1.0)
    halo = (d >= radius - 3.0) & (d <= radius + 2.5)
    cross = ((np.abs(rr) <= 0) | (np.abs(cc) <= 0)) & (d <= radius - 3)
    for mask, color in ((halo, (255, 255, 255)), (ring, (0, 200, 0)), (cross, (0, 200, 0))):
        ys, xs = np.nonzero(mask)
        ys, xs = ys + r - radius - 2, xs + c - radius - 2
        keep = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
        img[ys[keep], xs[keep]] = color


__all__ = ["AnalysisMaps", "RenderedMap", "placeholder", "render"]
