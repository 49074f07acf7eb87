"""Many independent closed-loop runs of one controller, stepped at once as numpy arrays.

``simulate_batch("mpc-fast", "chirp", joints=..., gains=..., realisms=...)`` runs one
closed loop per entry (parameters, reference, sensor seed may differ per run) with one
Python loop over time: each step is a handful of array operations over the runs.

Per step, as ``simulate.Runner`` does it for one run:

* the measurement chain of ``fjmpc_lab.engine.sensors`` (encoders, torque sensor with its offset
  and each run's own noise: ``default_rng(seed).standard_normal(steps)``, the draws a single
  run takes; τ̇ exact, differenced or filtered), the ideal sensor being its exact case;
* the controller's law on arrays, its class's ``array_law`` (each controller carries it in
  its own module beside ``compute``: ``fjmpc_lab.engine.controllers.arrays``); a controller
  without one, or one that keeps state between steps, is stepped run by run through its
  own ``compute`` (``law_for``, counted in ``runs_stepped_alone``);
* the drive's limit and NaN rule, the computation delay, the plant (exact ZOH with each
  run's A_d, B_d, the float products of ``Plant._zoh`` summed in its order, or one matrix
  product when every run has the same plant; RK4 with gravity and motor-side Coulomb
  friction as ``Plant._rk4_friction`` on arrays) and the safety envelope: a run that trips
  it keeps its stop time and reason and the metrics of its logged steps (its row of the
  arrays steps on, unread).

Each run equals the same run through ``simulate`` to rounding (1e-9 in the tests); the QP
solve times are the exception: an unconstrained step's time is the batch's vectorised step
divided by its runs. A run with the collision model and a disturbance (a pendulum body per
run, not vectorised) goes through ``simulate`` on its own.

Metrics (``BatchResult.metrics``) have the names and meaning of ``Trajectory.metrics`` and
are accumulated while stepping, so a batch keeps no logs unless asked (``keep_logs``).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fjmpc_lab.engine.controllers import PRESETS, Controller, make_controller
from fjmpc_lab.engine.controllers.arrays import ArrayLaw, Out, stepped_alone_because
from fjmpc_lab.engine.controllers.registry import controller_class
from fjmpc_lab.engine.disturbances import Disturbance
from fjmpc_lab.engine.drive import DelayLine
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.plant import PlantBatch
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Reference, make_reference
from fjmpc_lab.engine.safety import DIVERGED, SafetyEnvelope, SafetyStop
from fjmpc_lab.engine.schema import LOG_COLUMNS, Block
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.kernel import Kernel, log_rows
from fjmpc_lab.runs.metrics import CLIP, METRICS, SAT, Metrics, qp_figures
from fjmpc_lab.runs.simulate import _as_int_steps, simulate
from fjmpc_lab.runs.trajectory import Trajectory

log = logging.getLogger(__name__)

#: solvers whose backend keeps no state a run could see (DAQP updates f and bounds, qpOASES starts
#: cold): runs with the same model and gains share one controller (if it is ``stateless``); others
#: get their own
_SHAREABLE = ("daqp", "qpoases")


@dataclass
class BatchResult:
    """The runs of a batch, in the order given.

    Attributes:
        controller: the controller's name.
        metrics: each name of ``METRICS`` → one value per run (as ``Trajectory.metrics``).
        stops: the safety stop of each run (None: it ran to the end).
        trajectories: each run's ``Trajectory`` (with ``keep_logs``), else None.
    """

    controller: str
    metrics: dict[str, np.ndarray]
    stops: list[SafetyStop | None]
    trajectories: list[Trajectory] | None = None

    def __len__(self) -> int:
        return len(self.stops)

    def status(self, i: int) -> str:
        """``ok`` or ``safety stop at T s: reason`` for run i."""
        stop = self.stops[i]
        return "ok" if stop is None else f"safety stop at {stop.t:.4g} s: {stop.reason}"

    def row(self, i: int) -> dict[str, Any]:
        """Run i's metrics by name (floats, ints for the counts)."""
        return {name: values[i].item() for name, values in self.metrics.items()}


def _listed(value: Any, kind: type | tuple[type, ...], name: str) -> list[Any] | None:
    """``value`` as a list if it is a sequence of ``kind``, None if it is one ``kind``."""
    if isinstance(value, kind) or value is None:
        return None
    if isinstance(value, Sequence) and not isinstance(value, str):
        return list(value)
    raise ParameterError(name, "one value or a sequence of one per run", type(value).__name__)


def simulate_batch(
    controller: str,
    reference: str | Reference | Sequence[Reference] = "septic",
    *,
    joints: JointParams | Sequence[JointParams] | None = None,
    gains: Gains | Sequence[Gains] | None = None,
    realisms: Realism | Sequence[Realism] | None = None,
    runs: int | None = None,
    duration: float | None = None,
    disturbance: Disturbance | None = None,
    safety: SafetyEnvelope | None = None,
    keep_logs: bool = False,
) -> BatchResult:
    """Run ``controller`` once per run, every run stepped together; the batch analogue of ``simulate``.

    Args:
        controller: a registered controller name (every run has this controller).
        reference: a name, one reference for every run, or one per run (the runs' length
            is ``duration``, else the first reference's duration).
        joints: the model joint of every run, or one per run (the paper's if None).
        gains: the gains of every run, or one per run (the controller's preset if None).
        realisms: the true plant and sensors of every run, or one per run (ideal if None).
        runs: the number of runs when ``joints``, ``gains``, ``realisms`` and ``reference``
            are single values (1 if None); per-run sequences must all have the same length.
        duration: length of every run [s].
        disturbance: one pendulum impact for every run (its torque per run's link inertia).
        safety: the envelope of every run (``SafetyEnvelope()`` if None).
        keep_logs: keep each run's logs and return its ``Trajectory`` (memory: 16 floats a step a run).

    Returns:
        A ``BatchResult``; run i is the run ``simulate(controller, reference_i, joint=joints[i],
        gains=gains[i], realism=realisms[i], ...)`` would give.
    """
    controller_class(controller)  # refuses an unknown name
    refs = _listed(reference, (str, *Reference.__args__), "reference")  # type: ignore[attr-defined]
    lists = {
        "joints": _listed(joints, JointParams, "joints"),
        "gains": _listed(gains, Gains, "gains"),
        "realisms": _listed(realisms, Realism, "realisms"),
        "reference": refs,
    }
    lengths = {len(v) for v in lists.values() if v is not None}
    if len(lengths) > 1:
        raise ParameterError("runs", "the same length for every per-run sequence", sorted(lengths))
    n = lengths.pop() if lengths else (1 if runs is None else int(runs))
    if runs is not None and n != runs:
        raise ParameterError("runs", f"{n}, the length of the per-run sequences", runs)
    if n < 1:
        raise ParameterError("runs", "at least 1", n)

    def each(key: str, one: Any) -> list[Any]:
        v = lists[key]
        return v if v is not None else [one] * n

    ref_list = [make_reference(r) if isinstance(r, str) else r for r in each("reference", reference)]
    joint_list = each("joints", joints or JointParams())
    gain_list = [g or PRESETS[controller] for g in each("gains", gains)]
    realism_list = [r or Realism() for r in each("realisms", realisms)]
    dur = ref_list[0].duration if duration is None else duration
    safety = safety or SafetyEnvelope()

    ctrls = _controllers(controller, joint_list, gain_list)
    return simulate_controllers(
        ctrls, ref_list, realism_list, duration=dur, disturbance=disturbance, safety=safety, keep_logs=keep_logs
    )


def simulate_controllers(
    controllers: Sequence[Controller],
    references: Sequence[Reference],
    realisms: Sequence[Realism],
    *,
    duration: float,
    disturbance: Disturbance | None = None,
    safety: SafetyEnvelope | None = None,
    keep_logs: bool = False,
) -> BatchResult:
    """``simulate_batch`` for built controllers of one class, one reference and realism per run.

    Runs of the same structure (Ts, preview, QP shape) are stepped together; the others in
    further batches; a run may share its controller object with others only if that
    controller is ``stateless`` and its QP backend keeps no state across solves (DAQP, qpOASES).

    Raises:
        ParameterError: no runs, lengths that differ, or one object of a controller that keeps
            state between steps (``stateless = False``) given for several runs.
    """
    n = len(controllers)
    if not n or len(references) != n or len(realisms) != n:
        raise ParameterError("runs", "one controller, reference and realism per run, at least one run", n)
    stateful = [c for c in controllers if not c.stateless]
    if len({id(c) for c in stateful}) < len(stateful):
        raise ParameterError(
            "controllers", "one object per run: this controller keeps state between steps", stateful[0].name
        )
    safety = safety or SafetyEnvelope()
    alone = [i for i in range(n) if disturbance is not None and disturbance.in_loop(realisms[i])]
    groups: dict[tuple[type, Hashable], list[int]] = {}
    for i in range(n):
        if i not in alone:
            groups.setdefault((type(controllers[i]), structure(controllers[i])), []).append(i)
    metrics = {name: np.full(n, math.nan) for name in METRICS}
    stops: list[SafetyStop | None] = [None] * n
    trajs: list[Trajectory | None] = [None] * n
    for i in alone:
        tr = simulate(
            controllers[i],
            references[i],
            duration=duration,
            disturbance=disturbance,
            safety=safety,
            realism=realisms[i],
        )
        for name in METRICS:
            metrics[name][i] = tr.metrics[name]
        stops[i], trajs[i] = tr.stop, tr
    for idx in groups.values():
        g = _Group(
            [controllers[i] for i in idx],
            [references[i] for i in idx],
            [realisms[i] for i in idx],
            duration,
            disturbance,
            safety,
            keep_logs,
        )
        g.run()
        for name, values in g.metrics().items():
            metrics[name][idx] = values
        for j, i in enumerate(idx):
            stops[i] = g.stops[j]
            if keep_logs:
                trajs[i] = g.trajectory(j)
    for name in ("steps", "qp_deadline_misses", "qp_failures"):
        metrics[name] = metrics[name].astype(np.int64)
    out = [t for t in trajs if t is not None] if keep_logs else None
    return BatchResult(controllers[0].name, metrics, stops, out)


def _controllers(name: str, joints: list[JointParams], gains: list[Gains]) -> list[Controller]:
    """One controller per run; equal (joint, gains) share one where the controller holds no state
    between steps and its backend none across solves (``_SHAREABLE``)."""
    cache: dict[tuple[JointParams, Gains], Controller] = {}
    out = []
    cls = controller_class(name)
    for j, g in zip(joints, gains, strict=True):
        if g.solver not in _SHAREABLE or not cls.variant(g).stateless:
            out.append(make_controller(name, j, g))
            continue
        if (j, g) not in cache:
            cache[(j, g)] = make_controller(name, j, g)
        out.append(cache[(j, g)])
    return out


def structure(c: Controller) -> Hashable:
    """What runs stepped together must share (``Controller.structure``: the period, the preview, the QP's shape)."""
    return c.structure()


def _stack(values: list[float]) -> np.ndarray:
    return np.array(values, dtype=float)


class _Group:
    """Runs of one controller structure (same Ts, preview and QP shape), stepped together."""

    def __init__(
        self,
        ctrls: list[Controller],
        refs: list[Reference],
        realisms: list[Realism],
        duration: float,
        disturbance: Disturbance | None,
        safety: SafetyEnvelope,
        keep_logs: bool,
    ) -> None:
        single = next((r for r in realisms if r.single_only), None)
        if single is not None:  # PlantBatch has no bristle or load state, the batched sensors no low-pass or q from τ
            name = single.single_only
            assert name is not None
            default = Realism().settings()[name]
            shown = "false" if default is False else f"{default:g}" if isinstance(default, float) else str(default)
            why = f"{shown} in batches and sweeps (single runs only: run, compare, the lab)"
            raise ParameterError(name, why, single.settings()[name])
        self.ctrls, self.refs, self.realisms, self.safety = ctrls, refs, realisms, safety
        self.n = n = len(ctrls)
        c0 = ctrls[0]
        self.Ts = Ts = c0.joint.Ts
        self.steps = steps = _as_int_steps(duration, Ts)
        self.P = P = c0.preview
        self.t = (np.arange(steps + P + 1)) * Ts
        # the distinct references, each evaluated once; run i reads R[ref_index[i]]
        uniq: dict[Reference, int] = {}
        self.ref_index = np.array([uniq.setdefault(r, len(uniq)) for r in refs])
        self.R = np.stack([r.evaluate(self.t) for r in uniq])
        self.one_ref = len(uniq) == 1
        # the true plants (the model with each realism's plant.* values) and their motor friction
        tp = [re.true_joint(c.joint) for c, re in zip(ctrls, realisms, strict=True)]
        self.true_joints = tp
        self.plants = PlantBatch(tp, [re.coulomb for re in realisms])
        self.K = self.plants.K  # true stiffness: what the torque sensor measures
        self.tau_max = _stack([c.joint.tau_max for c in ctrls])
        # the external torque: the pulse's mean over each step for each run's true link inertia
        self.tau_ext: np.ndarray | None = None  # (steps, n) with a disturbance
        self.zero = np.zeros(n)
        if disturbance is not None:
            self.tau_ext = np.zeros((steps, n))
            for M in {p.M for p in tp}:
                cols = [i for i in range(n) if tp[i].M == M]
                self.tau_ext[:, cols] = disturbance.torque(self.t[:steps], Ts, M)[:, None]
        self._sensors(realisms, steps)
        # the flat loop checks the envelope in a box first (Runner._advance), the measured loop every step
        self.flat = np.array([re.sensors_ideal for re in realisms])
        self.law = law_for(ctrls, self.R[0] if self.one_ref else None)
        self.has_qp = type(c0).has_qp
        self.keep_logs = keep_logs
        self.stops: list[SafetyStop | None] = [None] * n

    def _sensors(self, realisms: list[Realism], steps: int) -> None:
        n = self.n
        self.res = _stack([2.0 * math.pi / 2**r.encoder_bits if r.encoder_bits else 0.0 for r in realisms])
        self.quantised = bool(np.any(self.res))
        self.res_div = np.where(self.res > 0, self.res, 1.0)
        self.tau_offset = _stack([r.tau_offset for r in realisms])
        self.tau_noise = _stack([r.tau_noise for r in realisms])
        self.dtau_mode = np.array([("exact", "difference", "filtered").index(r.dtau) for r in realisms])
        self.a = np.exp(-2.0 * math.pi * _stack([r.dtau_cutoff for r in realisms]) * self.Ts)
        self.noise = np.zeros((steps, n)) if np.any(self.tau_noise) else None
        for i, r in enumerate(realisms):
            if r.tau_noise and self.noise is not None:  # the draws Sensors.draw(steps) takes from its own generator
                self.noise[:, i] = np.random.default_rng(r.seed).standard_normal(steps)
        self.delay = np.array([r.delay for r in realisms])

    def _count(self, angle: np.ndarray) -> np.ndarray:
        if not self.quantised:
            return angle
        return np.where(self.res > 0, np.round(angle / self.res_div) * self.res, angle)

    def run(self) -> None:
        n, steps, Ts, K = self.n, self.steps, self.Ts, self.K
        safety = self.safety
        dq_ok, defl_ok = safety.box(K, self.tau_max)  # per run: the torque rule's bound is τ_stop / K
        x = np.zeros((4, n))
        q, dq, th, dth = x
        # the measurement chain at rest (Sensors.__init__ with x0 = 0)
        mq, mth = self._count(q - dq * Ts), self._count(th - dth * Ts)
        mtau = K * ((th - dth * Ts) - (q - dq * Ts)) + self.tau_offset
        mdtau_f = K * (dth - dq)
        exact, filtered = self.dtau_mode == 0, self.dtau_mode == 2
        need_diff = not bool(np.all(exact))
        hold = DelayLine(self.delay, steps) if np.any(self.delay) else None
        kernel = Kernel(self.law, self.plants, self.tau_max, dq_ok, defl_ok)
        alive = np.ones(n, bool)
        steps_run = np.full(n, steps)
        # the metrics so far; a run that stops keeps its figures at its last logged step in
        # ``snap`` while its row of ``acc`` runs on unused
        final = np.array([r.final if r.final else 0.0 for r in self.refs])
        acc = Metrics((n,), final, Ts)
        snap = acc.copy()
        # QP wall times per step and run; float32 (µs resolution kept) halves what 20 s × 1000 runs take
        self.solve = np.zeros((steps, n), np.float32) if self.has_qp else None
        logs = np.zeros((steps, n, len(LOG_COLUMNS))) if self.keep_logs else None
        meas = np.zeros((steps, n, 6)) if self.keep_logs else None
        tau_max = self.tau_max
        sat_lim, clip_lim = tau_max * SAT, tau_max * CLIP
        rows = self.R[self.ref_index] if not self.one_ref else None
        sensor_terms = bool(np.any(self.tau_offset) or np.any(self.tau_noise))
        all_flat = bool(np.all(self.flat))
        with np.errstate(all="ignore"):
            for k in range(steps):
                q, dq, th, dth = x
                # the measurement (Sensors.measure; exact sensors give the ideal y)
                if self.quantised:
                    qm, thm = self._count(q), self._count(th)
                    dqm = np.where(self.res > 0, (qm - mq) / Ts, dq)
                    dthm = np.where(self.res > 0, (thm - mth) / Ts, dth)
                    mq, mth = qm, thm
                else:
                    qm, dqm, thm, dthm = q, dq, th, dth
                tau = K * (th - q)
                if sensor_terms:
                    tau = tau + self.tau_offset + self.tau_noise * (self.zero if self.noise is None else self.noise[k])
                dtau = K * (dth - dq)
                if need_diff:
                    d = (tau - mtau) / Ts
                    mdtau_f = np.where(filtered, self.a * mdtau_f + (1.0 - self.a) * d, mdtau_f)
                    dtau = np.where(exact, dtau, np.where(filtered, mdtau_f, d))
                mtau = tau
                y = (qm, dqm, thm, dthm, tau, dtau)
                r = self.R[0, k : k + self.P + 1] if rows is None else rows[:, k : k + self.P + 1]
                # the law, the drive, the plant (a stopped run steps on, unread), the envelope's box
                w = self.zero if self.tau_ext is None else self.tau_ext[k]
                o, tm, xn, out = kernel.step(x, y, r, k, alive, w, hold)
                cmd, solve, status = o[0], o[3], o[4]
                # this step's log row
                qd, dqd = (r[0, 0], r[0, 1]) if rows is None else (r[:, 0, 0], r[:, 0, 1])
                acc.add_step(q, dq, qd, dqd, cmd, tm, sat_lim, clip_lim, status if self.solve is not None else None)
                if self.solve is not None:
                    self.solve[k] = solve
                if logs is not None and meas is not None:
                    logs[k] = log_rows(x, o, tm)
                    meas[k] = np.column_stack(y)
                x = xn
                # the safety envelope: the flat loop checks a box first (Runner._advance), the measured every step
                nq, ndq, nth = x[0], x[1], x[2]
                defl = nth - nq
                if not all_flat:
                    out |= ~self.flat
                out &= alive
                if not out.any():
                    continue
                viol = ~(np.abs(nq) + np.abs(ndq) + np.abs(nth) < DIVERGED)
                viol |= (np.abs(ndq) > dq_ok) | (np.abs(defl) > defl_ok)
                tripped = out & viol
                if tripped.any():
                    for i in np.flatnonzero(tripped):
                        why = safety.violation(
                            float(nq[i]), float(ndq[i]), float(nth[i]), float(K[i]), float(tau_max[i])
                        )
                        self.stops[i] = SafetyStop((k + 1) * Ts, why or "")
                        steps_run[i] = k + 1
                    snap.take(acc, tripped)
                    alive = alive & ~tripped
                    if not alive.any():
                        break
        self.steps_run = steps_run
        self.logs, self.meas = logs, meas
        acc.take(snap, np.array([stop is not None for stop in self.stops]))
        self.acc = acc

    def metrics(self) -> dict[str, np.ndarray]:
        """The accumulated figures as ``trajectory.compute_metrics`` gives them."""
        m = self.acc.figures()
        if self.solve is not None:
            m.update(qp_figures(self.solve, self.steps_run, self.Ts))
        else:
            nan = np.full(self.n, math.nan)
            m.update(qp_solve_median_s=nan, qp_solve_p99_s=nan.copy(), qp_deadline_misses=np.zeros(self.n))
        m["safety_stop_t"] = np.array([s.t if s else math.nan for s in self.stops])
        return {name: m[name] for name in METRICS}

    def trajectory(self, i: int) -> Trajectory:
        """Run i as a ``Trajectory`` (``keep_logs`` only)."""
        assert self.logs is not None and self.meas is not None
        k = int(self.steps_run[i])
        R = self.R[self.ref_index[i], :k]
        ideal = self.realisms[i].sensors_ideal
        ext = np.zeros(k) if self.tau_ext is None else self.tau_ext[:k, i]
        block = Block(
            self.t[:k], R, ext, self.logs[:k, i].copy(), self.stops[i], None if ideal else self.meas[:k, i].copy()
        )
        ctrl = self.ctrls[i]
        return Trajectory.from_block(block, ctrl, self.refs[i], plant=self.true_joints[i], realism=self.realisms[i])


def law_for(ctrls: list[Controller], R: np.ndarray | None = None) -> ArrayLaw[Any]:
    """The law stepping the runs of ``ctrls`` (one class, one ``structure``) together.

    It is their class's ``array_law``; a class without one, one that keeps state between
    steps (``stateless = False``) or one that overrides ``compute`` below its array law
    (``stepped_alone_because``) gets ``_Each``: each run's own ``compute``, one after
    another, counted in ``runs_stepped_alone`` and logged (debug). ``R``: the batch's one reference
    over every step, or None when each run brings its own rows (``ArrayLaw``).
    """
    cls = type(ctrls[0])
    why = stepped_alone_because(cls)
    if why is None and cls.array_law is not None:
        return cls.array_law(ctrls, R)
    runs_stepped_alone[cls.name] += len(ctrls)
    log.debug("%s %s: its %d runs are stepped one by one through compute", cls.name, why, len(ctrls))
    return _Each(ctrls, R)


#: the runs ``law_for`` gave to ``_Each``, by controller name, since import (tests and benchmarks read it)
runs_stepped_alone: Counter[str] = Counter()


class _Each(ArrayLaw[Controller]):
    """The fallback law: each run's own ``compute`` on its own controller object, run after run
    (correct for any controller, not vectorised)."""

    vectorised = False

    def step(self, y: tuple[np.ndarray, ...], r: np.ndarray, k: int, alive: np.ndarray) -> Out:
        out = [np.zeros(self.n) for _ in range(5)]
        self.each(y, r, np.flatnonzero(alive), out)
        return out[0], out[1], out[2], out[3], out[4]


__all__ = [
    "METRICS",
    "BatchResult",
    "PlantBatch",
    "law_for",
    "simulate_batch",
    "simulate_controllers",
    "runs_stepped_alone",
    "structure",
]
