"""The arm's closed loop at the control rate: ``ArmRunner`` steps it, ``simulate_arm`` runs it whole.

Each period k: the exact sensors read y = (q, q̇, θ, θ̇, τ = K(θ − q), τ̇ = K(θ̇ − q̇)) of the
state x_k (per joint, as ``kernel.ideal_measurement`` for the single joint), the controller
computes τ_m,cmd from y and the reference window from t_k, the drive clips it to each joint's
±τ_max, the log gets the row of ``arm_schema.ARM_LOG``, and the plant (``FastArm`` when it
can be built, else ``Arm``) advances one period with τ_m held, and τ_ext of a pendulum strike
(``engine.arm_strike``) or of a known push (``engine.arm_push``) when one acts.

MPC-fast on a compiled ``FastArm`` runs its periods in C (``FastArm.mpc_fast_periods``, without
τ_ext); the periods a strike or a push may act in (``ArmStrike.periods``: its pulse, a period
either side; ``ArmPush.periods``: the push's) run in Python with τ_ext, the rest in C: the same
numbers as the loop all in Python.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.engine.arm import Arm, ArmParams, robot
from fjmpc_lab.engine.arm_control.base import STATUS_OK, ArmOutput
from fjmpc_lab.engine.arm_push import ArmPush
from fjmpc_lab.engine.arm_reference import ArmReference, make_arm_reference
from fjmpc_lab.engine.arm_schema import ARM_CSV, ARM_LOG, blocks, columns
from fjmpc_lab.engine.arm_strike import ArmStrike, StrikeOnArm, on_last_link
from fjmpc_lab.engine.params import Gains
from fjmpc_lab.engine.specs import check_number
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.csvio import write_csv

MAX_STEPS = 10_000_000  # one run: 10⁷ steps, as the single joint's
_CHUNK = 4096  # reference rows evaluated at once (a window per step would cost more than the plant)


def make_arm(params: ArmParams, *, fast: bool = True) -> Any:
    """The plant of ``params``: ``FastArm`` (compiled, same numbers) when ``fast`` and it can be built, else ``Arm``."""
    if fast and importlib.util.find_spec("casadi") is not None:  # (without CasADi: Pinocchio's, same physics)
        from fjmpc_lab.engine.arm_fast import FastArm

        return FastArm(params)
    return Arm(params)


def equilibrium(arm: Any, q: np.ndarray) -> np.ndarray:
    """The state at rest at link position q [rad]: q̇ = θ̇ = 0 and θ = q + K⁻¹g(q), the springs holding gravity."""
    q = np.asarray(q, dtype=float)
    z = np.zeros_like(q)
    return np.concatenate((q, z, q + arm.gravity(q) / arm.K, z))


def measure(x: np.ndarray, K: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The exact sensors' y (6, n) = rows q, q̇, θ, θ̇, τ, τ̇ of x (4n,), written into ``y``."""
    y[:4] = x.reshape(4, len(K))
    np.subtract(y[2:4], y[0:2], out=y[4:6])  # (θ − q, θ̇ − q̇) in one call: a numpy call costs more than its arithmetic
    y[4:6] *= K
    return y


def can_run_flat(ctl: Any, arm: Any) -> bool:
    """True when the loop of ``ctl`` on ``arm`` can run as compiled periods with the same numbers
    (``FastArm.mpc_fast_periods``): a compiled ``FastArm``, MPC-fast built on it with its terms
    (``rigid_body()``) from the same library; otherwise the Python loop."""
    if not getattr(arm, "compiled", False) or not hasattr(arm, "mpc_fast_periods"):
        return False
    if getattr(ctl, "arm", None) is not arm or not callable(getattr(ctl, "flat_law", None)):
        return False
    lib = getattr(getattr(getattr(ctl, "law", None), "body", None), "lib", None)
    return lib is not None and lib is getattr(arm, "_lib", None)


class ArmRunner:
    """A running arm loop: plant, controller, reference (the contract's ``ArmRunner``).

    Args:
        robot: a shipped arm's name (``arm.ROBOTS``) or its ``ArmParams``.
        controller: a name of ``arm_control.ARM_CONTROLLERS``, or a built ``ArmController``.
        gains: the controllers' settings, one set for every joint (None: the controller's Table I preset).
        reference: the per-joint reference (a septic fitted to the arm by default).
        x0: the initial state (4n,) (default: at rest at the reference's offsets, gravity held by the springs).
        fast: step the compiled twin ``FastArm`` (False: Pinocchio's ``Arm``).
        flat: let MPC-fast on a compiled ``FastArm`` run its periods in C (``FastArm.mpc_fast_periods``:
            the same numbers to rounding; False: every period through ``compute`` in Python).
        disturbance: a pendulum strike on the last link (``ArmStrike``), a known push on it
            (``ArmPush``), or None.

    Attributes:
        t: the time of the next period [s]; x: its state (4n,); last: the last ``ArmOutput``.
        flat_periods: the periods since ``reset`` that ran in C (the others' QPs had a bound active).
        disturbance: the strike or the push, or None; strike: this run's ``StrikeOnArm`` (the strike's
            impulse) or ``PushOnArm``.
    """

    def __init__(
        self,
        robot: str | ArmParams,
        controller: str | Any,
        gains: Gains | None = None,
        reference: ArmReference | None = None,
        x0: np.ndarray | None = None,
        *,
        fast: bool = True,
        flat: bool = True,
        disturbance: ArmStrike | ArmPush | None = None,
    ) -> None:
        params = _params(robot)
        if disturbance is not None and not isinstance(disturbance, (ArmStrike, ArmPush)):
            raise ParameterError("disturbance", "an ArmStrike or an ArmPush (on the last link) or None", disturbance)
        if disturbance is not None:  # refused here, not at the first step
            on_last_link(params.urdf, disturbance.point)
        self.disturbance = disturbance
        self.strike: StrikeOnArm | None = None
        self.flat = bool(flat)
        self._flat_cache: tuple[Any, Any] | None = None
        self.params = params
        self.arm = make_arm(params, fast=fast)
        self.n = n = self.arm.n
        self._by_name = controller if isinstance(controller, str) else None
        self._gains_in = gains
        if self._by_name is not None:
            from fjmpc_lab.engine.arm_control.registry import arm_controller

            self.controller: Any = arm_controller(self._by_name, self.arm, gains)  # None: its preset
        else:
            self.controller = controller
        self.gains = getattr(self.controller, "gains", gains)
        if reference is not None and not isinstance(reference, ArmReference):
            raise ParameterError("reference", "an ArmReference (make_arm_reference)", type(reference).__name__)
        self.reference = reference or make_arm_reference("septic", n, arm=self.arm)
        if self.reference.n != n:
            raise ParameterError("reference", f"one per joint of the {n}-joint arm", f"{self.reference.n} joints")
        self.Ts = params.Ts
        self._x0 = None if x0 is None else _state(x0, n)
        self._y = np.empty((6, n))
        self._cols = len(columns(ARM_LOG, n))
        self._b = blocks(ARM_LOG, n)
        self.reset()

    # ---- state ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to t = 0 and x0, the log emptied, the controller's memory too (one built by name is built anew)."""
        fresh = not hasattr(self, "k")  # (from __init__: the controller was just built)
        self.k = 0
        self.flat_periods = 0
        # at rest where the reference starts from (its offsets: a step at t = 0 is then a step)
        x0 = self._x0 if self._x0 is not None else equilibrium(self.arm, np.asarray(self.reference.offset, float))
        self.x = x0.copy()
        self.last: Any = None
        self._log = np.empty((1024, self._cols))
        self._ext = np.zeros((1024, self.n))  # τ_ext per period [N·m] (the CSV's, zero without a strike or push)
        self.strike = None
        self._ref_k0, self._ref = 0, self.reference.evaluate(np.zeros(0))
        self._ref3 = self._ref[:, :3]  # the same rows without q⃛_d, C-contiguous (the flat path's)
        if fresh:
            return
        if self._by_name is not None:
            from fjmpc_lab.engine.arm_control.registry import arm_controller

            self.controller = arm_controller(self._by_name, self.arm, self._gains_in)
        elif callable(getattr(self.controller, "reset", None)):
            self.controller.reset()

    @property
    def t(self) -> float:
        """The time of the next period t_k = k·Ts [s]."""
        return self.k * self.Ts

    # ---- the loop ------------------------------------------------------------------------

    def step(self, steps: int = 1) -> None:
        """Run ``steps`` periods of the loop (measure, compute, clip, plant step), logging each."""
        if not (isinstance(steps, int) and 0 <= steps <= MAX_STEPS - self.k):
            raise ParameterError("steps", f"an integer in [0, {MAX_STEPS - self.k}]", steps)
        need = self.k + steps
        if need > len(self._log):
            grown = np.empty((max(need, 2 * len(self._log)), self._cols))
            grown[: self.k] = self._log[: self.k]
            self._log = grown
            ext = np.zeros((len(grown), self.n))
            ext[: self.k] = self._ext[: self.k]
            self._ext = ext
        strike = self._strike()
        flat = self._flat_law()
        while self.k < need:
            # (a collision's periods end when the pendulum is caught: looked at again every 50 periods)
            ka, kb = strike.periods(self.Ts) if strike is not None else (need, need)
            if ka <= self.k < kb:  # the strike's periods: in Python, with τ_ext
                self._periods(self.k, min(kb, need, self.k + 50))
                continue
            end = min(need, ka) if self.k < ka else need
            if flat is None:
                self._periods(self.k, end)
            else:
                self._flat_periods(end, flat)

    def _strike(self) -> StrikeOnArm | None:
        """This run's strike or push on the arm (built at the first step after ``disturbance`` was set)."""
        d = self.disturbance
        if d is None:
            self.strike = None
        elif self.strike is None or self.strike.strike is not d:
            if not isinstance(d, (ArmStrike, ArmPush)):
                raise ParameterError("disturbance", "an ArmStrike, an ArmPush or None", type(d).__name__)
            self.strike = d.on(self.arm)
        return self.strike

    def _flat_periods(self, need: int, flat: tuple[np.ndarray, np.ndarray]) -> None:
        """Periods k … need − 1 of MPC-fast through the flat path (no τ_ext)."""
        # the flat path: periods in C while every joint's unconstrained minimiser is inside its
        # bounds, the Python path for a period whose QP has a bound active (its backend's solve)
        law, G = flat
        rows, k = int(self.controller.preview) + 1, self.k
        # a private buffer the C call advances in place (the C call releases the GIL): ``x`` and
        # ``k`` change together after each call, as after each Python period
        x = np.array(self.x, dtype=float)
        while k < need:
            self._window(k, rows)  # the table holding rows k … k + rows − 1
            i = k - self._ref_k0
            m = min(need - k, len(self._ref) - i - rows + 1)  # periods whose rows are in the table
            done = self.arm.mpc_fast_periods(m, x, self._ref3[i:], self._log[k:need], law, G)
            if done:
                row, b = self._log[k + done - 1], self._b
                cmd, slow, fast = (row[b[name]].copy() for name in ("tau_m_cmd", "tau_m_slow", "tau_m_fast"))
                self.last = ArmOutput(cmd, slow, fast, float(row[b["qp_solve_s"]][0]), STATUS_OK)
                self.x, self.k = x.copy(), k + done
                k += done
                self.flat_periods += done
            if done < m:
                self._periods(k, k + 1)
                x[:] = self.x
                k += 1

    def _flat_law(self) -> tuple[np.ndarray, np.ndarray] | None:
        """MPC-fast's constants for ``FastArm.mpc_fast_periods`` (``flat_law``), cached per controller."""
        if not self.flat or not can_run_flat(self.controller, self.arm):
            return None
        cached = self._flat_cache
        if cached is None or cached[0] is not self.controller:
            cached = self._flat_cache = (self.controller, self.controller.flat_law())
        return cached[1]  # type: ignore[no-any-return]

    def _periods(self, k0: int, k1: int) -> None:
        """Periods k0 … k1 − 1 in Python: measure, ``compute``, clip, log, plant step."""
        arm, ctl, K, y, b = self.arm, self.controller, self.arm.K, self._y, self._b
        rows = int(getattr(ctl, "preview", 0)) + 1
        n4, x = 4 * self.n, self.x
        s_cmd, s_m, s_slow, s_fast = b["tau_m_cmd"], b["tau_m"], b["tau_m_slow"], b["tau_m_fast"]
        i_solve, i_status = b["qp_solve_s"].start, b["qp_status"].start
        strike = self.strike if self.disturbance is not None else None
        ka, kb = strike.periods(self.Ts) if strike is not None else (0, 0)
        hi = np.asarray(arm.tau_max, dtype=float)
        lo = -hi
        for k in range(k0, k1):
            r = self._window(k, rows)
            out = ctl.compute(measure(x, K, y), r)
            row = self._log[k]
            tm = row[s_m]  # the drive's clip (arm.clip) written straight into the log's τ_m columns
            np.minimum(np.maximum(out.tau_m, lo, out=tm), hi, out=tm)
            row[:n4] = x
            row[s_cmd], row[s_slow], row[s_fast] = out.tau_m, out.tau_m_slow, out.tau_m_fast
            row[i_solve], row[i_status] = out.solve_s, out.status
            if strike is not None and ka <= k < kb:  # the strike's periods: the arm stepped under it
                x, ext = strike.step(x, tm, k * self.Ts, self.Ts, arm)
            else:
                x, ext = arm.step(x, tm), None
            if ext is not None:
                self._ext[k] = ext
            self.last = out
            self.k = k + 1
            self.x = x

    def _window(self, k: int, rows: int) -> np.ndarray:
        """Reference rows k … k + rows − 1, (rows, 4, n), from a table evaluated a chunk at a time."""
        i = k - self._ref_k0
        if i < 0 or i + rows > len(self._ref):
            self._ref_k0 = k
            table = self.reference.evaluate(self.Ts * np.arange(k, k + max(_CHUNK, rows)))
            self._ref = np.ascontiguousarray(table, dtype=float)
            self._ref3 = np.ascontiguousarray(table[:, :3])  # (the flat path reads it from C)
            i = 0
        return self._ref[i : i + rows]

    # ---- the log -------------------------------------------------------------------------

    def rows(self) -> np.ndarray:
        """The log so far, one row per period, the columns ``arm_schema.columns(ARM_LOG, n)`` (a copy)."""
        return self._log[: self.k].copy()

    def trajectory(self) -> ArmTrajectory:
        """The run so far as an ``ArmTrajectory`` (its CSV columns and metrics)."""
        log, n = self._log[: self.k], self.n
        t = self.Ts * np.arange(self.k)
        r = self.reference.evaluate(t)
        lb, cb = blocks(ARM_LOG, n), blocks(ARM_CSV, n)
        data = np.empty((self.k, len(columns(ARM_CSV, n))))
        data[:, cb["t"]] = t[:, None]
        data[:, cb["q_d"]], data[:, cb["dq_d"]] = r[:, 0], r[:, 1]
        for name, sl in lb.items():
            data[:, cb[name]] = log[:, sl]
        data[:, cb["tau"]] = self.arm.K * (log[:, lb["theta"]] - log[:, lb["q"]])
        data[:, cb["tau_ext"]] = self._ext[: self.k]
        name = getattr(self.controller, "name", type(self.controller).__name__)
        has_qp = bool(getattr(type(self.controller), "has_qp", False))
        return ArmTrajectory(data, n, str(name), self.reference.kind, self.params, has_qp)


@dataclass
class ArmTrajectory:
    """A finished arm run: ``data`` (steps, columns of ``arm_schema.columns(ARM_CSV, n)``).

    ``column("q_2")`` is one column, ``joint("q")`` a quantity's (steps, n) columns."""

    data: np.ndarray
    n: int
    controller: str
    reference: str
    params: ArmParams
    has_qp: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        """The column names, in file order."""
        return columns(ARM_CSV, self.n)

    def __len__(self) -> int:
        return len(self.data)

    def joint(self, quantity: str) -> np.ndarray:
        """The (steps, n) columns of a per-joint quantity (``q``, ``tau_m``, …), or (steps, 1) of a global one."""
        b = blocks(ARM_CSV, self.n)
        if quantity not in b:
            raise ParameterError("quantity", "one of " + ", ".join(b), quantity)
        return self.data[:, b[quantity]]

    def column(self, name: str) -> np.ndarray:
        """One column by name (``q_2``, ``t``, …)."""
        names = self.names
        if name not in names:
            raise ParameterError("column", f"one of {names[0]} … {names[-1]}", name)
        return self.data[:, names.index(name)]

    @property
    def metrics(self) -> dict[str, float]:
        """Per joint i: RMS tracking error ``rmse_q_i`` [rad] and peak |τ_m| ``peak_tau_m_i`` [N·m];
        the QP time's median and 99th percentile [s] (NaN without a QP)."""
        e = self.joint("q_d") - self.joint("q")
        tm = np.abs(self.joint("tau_m"))
        m: dict[str, float] = {}
        for i in range(self.n):
            m[f"rmse_q_{i + 1}"] = float(np.sqrt(np.mean(e[:, i] ** 2))) if len(e) else math.nan
            m[f"peak_tau_m_{i + 1}"] = float(tm[:, i].max()) if len(tm) else math.nan
        solve = self.joint("qp_solve_s")[:, 0]
        ok = self.has_qp and len(solve) > 0
        m["qp_solve_median_s"] = float(np.median(solve)) if ok else math.nan
        m["qp_solve_p99_s"] = float(np.percentile(solve, 99)) if ok else math.nan
        m["qp_fallbacks"] = float(self.joint("qp_status").sum())
        return m

    def to_csv(self, path: str | Path) -> Path:
        """Write the columns with a header line, "%.10g" values (``csvio`` conventions); returns the path."""
        return write_csv(path, self.names, self.data)


def simulate_arm(
    robot: str | ArmParams,
    controller: str | Any,
    reference: ArmReference | str | None = None,
    duration: float | None = None,
    gains: Gains | None = None,
    *,
    fast: bool = True,
    flat: bool = True,
    disturbance: ArmStrike | ArmPush | None = None,
) -> ArmTrajectory:
    """Run the arm loop for ``duration`` [s] (default: the reference's) and return the trajectory.

    ``reference`` may be a kind's name (``septic``, ``chirp``, …), fitted to the arm's limits;
    ``disturbance`` a pendulum strike on the last link (``ArmStrike``) or a push on it (``ArmPush``)."""
    runner = ArmRunner(robot, controller, gains, None, fast=fast, flat=flat, disturbance=disturbance)
    if isinstance(reference, str):
        reference = make_arm_reference(reference, runner.n, arm=runner.arm)
    if reference is not None and not isinstance(reference, ArmReference):
        raise ParameterError("reference", "a reference's name or an ArmReference", type(reference).__name__)
    if reference is not None:
        runner.reference = reference
        if reference.n != runner.n:
            raise ParameterError("reference", f"one per joint of the {runner.n}-joint arm", f"{reference.n} joints")
        runner.reset()
    T = runner.reference.duration if duration is None else check_number("duration", duration)
    steps = int(round(T / runner.Ts))
    if steps > MAX_STEPS:
        raise ParameterError("duration", f"at most {MAX_STEPS * runner.Ts:g} s", duration)
    runner.step(steps)
    return runner.trajectory()


def _params(robot_: str | ArmParams) -> ArmParams:
    if isinstance(robot_, ArmParams):
        return robot_
    if not isinstance(robot_, str):
        raise ParameterError("robot", "a robot's name or ArmParams", type(robot_).__name__)
    return robot(robot_)


def _state(x0: Any, n: int) -> np.ndarray:
    x = np.asarray(x0, dtype=float).ravel()
    if x.shape != (4 * n,) or not np.all(np.isfinite(x)):
        raise ParameterError("x0", f"{4 * n} finite numbers (q, q̇, θ, θ̇ of {n} joints)", f"shape {x.shape}")
    return x.copy()


__all__ = ["MAX_STEPS", "ArmRunner", "ArmTrajectory", "equilibrium", "make_arm", "measure", "simulate_arm"]
