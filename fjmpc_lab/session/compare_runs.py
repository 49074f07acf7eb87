"""A session's compare mode: other controllers run beside the selected one, in lockstep.

The selected controller keeps the session's own ``Runner`` and history; each compared one
gets a ``Runner`` of its own, on the same joint, reference object, realism (its own
measurement chain, the same seed), safety envelope and pendulum, stepped the same steps of
the same clock. A run whose safety stop trips freezes there while the others go on. For the
plots and the ranking each run (the selected one too) keeps a small ring of (t, q, q_d,
τ_m,cmd, τ_m,slow, τ_m,fast) and its ``RunningMetrics``, the figures of ``Trajectory.metrics`` so far.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fjmpc_lab.engine.controllers import make_controller
from fjmpc_lab.engine.controllers.registry import controller_class
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.schema import LOG_INDEX, Block
from fjmpc_lab.runs.lockstep import RunningMetrics
from fjmpc_lab.runs.simulate import Runner
from fjmpc_lab.session.ring import RingBuffer

#: the columns each run keeps for the compare plots, in ring order
COMPARE_COLUMNS = ("t", "q", "q_d", "tau_m_cmd", "tau_m_slow", "tau_m_fast")
_LOGGED = [LOG_INDEX[c] for c in ("q", "tau_m_cmd", "tau_m_slow", "tau_m_fast")]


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
        r = main_runner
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

    def set_joint(self, joint: JointParams, gains: dict[str, Gains]) -> None:
        """Rebuild every compared controller on ``joint`` (each with its own gains)."""
        for name, runner in self.runners.items():
            if runner.controller.joint != joint:
                runner.set_controller(make_controller(name, joint, gains[name]))

    def share(self, **settings: Any) -> None:
        """Give every compared run the selected run's ``reference``, ``disturbance``, ``safety``
        or ``realism`` (the last through ``set_realism``)."""
        for runner in self.runners.values():
            for key, value in settings.items():
                if key == "realism":
                    runner.set_realism(value)
                else:
                    setattr(runner, key, value)

    def rows(self) -> list[dict[str, Any]]:
        """One row per run, in order: its name and metrics so far (``RunningMetrics.as_dict``)."""
        return [{"controller": n, **self.metrics[n].as_dict()} for n in self.names]
