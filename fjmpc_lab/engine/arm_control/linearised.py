"""What the arm's MPC-full and MPC-slow share: one coupled QP on a model linearised about the
current configuration, rebuilt when the arm has moved away from where it was built.

Rebuilding a QP (ZOH, prediction matrices, Hessian: a median 1.2 ms for arm-3's MPC-full, and
8-18 ms when its Riccati terminal weight is solved too; single-threaded BLAS, load 21 on the 2
cores) every 1 ms period is not possible, so
the model is linearised about the measured q_k and kept while |q − q*|∞ ≤ ``relinearise_rad``
(0.02 rad: ‖M(q) − M(q*)‖₂ ≤ 2.4 % of ‖M(q*)‖₂ over it on arm-3, 1.6 % on arm-2, 300 random
configurations). The Riccati terminal weight, most of a rebuild's time (the 12-state DARE of
arm-3's MPC-full), is solved again only past ``riccati_rad`` (0.2 rad) from where it last was:
it is a cost-to-go that makes the short horizon stabilising, not part of the prediction, and
the one of a nearby model serves. A run's commands depend only on its trajectory, so runs stay
reproducible. The
controllers keep state between steps (the model in use).
"""

from __future__ import annotations

import time
from abc import abstractmethod
from typing import Any, ClassVar

import numpy as np

from fjmpc_lab.engine.arm_control.base import ArmController
from fjmpc_lab.engine.arm_control.condensed import MultiInputMPC
from fjmpc_lab.engine.arm_control.rigid import RigidBody
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.errors import ParameterError


class LinearisedMPC(ArmController):
    """An arm MPC whose QP is built about q* (``q_lin``) by ``build`` and rebuilt as q moves.

    Attributes:
        mpc: the QP in use; q_lin: where it was linearised [rad]; builds: how many times so far,
        build_s: the time they took [s] (not in ``ArmOutput.solve_s``, which is the QP's alone;
            a build is over the 1 ms period, so it is a deadline miss of the 1 kHz loop whenever
            it happens, and a reason for the tolerance).
        first: the first reference row the QP reads (1 with preview, 0 for r_0 held).
    """

    has_qp = True
    stateless = False  # the model about q* is kept from period to period
    relinearise_rad: ClassVar[float] = 0.02
    riccati_rad: ClassVar[float] = 0.2

    def __init__(self, arm: Any, gains: Gains) -> None:
        super().__init__(arm, gains)
        self.body = RigidBody.of(arm)
        self.K = np.asarray(arm.K, float)
        self.B = np.asarray(arm.B, float)
        self.d_theta = np.asarray(arm.d_theta, float)
        self.Ts = float(arm.params.Ts)
        self.hold = not gains.preview
        self.preview = gains.N_P if gains.preview else 0
        self.first = 1 if gains.preview else 0
        self.builds = 0
        self.build_s = 0.0
        self._P: tuple[np.ndarray, np.ndarray] | None = None  # (where it was solved, the terminal weight)
        self.q_lin = np.zeros(self.n)
        self.mpc = self._build(self.q_lin)

    def _build(self, q: np.ndarray) -> MultiInputMPC:
        t0 = time.perf_counter()
        self.q_lin = np.array(q, dtype=float)
        self.builds += 1
        mpc = self.build(self.q_lin)
        self.build_s += time.perf_counter() - t0
        return mpc

    def model_at(self, q: np.ndarray) -> MultiInputMPC:
        """The QP for the configuration q, rebuilt about q if q* is over ``relinearise_rad`` away."""
        if np.abs(q - self.q_lin).max() > self.relinearise_rad:
            self.mpc = self._build(q)
        return self.mpc

    def input_weights(self) -> np.ndarray:
        """Q_u of each joint's input (the gains' Q_u for every joint here)."""
        return np.full(self.n, float(self.gains.Q_u[0]))

    def condensed(self, Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, S: np.ndarray) -> MultiInputMPC:
        """The QP of (A_d, B_d, C), reference map S, with the gains; Q_y's weights apply to each
        output group (every joint's q, q̇, …), ``input_weights`` to the inputs."""
        g = self.gains
        if len(g.Q_y) * self.n != C.shape[0]:
            raise ParameterError("Q_y", f"a list of {C.shape[0] // self.n} weights (one per output of a joint)", g.Q_y)
        if len(g.Q_u) != 1:
            raise ParameterError("Q_u", f"one weight for every joint's input on the arm's {self.name}", g.Q_u)
        P = None
        if self._P is not None and np.abs(self.q_lin - self._P[0]).max() <= self.riccati_rad:
            P = self._P[1]
        mpc = MultiInputMPC(
            Ad,
            Bd,
            C,
            Q_y=tuple(np.repeat(np.asarray(g.Q_y, float), self.n)),
            Q_u=self.input_weights(),
            N_P=g.N_P,
            N_C=g.N_C,
            S=S,
            terminal=g.terminal_cost,
            solver=g.solver,
            hold=self.hold,
            P=P,
        )
        if g.terminal_cost and P is None and mpc.P is not None:
            self._P = (self.q_lin.copy(), mpc.P)
        return mpc

    def rows(self, r: np.ndarray) -> np.ndarray:
        """The reference rows the QP reads, (1 or N_P, 4, n): r_1 … r_{N_P}, or r_0 held."""
        return r[self.first : self.first + (1 if self.hold else self.gains.N_P)]

    def reference(self, r: np.ndarray, q_offset: np.ndarray | None = None) -> np.ndarray:
        """The rows the QP reads, flattened ([q_d; q̇_d; q̈_d] per row), q_d less ``q_offset``."""
        rows = np.array(self.rows(r)[:, :3], dtype=float)
        if q_offset is not None:
            rows[:, 0] -= q_offset
        return rows.ravel()

    @abstractmethod
    def build(self, q: np.ndarray) -> MultiInputMPC:
        """The QP of the model linearised about the configuration q [rad]."""
