"""A session's compare mode: other controllers run beside the selected one, in lockstep.

The selected controller keeps the session's own ``Runner`` and history; each compared one
gets a ``Runner`` of its own, on the same joint, reference object, realism (its own
measurement chain, the same seed), safety envelope and pendulum, stepped the same steps of
the same clock. A run whose safety stop trips freezes there while the others go on. For the
plots and the ranking each run (the selected one too) keeps a small ring of (t, q, q_d,
τ_m,cmd, τ_m,slow, τ_m,fast) and its ``RunningMetrics``, the figures of ``Trajectory.metrics`` so far.

``live_runs(setup, steps)`` is the same comparison headless: every run from rest at t = 0 on
the lab's live reference (``LiveReference``, started at 0, repeating past its duration), the
runs the lab's report and ``fjmpc-lab compare --repeat`` show. Settings changed after the
start are noted in ``CompareRuns.changes`` (a rerun from t = 0 cannot repeat them).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from fjmpc_lab.engine.controllers import make_controller
from fjmpc_lab.engine.controllers.registry import controller_class
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Wall
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.references import Reference, make_reference
from fjmpc_lab.engine.schema import LOG_INDEX, Block
from fjmpc_lab.runs.lockstep import Lockstep, RunningMetrics, Setup
from fjmpc_lab.runs.simulate import Runner
from fjmpc_lab.runs.trajectory import Trajectory
from fjmpc_lab.session.live_reference import LiveReference
from fjmpc_lab.session.ring import RingBuffer

#: the columns each run keeps for the compare plots, in ring order
COMPARE_COLUMNS = ("t", "q", "q_d", "tau_m_cmd", "tau_m_slow", "tau_m_fast")
_LOGGED = [LOG_INDEX[c] for c in ("q", "tau_m_cmd", "tau_m_slow", "tau_m_fast")]
#: the most simulated time a lab report reruns [s]: 5 runs × 60 s are ~300k rows of CSV, a few
#: seconds of a tab's worker; a longer run's report covers its first minute and says so
REPORT_MAX_S = 60.0


def block_rows(block: Block) -> np.ndarray:
    """The ``COMPARE_COLUMNS`` of a block, one row per step."""
    log = block.log[:, _LOGGED]
    return np.column_stack([block.t, log[:, 0], block.r[:, 0], log[:, 1:]])


class CompareRuns:
    """The compared runs of one session (none while compare mode is off).

    Args:
        main: the selected controller's name (its runner is the session's).
        others: the compared controllers, in their order.
        main_runner: the session's runner, whose reference, realism, safety and pendulum the
            others share; they start at its state and time (the session resets first).
        gains: gains by controller name.
        steps: the rings' length [steps].
    """

    def __init__(
        self, main: str, others: tuple[str, ...], main_runner: Runner, gains: dict[str, Gains], steps: int
    ) -> None:
        self.main = main
        r = self._main_runner = main_runner
        #: settings changed after the start, as (t [s], what): the report's rerun from t = 0 has them from the start
        self.changes: list[tuple[float, str]] = []
        self._main_gains = gains[main]
        self.runners: dict[str, Runner] = {}
        for name in others:
            ctrl = make_controller(name, r.controller.joint, gains[name])
            self.runners[name] = Runner(
                ctrl, r.reference, disturbance=r.disturbance, safety=r.safety, realism=r.realism
            )
        self.names = (main, *others)
        self.rings = {n: RingBuffer(steps, len(COMPARE_COLUMNS)) for n in self.names}
        self.metrics = {n: RunningMetrics(controller_class(n).has_qp) for n in self.names}

    # ---- stepping ------------------------------------------------------------------------

    def record_main(self, block: Block, tau_max: float) -> None:
        """Keep the selected run's block (the session stepped it)."""
        self._keep(self.main, block, tau_max)

    def advance(self, n: int, tau_max: float) -> None:
        """Step every compared run n steps (a stopped one none)."""
        for name, runner in self.runners.items():
            self._keep(name, runner.advance(n), tau_max)

    def _keep(self, name: str, block: Block, tau_max: float) -> None:
        self.metrics[name].update(block, tau_max)
        if len(block.t):
            self.rings[name].extend(block_rows(block))

    @property
    def k(self) -> int:
        """The furthest compared run's step count."""
        return max((r.k for r in self.runners.values()), default=0)

    def all_stopped(self) -> bool:
        """Every compared run has tripped its safety stop."""
        return all(r.stop is not None for r in self.runners.values())

    # ---- shared settings -----------------------------------------------------------------

    def _changed(self, what: str) -> None:
        """Note a change of ``what`` now, unless the runs have not started (then it is their setup)."""
        k = max(self._main_runner.k, self.k)
        if k:
            self.changes.append((k * self._main_runner.controller.joint.Ts, what))

    def set_joint(self, joint: JointParams, gains: dict[str, Gains]) -> None:
        """Rebuild every compared controller on ``joint`` (each with its own gains); the session
        calls this on every change of the joint or of the selected controller's gains."""
        if gains[self.main] != self._main_gains:
            self._changed(f"{self.main} gains")
            self._main_gains = gains[self.main]
        if any(runner.controller.joint != joint for runner in self.runners.values()):
            self._changed("joint")
        for name, runner in self.runners.items():
            if runner.controller.joint != joint:
                runner.set_controller(make_controller(name, joint, gains[name]))

    def share(self, **settings: Any) -> None:
        """Give every compared run the selected run's ``reference``, ``disturbance``, ``safety``
        or ``realism`` (the last through ``set_realism``)."""
        first = next(iter(self.runners.values()))  # every compared run has the same shared settings
        for key, value in settings.items():
            old = getattr(first, key)
            if key == "disturbance" and old is None and not isinstance(value, Wall):
                continue  # the first release or push: the rerun has it from the start, acting at its time
            if value is not old and value != old:
                what = "pendulum released again" if isinstance(value, PendulumImpact) else "push or wall changed"
                self._changed(what if key == "disturbance" else key)
        for runner in self.runners.values():
            for key, value in settings.items():
                if key == "realism":
                    runner.set_realism(value)
                else:
                    setattr(runner, key, value)

    def rows(self) -> list[dict[str, Any]]:
        """One row per run, in order: its name and metrics so far (``RunningMetrics.as_dict``)."""
        return [{"controller": n, **self.metrics[n].as_dict()} for n in self.names]


def live_reference(setup: Setup) -> Reference:
    """The lab's reference of ``setup``: its reference and amplitude started at t = 0, repeating."""
    amplitude = setup.amplitude
    if amplitude is None:  # the reference's own
        amplitude = float(getattr(make_reference(setup.reference), "amplitude", 0.0))
    return cast(Reference, LiveReference(setup.reference, amplitude, 0.0, Ts=setup.joint.Ts))


def live_runs(setup: Setup, steps: int) -> dict[str, Trajectory]:
    """The runs of ``setup`` for ``steps`` steps from rest at t = 0 on the lab's live reference, in
    lockstep, by name: the lab's compare mode headless (the same figures as its ranking when no
    setting changed on the way)."""
    ls = Lockstep(
        setup.controllers,
        gains=setup.gains,
        joint=setup.joint,
        reference=live_reference(setup),
        disturbance=setup.disturbance,
        realism=setup.realism,
        safety=setup.safety,
    )
    ls.advance(steps)
    return ls.trajectories()
