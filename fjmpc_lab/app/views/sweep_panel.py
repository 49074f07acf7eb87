"""The Analysis tab's "Sweep this setup" folder: a small grid around the session, as a heat map.

Run takes the session's setup as it is now (controller, joint, gains, reference and
amplitude, realism, safety envelope; read under ``session.lock``), varies one or two of
its parameters over a grid (``fjmpc_lab.runs.sweep``: each run from rest at t = 0, the
reference as ``fjmpc-lab run`` gives it) and shows the chosen metric: a heat map for two
axes, a line for one, the session's point marked, the runs the safety envelope stopped
hatched grey. Model parameters (K, B, M, …) move the controllers' model; the true plant
follows unless the session sets it apart (a model error, ``plant.*``).

The runs compute in the server's single "sweep" worker process (``AnalysisMaps.submit``,
lowered priority), rendered there too, so the lab's GIL and its 1 kHz loops are untouched.
A sweep goes there in slices of ``SLICE`` runs, the next queued when the last ends, so the
sweeps of several tabs take turns and a small one waits for slices, not for whole sweeps;
one sweep per tab at a time, at most ``MAX_COUNT`` values an axis, ``MAX_RUNS`` runs,
``MAX_DURATION`` seconds each. Inputs are checked raw at the server's gate (``validators``)
and again when Run is pressed (an axis changed after its bounds).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from fjmpc_lab.app.infra.maps import placeholder
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.engine.scenario import DISTURBANCE_NAMES, Scenario
from fjmpc_lab.engine.specs import SPECS, Spec, check, check_number, describe
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.batch import METRICS
from fjmpc_lab.runs.sweep import SWEEPABLE, parse_spec, run_chunk
from fjmpc_lab.runs.sweep import Spec as SweepSpec
from fjmpc_lab.session.controls import check_click, one_of

if TYPE_CHECKING:
    import viser

    from fjmpc_lab.app.infra.maps import AnalysisMaps
    from fjmpc_lab.session.lab_session import LabSession

MAX_COUNT = 12  #: values of one axis
MAX_RUNS = 144  #: runs of one sweep
MAX_DURATION = 20.0  #: simulated time of one run [s]
SLICE = 12  #: runs per job on the sweep worker (the tabs' sweeps take turns by slices)
#: the numeric parameters a sweep may vary (Ts and the disturbances': the sweep's runs have none)
AXES = tuple(n for n in SWEEPABLE if SPECS[n].kind in ("float", "int") and n != "Ts" and n not in DISTURBANCE_NAMES)
NONE = "none"
UNITS = {
    "steps": "steps",
    "pos_rmse": "rad",
    "vel_rmse": "rad/s",
    "max_abs_tau_m_cmd": "N·m",
    "overshoot_pct": "%",
    "settling_time_s": "s",
    "qp_solve_median_s": "s",
    "qp_solve_p99_s": "s",
    "qp_deadline_misses": "steps",
    "qp_failures": "steps",
    "safety_stop_t": "s",
}
_COUNT = Spec("int", 1, MAX_COUNT)
_DURATION = Spec("float", 0.0, MAX_DURATION, "s", lo_open=True)
_FINITE = Spec("float", -1e12, 1e12)


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _bound(field: str, axis: str, raw: Any) -> float | int:
    """``raw`` as a value of ``axis`` within the lab's range (its slider's, else the engine's)."""
    try:
        return check(axis, raw, lab=True)
    except ParameterError:
        got = raw if isinstance(raw, (int, float)) else str(raw)[:40]
        raise ParameterError(f"{field} ({axis})", describe(SPECS[axis], lab=True), got) from None


def _count(field: str, raw: Any) -> int:
    return int(check_number(field, raw, _COUNT))


def axis_values(axis: str, first: float, last: float, count: int) -> tuple[float | int, ...]:
    """``count`` values from ``first`` to ``last``, ascending; an integer axis's rounded, each once."""
    v = np.linspace(first, last, count)
    if SPECS[axis].kind == "int":
        return tuple(sorted({int(round(x)) for x in v}))
    return tuple(sorted(set(v.tolist())))


def _setup(scenario: Scenario) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the values of every sweepable name a run needs, as ``[set]``; every axis's value)."""
    fixed = {  # unset plant.*: the model's, per run; no pendulum, push or wall (the sweep's runs have none)
        n: v for n, v in scenario.settings().items() if n in SWEEPABLE and n not in DISTURBANCE_NAMES and v is not None
    }
    now = {n: fixed[n] if n in fixed else _unset(scenario, n) for n in AXES}
    return fixed, now


def _unset(scenario: Scenario, name: str) -> Any:
    """The value an unset (None) name stands for: a plant.* the model's, tau_stop the drive's τ_max."""
    return scenario.model.tau_max if name == "tau_stop" else getattr(scenario.model, name[6:])


def setup_values(session: LabSession) -> tuple[str, str, dict[str, Any], dict[str, Any]]:
    """The session's setup now, read under its lock: (controller, reference, the values of every
    sweepable name a run needs as ``[set]``, every axis's current value)."""
    with session.lock:
        sc = session.scenario
    return sc.controller, sc.reference, *_setup(sc)


@dataclass
class SweepOutcome:
    """A finished sweep: ``metric`` and ``status`` per grid point (axis 1 × axis 2), the image.

    Attributes:
        grid: each axis and its values, in order (the last varies fastest over ``status``).
        metric: the metric's name; ``values`` its value per point, shape (len(axis 1), len(axis 2)).
        status: per run ``ok``, ``safety stop at T s: reason`` or ``error: …``.
        rgb: the rendered figure; pid: the process that computed it; seconds: its compute time [s].
    """

    grid: dict[str, tuple[Any, ...]]
    metric: str
    values: np.ndarray
    status: list[str]
    rgb: np.ndarray
    pid: int
    seconds: float

    @property
    def stopped(self) -> int:
        return sum(s.startswith("safety stop") for s in self.status)

    @property
    def failed(self) -> int:
        return sum(s.startswith("error") for s in self.status)


def compute(spec: SweepSpec, now: dict[str, Any]) -> SweepOutcome:
    """Run every point of ``spec`` (one controller) and render it; ``now``: the session's point.

    Runs in the sweep worker process (module-level: it pickles).
    """
    rows, seconds = run_slice(spec, list(range(len(spec))))
    return finish(spec, rows, now, seconds)


def run_slice(spec: SweepSpec, ids: list[int]) -> tuple[dict[str, list[Any]], float]:
    """The runs ``ids`` of ``spec`` (a slice of a sweep) and their compute time [s]; in the worker."""
    t0 = time.perf_counter()
    rows = run_chunk(spec, ids)
    return rows, time.perf_counter() - t0


def finish(spec: SweepSpec, rows: dict[str, list[Any]], now: dict[str, Any], seconds: float) -> SweepOutcome:
    """A sweep's outcome from all its rows (in run order), rendered; in the worker."""
    metric = spec.metrics[0]
    shape = tuple(len(v) for v in spec.grid.values()) + ((1,) if len(spec.grid) == 1 else ())
    values = np.asarray(rows[metric], dtype=float).reshape(shape)
    rgb = figure(spec, values, rows["status"], now)
    return SweepOutcome(dict(spec.grid), metric, values, list(rows["status"]), rgb, os.getpid(), seconds)


def figure(spec: SweepSpec, values: np.ndarray, status: list[str], now: dict[str, Any]) -> np.ndarray:
    """The heat map (two axes) or line (one) of ``values``, the session's point marked; RGB pixels."""
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    metric, axes = spec.metrics[0], list(spec.grid)
    state = np.array([s[:5] for s in status]).reshape(values.shape)  # "ok", "safet", "error"
    shown = (state == "ok") | (metric == "safety_stop_t")
    fig = Figure(figsize=(4.6, 3.6), dpi=100)
    ax = fig.add_subplot()
    mark: dict[str, Any] = {"color": (0.0, 0.78, 0.0), "label": "this session"}
    if len(axes) == 2:
        (a, va), (b, vb) = spec.grid.items()
        Z = np.ma.masked_invalid(np.where(shown, values, math.nan)).T  # rows: axis 2 (y), columns: axis 1 (x)
        finite = Z.compressed()
        cmap = colormaps["viridis"].with_extremes(bad="lightgrey")
        lo, hi = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cmap, vmin=lo, vmax=hi)
        for (i, j), s in np.ndenumerate(state):
            if s != "ok":  # the safety envelope stopped it (///) or it could not be built (xx)
                ax.add_patch(
                    Rectangle(
                        (i - 0.5, j - 0.5),
                        1,
                        1,
                        fill=False,
                        lw=0,
                        edgecolor="dimgrey",
                        hatch="///" if s == "safet" else "xx",
                    )
                )
        ax.set_xticks(range(len(va)), [f"{v:g}" for v in va], fontsize=7, rotation=45 if len(va) > 6 else 0)
        ax.set_yticks(range(len(vb)), [f"{v:g}" for v in vb], fontsize=7)
        ax.set_xlabel(_label(a, SPECS[a].unit), fontsize=8)
        ax.set_ylabel(_label(b, SPECS[b].unit), fontsize=8)
        fig.colorbar(im, ax=ax).set_label(_label(metric, UNITS.get(metric, "")), fontsize=8)
        x = float(np.interp(now[a], va, np.arange(len(va))))  # the grid's index, clipped at its edge
        y = float(np.interp(now[b], vb, np.arange(len(vb))))
        ax.plot(x, y, "o", ms=14, mfc="none", mec="white", mew=4)
        ax.plot(x, y, "o", ms=14, mfc="none", mew=2, **mark)
        ax.plot(x, y, "+", ms=8, mew=2, color=mark["color"])
    else:
        ((a, va),) = spec.grid.items()
        xs, s = np.asarray(va, float), state[:, 0]
        ax.plot(xs[shown[:, 0]], values[shown[:, 0], 0], "o-", color="tab:blue", label=metric)
        for code, m, what in (("safet", "x", "safety stop"), ("error", "s", "not buildable")):
            if np.any(s == code):  # at the bottom of the axes, at their value of the axis
                ax.plot(
                    xs[s == code],
                    np.full(int(np.sum(s == code)), 0.04),
                    m,
                    color="grey",
                    label=what,
                    transform=ax.get_xaxis_transform(),
                )
        ax.axvline(now[a], lw=2, **mark)
        ax.set_xlabel(_label(a, SPECS[a].unit), fontsize=8)
        ax.set_ylabel(_label(metric, UNITS.get(metric, "")), fontsize=8)
        ax.legend(fontsize=7)
    key = "hatched grey: safety stop (xx: not buildable)" if len(axes) == 2 else "grey ×: safety stop"
    ax.set_title(
        f"{spec.controllers[0]}, {spec.reference} {spec.duration:g} s: {metric}\ngreen: this session; {key}", fontsize=8
    )
    fig.tight_layout()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


@dataclass
class _Pending:
    t0: float  #: when Run was pressed (time.monotonic) [s]
    runs: int
    future: Future | None = None  #: the job on the worker now (a slice, or the rendering)
    spec: SweepSpec | None = None
    now: dict[str, Any] = field(default_factory=dict)
    rows: dict[str, list[Any]] = field(default_factory=dict)  #: the finished slices' rows, in run order
    seconds: float = 0.0  #: compute time of the finished slices [s]


class SweepPanel:
    """The "Sweep this setup" folder of one tab (built in the current GUI container).

    Args:
        client: the tab.
        session: its session, whose setup the sweep varies.
        maps: the server's workers (the sweep runs as their kind "sweep").
        request: asks for the tab's refresh, which calls ``show`` (off the event loop).
    """

    def __init__(
        self, client: viser.ClientHandle, session: LabSession, maps: AnalysisMaps, request: Callable[[], None]
    ) -> None:
        self._session, self._maps, self._request, self._owner = session, maps, request, client.client_id
        self._lock = threading.Lock()
        self._closed = False
        self._pending: _Pending | None = None  # the sweep running (one at a time)
        self._done: Future | None = None  # finished, not shown yet
        self.result: SweepOutcome | None = None  #: the last sweep shown
        gui = client.gui
        now = self._now()
        with gui.add_folder("Sweep this setup"):
            gui.add_markdown(
                f"<small>Runs this session's setup from rest, one or two parameters varied (each "
                f"at most {MAX_COUNT} values, {MAX_RUNS} runs, {MAX_DURATION:g} s), in the "
                "background on one core.</small>"
            )
            self.axis: list[Any] = []
            self.first: list[Any] = []
            self.last: list[Any] = []
            self.count: list[Any] = []
            for k, initial in ((1, "K"), (2, "omega_n")):
                self.axis.append(
                    gui.add_dropdown(f"Axis {k}", AXES if k == 1 else (NONE, *AXES), initial_value=initial)
                )
                self.first.append(gui.add_number(f"Axis {k} from", initial_value=0.0))
                self.last.append(gui.add_number(f"Axis {k} to", initial_value=1.0))
                self.count.append(gui.add_slider(f"Axis {k} values", min=1, max=MAX_COUNT, step=1, initial_value=6))
                self._span(k - 1, now)
            self.ranges = gui.add_markdown("")
            self.metric = gui.add_dropdown("Metric", METRICS, initial_value="pos_rmse")
            self.duration = gui.add_number("Duration [s]", initial_value=2.0, step=0.1)
            self.run = gui.add_button("Run sweep", hint="runs in the background; the live loop keeps real time")
            self.status = gui.add_markdown("")
            self.image = gui.add_image(placeholder((360, 460)), format="png")
        self._show_ranges()
        for k in (0, 1):
            self.axis[k].on_update(self._axis_changed(k))
        self.run.on_click(self._on_run)
        self.validators: dict[str, Callable[[Any], Any]] = {
            handle_id(self.run): check_click,
            handle_id(self.metric): one_of("sweep metric", METRICS),
            handle_id(self.duration): lambda raw: check_number("sweep duration", raw, _DURATION),
        }
        for k in (0, 1):
            n = k + 1
            self.validators |= {
                handle_id(self.axis[k]): one_of(f"sweep axis {n}", AXES if k == 0 else (NONE, *AXES)),
                handle_id(self.first[k]): self._bound_check(k, f"sweep axis {n} from"),
                handle_id(self.last[k]): self._bound_check(k, f"sweep axis {n} to"),
                handle_id(self.count[k]): partial(_count, f"sweep axis {n} values"),
            }

    # ---- inputs ------------------------------------------------------------------------------

    def _on_run(self, _event: Any) -> None:  # a plain function: viser's pool runs it, not the event loop
        self.start()

    def _bound_check(self, k: int, field: str) -> Callable[[Any], Any]:
        def check_raw(raw: Any) -> Any:  # the axis shown now (the gate sees messages in order)
            axis = self.axis[k].value
            return check_number(field, raw, _FINITE) if axis == NONE else _bound(field, axis, raw)

        return check_raw

    def _span(self, k: int, now: dict[str, Any]) -> None:
        """Axis k's bounds: ±50 % about the session's value within the lab's range, its step."""
        axis = self.axis[k].value
        visible = axis != NONE
        for h in (self.first[k], self.last[k], self.count[k]):
            h.visible = visible
        if not visible:
            return
        s = SPECS[axis]
        lo, hi = s.slider[:2] if s.slider else (s.lo, s.hi)
        v = now[axis]
        a, b = sorted((min(max(0.5 * v, lo), hi), min(max(1.5 * v, lo), hi)))
        if not a < b:  # a value of 0 or at an end of the range
            a, b = lo, lo + (hi - lo) / 10
        step = s.slider[2] if s.slider else (1 if s.kind == "int" else 0.001)
        digits = max(0, -math.floor(math.log10(step) + 1e-9))
        if s.kind == "int":
            a, b = round(a), min(max(round(b), round(a) + 1), hi)
        for h, x in ((self.first[k], a), (self.last[k], b)):
            h.step, h.precision, h.value = step, digits, float(x)  # a float: viser casts what comes to its type

    def _axis_changed(self, k: int) -> Callable[[Any], Any]:
        async def changed(event: Any) -> None:  # on the event loop, before the client's next message
            if event.client is None:  # set from code, which sets the bounds too
                return
            self._span(k, self._now())
            self._show_ranges()

        return changed

    def _now(self) -> dict[str, Any]:
        """Every axis's value in the session now (plain attribute reads: Run takes the exact snapshot)."""
        s = self._session
        return _setup(s.scenario)[1]

    def _show_ranges(self) -> None:
        now = self._now()
        parts = [
            f"{h.value}: {SPECS[h.value].label}, {describe(SPECS[h.value], lab=True).split(' in ', 1)[1]}; "
            f"now {now[h.value]:g}"
            for h in self.axis
            if h.value != NONE
        ]
        self.ranges.content = "<small>" + "  \n".join(parts) + "</small>"

    def _settings(self) -> tuple[SweepSpec, dict[str, Any]]:
        """The checked spec of the sweep the inputs ask for, about the session's setup now."""
        axes = [h.value for h in self.axis]
        if axes[1] == axes[0]:
            raise ParameterError("sweep axis 2", f"{NONE} or another parameter than axis 1", axes[1])
        grid: dict[str, tuple[Any, ...]] = {}
        for k, axis in enumerate(axes):
            if axis == NONE:
                continue
            first = _bound(f"sweep axis {k + 1} from", axis, self.first[k].value)
            last = _bound(f"sweep axis {k + 1} to", axis, self.last[k].value)
            count = _count(f"sweep axis {k + 1} values", self.count[k].value)
            grid[axis] = axis_values(axis, first, last, count)
        runs = math.prod(len(v) for v in grid.values())
        if runs > MAX_RUNS:  # (12 × 12 at most already)
            raise ParameterError("sweep", f"at most {MAX_RUNS} runs", runs)
        duration = check_number("sweep duration", self.duration.value, _DURATION)
        metric = one_of("sweep metric", METRICS)(self.metric.value)
        name, ref, fixed, now = setup_values(self._session)
        fixed = {k: v for k, v in fixed.items() if k not in grid}
        data = {
            "controllers": [name],
            "reference": ref,
            "duration": duration,
            "metrics": [metric],
            "set": fixed,
            "grid": {k: list(v) for k, v in grid.items()},
        }
        return parse_spec(data), now

    # ---- running ------------------------------------------------------------------------------

    def start(self) -> str:
        """Start a sweep with the inputs' values (Run); returns the status line shown."""
        try:
            spec, now = self._settings()
        except ParameterError as exc:
            spec, text = None, f"⚠ {exc}"
        with self._lock:
            if self._closed:
                return ""
            if self._pending is not None:
                spec, text = (
                    None,
                    (
                        f"⚠ one sweep at a time: the one of {self._pending.runs} runs started "
                        f"{time.monotonic() - self._pending.t0:.0f} s ago is still running"
                    ),
                )
            elif spec is not None:
                self._pending = pending = _Pending(time.monotonic(), len(spec))
                text = (
                    f"⏳ {len(spec)} runs of {spec.controllers[0]} on the {spec.reference}, {spec.duration:g} s "
                    f"each, over {' × '.join(spec.grid)} …"
                )
        self.status.content = text
        if spec is None:
            return text
        pending.spec, pending.now = spec, now
        self._next(pending)
        return text

    def _next(self, pending: _Pending) -> None:
        """Queue the sweep's next slice of ``SLICE`` runs, or its rendering once every run is done.

        One job at a time per tab: the next is queued only when the last has ended, behind the
        other tabs' jobs, so the tabs' sweeps take turns slice by slice on the one worker."""
        spec = pending.spec
        assert spec is not None
        done = len(pending.rows.get("run_id", ()))
        try:
            if done < len(spec):
                ids = list(range(done, min(done + SLICE, len(spec))))
                fut = self._maps.submit("sweep", run_slice, spec, ids, owner=self._owner, done=self._slice_done)
            else:
                fut = self._maps.submit(
                    "sweep",
                    finish,
                    spec,
                    pending.rows,
                    pending.now,
                    pending.seconds,
                    owner=self._owner,
                    done=self._finished,
                )
        except RuntimeError as exc:  # the server is stopping
            with self._lock:
                self._pending = None
            self.status.content = f"⚠ {exc}"
            return
        with self._lock:
            pending.future = fut
        if self._closed:  # closed meanwhile: as close() does
            self.close()

    def _slice_done(self, fut: Future) -> None:
        """A slice ended (a pool thread): keep its rows and queue the next job."""
        with self._lock:
            pending = self._pending
            if self._closed or pending is None or pending.future is not fut:
                return
        if fut.cancelled() or fut.exception() is not None:
            self._finished(fut)  # ``show`` reports it
            return
        rows, seconds = fut.result()
        for c, v in rows.items():
            pending.rows.setdefault(c, []).extend(v)
        pending.seconds += seconds
        spec = pending.spec
        assert spec is not None
        self.status.content = f"⏳ {len(pending.rows['run_id'])} of {len(spec)} runs done …"
        self._next(pending)

    def _finished(self, fut: Future) -> None:
        """The sweep ended (a pool thread): the tab's refresh shows it."""
        with self._lock:
            if self._closed:
                return
            self._done = fut
        self._request()

    def show(self) -> None:
        """Show a finished sweep (the tab's refresh calls it; nothing to do most times)."""
        with self._lock:
            fut, self._done = self._done, None
            if fut is None or self._pending is None or self._closed:
                return
            t0, self._pending = self._pending.t0, None
        try:
            out: SweepOutcome = fut.result()
        except Exception as exc:  # the worker failed (or was stopped): one line, the lab goes on
            self.status.content = f"⚠ the sweep failed: {type(exc).__name__}: {exc}"[:200]
            return
        self.image.image = out.rgb
        runs = len(out.status)
        failed = f", {out.failed} could not be built" if out.failed else ""
        self.status.content = (
            f"✔ {runs} runs in {out.seconds:.1f} s of computing ({time.monotonic() - t0:.1f} s "
            f"after Run): {out.stopped} stopped by the safety envelope{failed}"
        )
        self.result = out  # last: what it shows is in place

    def close(self) -> None:
        """The tab is gone: a queued sweep is cancelled, a running one's result dropped."""
        with self._lock:
            self._closed = True
            pending, self._pending, self._done = self._pending, None, None
        if pending is not None and pending.future is not None:
            pending.future.cancel()  # only if it has not started; the maps drop the waiter either way
        self._maps.release(self._owner)


__all__ = [
    "AXES",
    "MAX_COUNT",
    "MAX_DURATION",
    "MAX_RUNS",
    "SweepOutcome",
    "SweepPanel",
    "axis_values",
    "compute",
    "figure",
    "setup_values",
]
