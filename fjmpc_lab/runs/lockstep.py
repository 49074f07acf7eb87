"""Several controllers on one clock: the same joint, reference, disturbance and realism.

A ``Lockstep`` holds one ``Runner`` per controller (2 to 5 of the registered ones, each
with its own ``Gains``, its Table I preset by default). ``advance(n)`` steps every run n
steps; a run whose safety stop trips freezes there (its stop kept) while the others go on.
The shared settings (joint, reference, disturbance, realism, safety) change every run
at once; ``set_gains`` changes one run's controller alone. Each run has its own copy of
the measurement chain, built from the same ``Realism``: the same seed, the same noise.

``RunningMetrics`` keeps each run's figures so far from the blocks as they come (sums,
counts, a peak and a two-heap median), never re-reading the history; they equal
``Trajectory.metrics`` of the same steps (the test runs them against ``simulate``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fjmpc_lab.engine.controllers import PRESETS, make_controller
from fjmpc_lab.engine.controllers.registry import controller_class
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Push
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Reference, make_reference
from fjmpc_lab.engine.safety import SafetyEnvelope, SafetyStop
from fjmpc_lab.engine.scenario import Scenario, ScenarioDisturbance
from fjmpc_lab.engine.schema import LOG_INDEX, MEASURED, Block
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.metrics import Metrics, RunningMedian
from fjmpc_lab.runs.simulate import MAX_STEPS, Runner
from fjmpc_lab.runs.trajectory import Trajectory

MIN_RUNS, MAX_RUNS = 2, 5  # controllers in one lockstep

_Q, _DQ = LOG_INDEX["q"], LOG_INDEX["dq"]
_CMD, _TM, _QP = LOG_INDEX["tau_m_cmd"], LOG_INDEX["tau_m"], LOG_INDEX["qp_solve_s"]


class RunningMetrics:
    """One run's metrics so far, kept from its blocks as they come, never re-reading the history.

    Blocks wait in a short queue and are folded in together (when the figures are asked for,
    or every ``FOLD_STEPS`` steps) into a ``metrics.Metrics`` of one run: a lab tick's block
    is ~17 steps, and numpy's per-call overhead on such small arrays cost ~2 µs a step folded
    one by one. Per step the cost is O(1), and O(log n) for the running median of the QP
    times (``RunningMedian``, which holds every QP time: 32 B a step of an MPC run).

    The figures and their names are those of ``Trajectory.metrics`` (``steps``, ``pos_rmse``
    [rad], ``vel_rmse`` [rad/s], ``max_abs_tau_m_cmd`` [N·m], ``saturated_fraction``,
    ``qp_solve_median_s`` [s], ``safety_stop_t`` [s]), with ``qp_solve_max_s`` [s] and
    ``safety_stop_reason`` beside them.
    """

    FOLD_STEPS = 2000  # most steps waiting to be folded in

    def __init__(self, has_qp: bool) -> None:
        self.has_qp = has_qp
        self.steps = 0
        self._acc = Metrics((1,))
        self._qp = RunningMedian()
        self.stop: SafetyStop | None = None
        self._queue: list[tuple[Block, float]] = []  # blocks not yet folded in, with their τ_max
        self._queued = 0  # their steps

    def update(self, block: Block, tau_max: float) -> None:
        """Add the steps of ``block``, run with the torque limit ``tau_max`` [N·m]."""
        n = len(block.t)
        if block.stop is not None:
            self.stop = block.stop
        if n == 0:
            return
        self.steps += n
        self._queue.append((block, tau_max))
        self._queued += n
        if self._queued >= self.FOLD_STEPS:
            self._fold()

    def _fold(self) -> None:
        queue = self._queue
        if not queue:
            return
        self._queue, self._queued = [], 0
        if len(queue) == 1:
            log, r = queue[0][0].log, queue[0][0].r
        else:
            log, r = np.concatenate([b.log for b, _ in queue]), np.concatenate([b.r for b, _ in queue])
        limits = {tm for _, tm in queue}
        tau_max: Any = limits.pop()
        if limits:  # several: each step at the limit it ran with
            tau_max = np.repeat([tm for _, tm in queue], [len(b.t) for b, _ in queue])[:, None]
        col = log[:, :, None]  # (steps, column, one run)
        self._acc.add_block(col[:, _Q], col[:, _DQ], r[:, 0, None], r[:, 1, None], col[:, _CMD], col[:, _TM], tau_max)
        if self.has_qp:
            self._qp.extend(log[:, _QP])

    def as_dict(self) -> dict[str, Any]:
        """The figures so far (NaN where none applies yet)."""
        self._fold()
        n, nan = self.steps, math.nan
        f = {name: v.item() for name, v in self._acc.figures().items()}
        qp = self.has_qp and n > 0
        return {
            "steps": n,
            "pos_rmse": f["pos_rmse"] if n else nan,
            "vel_rmse": f["vel_rmse"] if n else nan,
            "max_abs_tau_m_cmd": f["max_abs_tau_m_cmd"] if n else nan,
            "saturated_fraction": f["saturated_fraction"] if n else nan,
            "qp_solve_median_s": self._qp.median() if qp else nan,
            "qp_solve_max_s": self._qp.max if qp else nan,
            "safety_stop_t": self.stop.t if self.stop else nan,
            "safety_stop_reason": self.stop.reason if self.stop else "",
        }


@dataclass
class Run:
    """One controller of a lockstep: its runner, its metrics so far and (if kept) its blocks."""

    name: str
    gains: Gains
    runner: Runner
    metrics: RunningMetrics
    blocks: list[Block]

    @property
    def stop(self) -> SafetyStop | None:
        """Its safety stop, if it tripped (the run is frozen there)."""
        return self.runner.stop


@dataclass(frozen=True)
class Setup:
    """Everything a lockstep comparison ran with: what a report lists and ``compare`` takes.

    Attributes:
        controllers: the registered names, in the order shown.
        gains: each controller's gains, by name.
        joint: the joint (the model every controller is built on).
        reference: the reference's name; amplitude: its amplitude [rad] (None: its default).
        disturbance: the pendulum impact, if any.
        realism: the true plant, the sensors, the seed and the impact model.
        safety: the safety envelope.
        duration: simulated time [s] (None: the reference's own).
    """

    controllers: tuple[str, ...]
    gains: Mapping[str, Gains]
    joint: JointParams = dataclasses.field(default_factory=JointParams)
    reference: str = "chirp"
    amplitude: float | None = None
    disturbance: ScenarioDisturbance | None = None
    realism: Realism = dataclasses.field(default_factory=Realism)
    safety: SafetyEnvelope = dataclasses.field(default_factory=SafetyEnvelope)
    duration: float | None = None

    @classmethod
    def of(cls, controllers: Sequence[str], scenario: Scenario, gains: Mapping[str, Gains]) -> Setup:
        """``controllers``, each with its ``gains``, on the shared settings of ``scenario``."""
        sc = scenario
        return cls(
            tuple(controllers),
            dict(gains),
            sc.model,
            sc.reference,
            sc.amplitude,
            sc.disturbance,
            sc.realism,
            sc.safety,
            sc.duration,
        )

    def scenario(self, name: str) -> Scenario:
        """The run of controller ``name`` as a ``Scenario``."""
        return Scenario(
            name,
            self.joint,
            self.gains[name],
            self.realism,
            self.reference,
            self.amplitude,
            self.duration,
            self.safety,
            self.disturbance,
        )

    def make_reference(self) -> Reference:
        """The reference object of this setup."""
        kw = {} if self.amplitude is None else {"amplitude": self.amplitude}
        return make_reference(self.reference, **kw)

    def steps(self) -> int:
        """Steps of Ts the setup's duration takes (the reference's own if None)."""
        d = self.make_reference().duration if self.duration is None else self.duration
        return round(d / self.joint.Ts)


def check_controllers(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple of 2 to 5 distinct registered controllers, else ParameterError."""
    names = tuple(names)
    for n in names:
        controller_class(n)  # refuses an unknown name, listing the registered ones
    if not MIN_RUNS <= len(names) <= MAX_RUNS or len(set(names)) != len(names):
        raise ParameterError(
            "controllers", f"{MIN_RUNS} to {MAX_RUNS} distinct registered controllers", ",".join(names)
        )
    return names


class Lockstep:
    """2 to 5 controllers run on one clock; see the module doc.

    Args:
        controllers: registered names (2 to 5, distinct).
        gains: gains by controller name (its Table I preset where missing).
        joint: the joint every controller is built on and the plant is made from.
        reference: a name (step, septic, chirp, sine, hold) or a reference object (the lab's).
        disturbance: a pendulum impact on every run, if any.
        realism: the true plant and sensors of every run (the ideal twin if None).
        safety: the safety envelope of every run.
        keep: keep every run's blocks (for ``trajectory`` and a report); the lab, which
            keeps its own history, passes False.
    """

    def __init__(
        self,
        controllers: Sequence[str],
        *,
        gains: Mapping[str, Gains] | None = None,
        joint: JointParams | None = None,
        reference: str | Reference = "chirp",
        disturbance: ScenarioDisturbance | None = None,
        realism: Realism | None = None,
        safety: SafetyEnvelope | None = None,
        keep: bool = True,
    ) -> None:
        names = check_controllers(controllers)
        gains = dict(gains or {})
        unknown = set(gains) - set(names)
        if unknown:
            raise ParameterError("gains", "gains of the compared controllers " + ", ".join(names), sorted(unknown)[0])
        self.joint = joint or JointParams()
        self.reference = make_reference(reference) if isinstance(reference, str) else reference
        self.disturbance = disturbance
        self.realism = realism or Realism()
        self.safety = safety or SafetyEnvelope()
        self.keep = keep
        self._gains = {n: gains.get(n, PRESETS[n]) for n in names}
        self.runs: dict[str, Run] = {}
        self.reset()

    def reset(self) -> None:
        """Every run back to rest at t = 0 with the current settings; metrics and history cleared."""
        self.k = 0
        #: settings changed after the start, as (t [s], what): a report's command cannot rerun them
        self.changes: list[tuple[float, str]] = []
        self.runs = {n: self._new_run(n, g) for n, g in self._gains.items()}

    def _new_run(self, name: str, gains: Gains) -> Run:
        ctrl = make_controller(name, self.joint, gains)
        runner = Runner(ctrl, self.reference, disturbance=self.disturbance, safety=self.safety, realism=self.realism)
        return Run(name, gains, runner, RunningMetrics(type(ctrl).has_qp), [])

    @property
    def names(self) -> tuple[str, ...]:
        """The controllers, in their order."""
        return tuple(self.runs)

    @property
    def t(self) -> float:
        """The clock [s]: simulated time of the runs that have not stopped."""
        return self.k * self.joint.Ts

    def advance(self, n: int) -> dict[str, Block]:
        """Step every run n steps (a stopped run none) and return each one's block, by name."""
        if not isinstance(n, int) or isinstance(n, bool) or not 0 <= n <= MAX_STEPS:
            raise ParameterError("steps", f"an integer in [0, {MAX_STEPS}]", n)
        blocks = {}
        for name, run in self.runs.items():
            block = run.runner.advance(n)
            run.metrics.update(block, run.runner.controller.joint.tau_max)
            if self.keep and len(block.t):
                run.blocks.append(block)
            blocks[name] = block
        self.k += n
        return blocks

    # ---- settings: shared ones change every run, gains one run -------------------------------

    def _changed(self, what: str) -> None:
        if self.k:
            self.changes.append((self.t, what))

    def set_joint(self, joint: JointParams) -> None:
        """Build every controller on ``joint`` (each with its gains) from the next step on.

        A new Ts keeps the clock's time (as each Runner keeps its own).
        """
        self._changed("joint")
        self.k = round(self.t / joint.Ts)
        self.joint = joint
        for run in self.runs.values():
            run.runner.set_controller(make_controller(run.name, joint, run.gains))

    def set_gains(self, name: str, gains: Gains) -> None:
        """Give controller ``name`` alone the gains ``gains`` from the next step on."""
        if name not in self.runs:
            raise ParameterError("controller", "one of the compared " + ", ".join(self.runs), name)
        self._changed(f"{name} gains")
        run = self.runs[name]
        run.runner.set_controller(make_controller(name, self.joint, gains))
        run.gains = self._gains[name] = gains

    def set_reference(self, reference: str | Reference) -> None:
        """Every run follows ``reference`` (a name or an object) from the next step on."""
        self._changed("reference")
        self.reference = make_reference(reference) if isinstance(reference, str) else reference
        for run in self.runs.values():
            run.runner.reference = self.reference

    def set_disturbance(self, disturbance: ScenarioDisturbance | None) -> None:
        """The same pendulum impact (or none) on every run, e.g. released now.

        A first pendulum that acts only from now on (its pulse, or its release as a body, not
        yet begun) is no change: a run with it from the start is the same.
        """
        if self.disturbance is not None or disturbance is None or _acts_from(disturbance, self.realism) < self.t:
            self._changed("disturbance")
        self.disturbance = disturbance
        for run in self.runs.values():
            run.runner.disturbance = disturbance

    def set_realism(self, realism: Realism) -> None:
        """Every run's true plant and sensors become ``realism`` (each its own chain, one seed)."""
        self._changed("realism")
        self.realism = realism
        for run in self.runs.values():
            run.runner.set_realism(realism)

    def set_safety(self, safety: SafetyEnvelope) -> None:
        """Every run's safety envelope (a stopped run stays stopped until ``reset``)."""
        self._changed("safety")
        self.safety = safety
        for run in self.runs.values():
            run.runner.safety = safety

    # ---- results -------------------------------------------------------------------------------

    def metrics(self) -> dict[str, dict[str, Any]]:
        """Each run's metrics so far, by name (see ``RunningMetrics``)."""
        return {name: run.metrics.as_dict() for name, run in self.runs.items()}

    def trajectory(self, name: str) -> Trajectory:
        """The kept steps of run ``name`` as a Trajectory (needs ``keep``)."""
        if not self.keep:
            raise ParameterError("keep", "true to ask for a run's trajectory")
        run = self.runs[name]
        runner = run.runner
        block = _concat(run.blocks, runner.plant.params.K, runner.stop)
        return Trajectory.from_block(
            block, runner.controller, runner.reference, plant=runner.plant.params, realism=runner.realism
        )

    def trajectories(self) -> dict[str, Trajectory]:
        """Every run's ``trajectory``, by name."""
        return {name: self.trajectory(name) for name in self.runs}

    def setup(
        self, duration: float | None = None, *, reference: str | None = None, amplitude: float | None = None
    ) -> Setup:
        """The settings as a ``Setup``.

        Args:
            duration: simulated time [s] (the clock's time if None, to 12 digits: k·Ts
                without its rounding error, the same number of steps).
            reference, amplitude: the reference's name and amplitude [rad], for a reference
                object that is not one of ``REFERENCES`` (read off the object if None).
        """
        ref = self.reference
        return Setup(
            self.names,
            dict(self._gains),
            self.joint,
            reference or type(ref).__name__.lower(),
            getattr(ref, "amplitude", None) if amplitude is None else amplitude,
            self.disturbance,
            self.realism,
            self.safety,
            float(f"{self.t:.12g}") if duration is None else duration,
        )


def _acts_from(d: ScenarioDisturbance, realism: Realism) -> float:
    """When ``d`` first acts on the link [s]: the pendulum's pulse begins or it is released as a
    body; a push begins; a wall stands from the start."""
    if isinstance(d, PendulumImpact):
        return d.t_impact - d.swing_time if realism.impact == "collision" else d.t_impact
    return d.t_push if isinstance(d, Push) else 0.0


def _concat(blocks: list[Block], K: float, stop: SafetyStop | None) -> Block:
    """One Block of consecutive ``blocks`` (ideal measurements filled in where a block has none)."""
    if not blocks:
        return Block(np.zeros(0), np.zeros((0, 4)), np.zeros(0), np.zeros((0, len(LOG_INDEX))), stop)
    meas = None
    if any(b.meas is not None for b in blocks):
        parts = []
        for b in blocks:
            if b.meas is not None:
                parts.append(b.meas)
            else:
                x = b.x
                parts.append(np.column_stack([x, K * (x[:, 2] - x[:, 0]), K * (x[:, 3] - x[:, 1])]))
        meas = np.concatenate(parts).reshape(-1, len(MEASURED))

    def cat(field: str) -> np.ndarray:
        return np.concatenate([getattr(b, field) for b in blocks])

    return Block(cat("t"), cat("r"), cat("tau_ext"), cat("log"), stop, meas)


def run_setup(setup: Setup) -> Lockstep:
    """A ``Lockstep`` of ``setup`` run for its duration (histories kept)."""
    ls = Lockstep(
        setup.controllers,
        gains=setup.gains,
        joint=setup.joint,
        reference=setup.make_reference(),
        disturbance=setup.disturbance,
        realism=setup.realism,
        safety=setup.safety,
    )
    ls.advance(setup.steps())
    return ls


__all__ = ["MAX_RUNS", "MIN_RUNS", "Lockstep", "Run", "RunningMetrics", "Setup", "check_controllers", "run_setup"]
