"""Cached, coarse analysis maps for the lab, rendered to RGB arrays with a movable marker.

The lab's "Analysis" tab (``fjmpc_lab.app.analysis_tab``) shows the SP validity map for the
session's outer-loop settings and the real-time feasibility map, each with the session's
current point marked. Computing a map takes ~0.3 s (validity, 24 × 24 points for one ω_n)
to a few seconds (feasibility, default solver), so maps are computed off the control loop
in shared worker processes (one per kind of map), cached per key, and rendered once; moving the marker only
paints a few pixels into a copy of the rendered image (no matplotlib call).

No UI imports here (DESIGN.md §2: the analysis never imports the UI).
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fjmpc_lab.analysis.feasibility import STRUCTURES, FeasibilityMap, feasibility_map
from fjmpc_lab.analysis.validity import ValidityMap, validity_map
from fjmpc_lab.params import Gains, JointParams

LIVE_K = np.geomspace(30.0, 1e4, 24)  #: coarse stiffness axis [N·m/rad]
LIVE_GAMMA = np.linspace(1.0, 10.0, 24)  #: coarse shaping axis
LIVE_N_P = (10, 20, 50, 100, 200, 400)
LIVE_N_C = (1, 2, 5, 10, 20, 50, 100, 200)

_lock = threading.RLock()
_cache: dict[tuple, object] = {}
_pending: dict[tuple, Future] = {}
_pools: dict[str, Executor] = {}


def _executor(kind: str) -> Executor:
    """One worker *process* (spawned) per kind of map ("validity", "feasibility"): the maps'
    CPU work never holds the lab's GIL, a long feasibility measurement does not delay a new
    validity map, and the QP timings are not disturbed by the lab's own threads. A thread
    if processes are not available."""
    with _lock:
        pool = _pools.get(kind)
        if pool is None:
            try:
                pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
                if not _pools:  # before concurrent.futures' own exit hook joins the workers
                    threading._register_atexit(shutdown)  # type: ignore[attr-defined]
            except (OSError, ValueError, AttributeError):  # no process support here
                pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"fjmpc-{kind}")
            _pools[kind] = pool
        return pool


def shutdown() -> None:
    """Stop the workers now (pending maps are dropped); the next request starts new ones."""
    with _lock:
        pools = list(_pools.values())
        _pools.clear()
        _pending.clear()
        _waiters.clear()
    for pool in pools:
        procs = list((getattr(pool, "_processes", None) or {}).values())  # a running map blocks shutdown
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()


def validity_key(joint: JointParams, gains: Gains) -> tuple:
    """What the coarse validity map depends on (not K, γ_rf: they are its axes)."""
    return ("validity", joint.M, joint.B, joint.tau_max, joint.Ts, joint.d_q, joint.d_theta,
            gains.omega_n, gains.zeta, gains.zeta_f)  # fmt: skip


def feasibility_key(joint: JointParams, gains: Gains) -> tuple:
    """What the coarse feasibility map depends on: the solver and the period."""
    return ("feasibility", gains.solver, joint.Ts)


def compute_data(key: tuple, joint: JointParams, gains: Gains) -> ValidityMap | FeasibilityMap:
    """The coarse map behind ``key`` (runs in the worker process)."""
    import warnings

    j = replace(joint, mgl=0.0)  # the batch map needs the linear joint (gravity ignored)
    if key[0] == "validity":
        return validity_map(LIVE_K, LIVE_GAMMA, (gains.omega_n,), joint=j, zeta=gains.zeta, zeta_f=gains.zeta_f)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return feasibility_map(STRUCTURES, LIVE_N_P, LIVE_N_C, (gains.solver,), joint=j,
                               record_steps=60, budget_s=0.01, min_samples=10)  # fmt: skip


def render(data: ValidityMap | FeasibilityMap) -> RenderedMap:
    """Render a map once (matplotlib, no pyplot)."""
    if isinstance(data, ValidityMap):
        return RenderedMap.of_validity(data)
    return RenderedMap.of_feasibility(data)


def get_map(key: tuple, joint: JointParams, gains: Gains, done: Callable[[], None] | None = None) -> RenderedMap | None:
    """The cached rendered map for ``key``, or None after queueing its computation
    (``done`` is then called from a worker thread once it is ready)."""
    with _lock:
        if key in _cache:
            return _cache[key]  # type: ignore[return-value]
        fut = _pending.get(key)
        if fut is None:
            try:
                fut = _executor(key[0]).submit(compute_data, key, joint, gains)
            except RuntimeError:  # a broken or shut-down pool (BrokenProcessPool is one): start afresh
                _pools.pop(key[0], None)
                fut = _executor(key[0]).submit(compute_data, key, joint, gains)
            _pending[key] = fut
            fut.add_done_callback(partial(_store, key))
        waiters = _waiters.setdefault(key, [])
        if done is not None and done not in waiters:
            waiters.append(done)
    return None


_waiters: dict[tuple, list[Callable[[], None]]] = {}


def _store(key: tuple, fut: Future) -> None:
    rendered = None
    if not fut.cancelled() and fut.exception() is None:
        rendered = render(fut.result())
    with _lock:
        _pending.pop(key, None)
        waiters = _waiters.pop(key, [])
        if rendered is not None:
            _cache[key] = rendered
            while len(_cache) > 32:  # bounded: drop the oldest
                _cache.pop(next(iter(_cache)))
    for w in waiters:
        try:
            w()
        except Exception:  # a closed client must not break the others
            pass


def forget(key: tuple) -> None:
    """Drop a cached map (e.g. to re-measure feasibility)."""
    with _lock:
        _cache.pop(key, None)


_ToPixel = Callable[[float, float], tuple[float, float]]  #: data (x, y) → pixel (row, col) of one panel


@dataclass
class RenderedMap:
    """A rendered map: RGB pixels, and per panel a function data → pixel (row, col)."""

    rgb: np.ndarray
    to_pixel: list[Callable[[float, float], tuple[float, float]]]
    data: object
    lookup: Callable[[float, float], str] | None = None

    def marked(self, points: list[tuple[float, float]]) -> np.ndarray:
        """Copy of the image with a ring-and-cross marker at each panel's point (x, y)."""
        img = self.rgb.copy()
        for to_px, (x, y) in zip(self.to_pixel, points, strict=True):
            r, c = to_px(x, y)
            _paint_marker(img, int(round(r)), int(round(c)))
        return img

    @classmethod
    def of_validity(cls, vm: ValidityMap) -> RenderedMap:
        fig = Figure(figsize=(4.6, 3.6), dpi=100)
        ax = fig.add_subplot()
        KK, GG = np.meshgrid(vm.K, vm.gamma_rf)
        err = np.log10(np.clip(vm.mean_abs_error[0], 1e-3, 1e2))
        im = ax.pcolormesh(KK, GG, err, cmap="magma_r", vmin=-3, vmax=1, shading="auto")
        ax.contour(KK, GG, np.minimum(vm.mean_abs_error[0], 10.0), levels=[vm.threshold], colors="c", linewidths=2)
        ax.contour(KK, GG, vm.stable[0].astype(float), levels=[0.5], colors="w", linestyles="--", linewidths=1)
        ax.contour(KK, GG, vm.separated[0].astype(float), levels=[0.5], colors="w", linestyles=":", linewidths=1)
        ax.set_xscale("log")
        ax.set_xlabel("K [N·m/rad]")
        ax.set_ylabel("γ_rf")
        title = f"SP validity, ω_n = {vm.omega_n[0]:g} rad/s\ncyan: mean|e| = 0.26 rad, --: stability, ··: separation"
        ax.set_title(title, fontsize=8)
        fig.colorbar(im, ax=ax, label="log10 mean |e| [rad]")
        fig.tight_layout()
        rgb, px = _render(fig, [ax])
        x_lo, x_hi, y_lo, y_hi = vm.K[0], vm.K[-1], vm.gamma_rf[0], vm.gamma_rf[-1]

        def to_px(x: float, y: float, f: Callable = px[0]) -> tuple[float, float]:
            return f(min(max(x, x_lo), x_hi), min(max(y, y_lo), y_hi))

        def lookup(K: float, gamma: float) -> str:
            k = int(np.argmin(np.abs(np.log(vm.K) - np.log(K))))
            g = int(np.argmin(np.abs(vm.gamma_rf - gamma)))
            e = vm.mean_abs_error[0, g, k]
            where = "" if x_lo <= K <= x_hi and y_lo <= gamma <= y_hi else " (outside the map: nearest edge)"
            verdict = "invalid" if e > vm.threshold else "valid"
            return f"simulated mean |e| ≈ {e:.3g} rad → SP {verdict} (nearest grid point{where})"

        return cls(rgb, [to_px], vm, lookup)

    @classmethod
    def of_feasibility(cls, fm: FeasibilityMap) -> RenderedMap:
        n = len(fm.structures)
        fig = Figure(figsize=(3.0 * n, 3.2), dpi=100)
        axes = [fig.add_subplot(1, n, i + 1) for i in range(n)]
        ok = fm.feasible()
        xs, ys = np.arange(len(fm.N_C)), np.arange(len(fm.N_P))
        for s, ax in enumerate(axes):
            img = np.log10(fm.p99[s, 0] * 1e6)
            ax.imshow(img, origin="lower", cmap="viridis", aspect="auto", vmin=0.5, vmax=4.0)
            top = np.array([np.max(np.flatnonzero(ok[s, 0, a]), initial=-1) for a in ys], float)
            ax.step(top + 0.5, ys, where="mid", color="r", lw=2)
            ax.set_xticks(xs, [str(n) for n in fm.N_C], fontsize=6)  # labels as matplotlib would print them
            ax.set_yticks(ys, [str(n) for n in fm.N_P], fontsize=6)
            ax.set_xlabel("N_C", fontsize=7)
            ax.set_ylabel("N_P", fontsize=7)
            ax.set_title(f"{fm.structures[s]}", fontsize=8)
        fig.suptitle(f"p99 QP time, {fm.solvers[0]} (red: ≤ {fm.margin * fm.Ts * 1e3:g} ms border)", fontsize=8)
        fig.tight_layout()
        rgb, px = _render(fig, axes)

        def index(v: float, grid: tuple[int, ...]) -> float:
            return float(np.interp(np.log(max(v, 1e-9)), np.log(grid), np.arange(len(grid))))

        def panel(f: _ToPixel) -> _ToPixel:
            def to_px(npv: float, ncv: float) -> tuple[float, float]:
                return f(index(ncv, fm.N_C), index(npv, fm.N_P))

            return to_px

        to_pixel = [panel(f) for f in px]

        def lookup(N_P: float, N_C: float) -> str:
            a = int(np.argmin(np.abs(np.log(fm.N_P) - np.log(N_P))))
            b = int(np.argmin(np.abs(np.log(fm.N_C) - np.log(N_C))))
            parts = []
            for s, st in enumerate(fm.structures):
                v = fm.p99[s, 0, a, b]
                parts.append(f"{st} {v * 1e6:.0f} µs" if np.isfinite(v) else f"{st} –")
            return f"p99 QP at N_P={fm.N_P[a]}, N_C={fm.N_C[b]} (nearest): " + ", ".join(parts)

        return cls(rgb, to_pixel, fm, lookup)


def _render(fig: Figure, axes: list) -> tuple[np.ndarray, list[_ToPixel]]:
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    h = rgb.shape[0]
    px: list[_ToPixel] = []
    for ax in axes:
        trans = ax.transData.frozen()

        def f(x: float, y: float, trans=trans) -> tuple[float, float]:  # noqa: ANN001
            X, Y = trans.transform((x, y))
            return h - Y, X

        px.append(f)
    return rgb, px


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


__all__ = ["LIVE_GAMMA", "LIVE_K", "LIVE_N_C", "LIVE_N_P", "RenderedMap", "compute_data", "feasibility_key",
           "forget", "get_map", "render", "shutdown", "validity_key"]  # fmt: skip
