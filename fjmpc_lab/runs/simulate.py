"""The closed loop at the control rate: ``Runner`` steps it, ``simulate`` runs it whole.

Data flow: parameters → plant + controller → ``Runner.advance`` → ``Block`` of logged
arrays → ``Trajectory`` (metrics, CSV) or the lab's ring buffers. Each step k logs the
true state x_k, the command computed from what the controller measured of it and the
torque the drive then holds over [t_k, t_k + Ts).

The ``Realism`` (``fjmpc_lab.engine.realism``) decides what the plant is and what the controller
measures. With ideal sensors the loop hands the controller the ideal measurement
(q, q̇, θ, θ̇, K(θ − q), K(θ̇ − q̇)), K the plant's; any sensor effect, a delay or the
collision model runs the steps through a second loop with the measurement chain
(``fjmpc_lab.engine.sensors``), so the ideal loop pays nothing for them.
"""

from __future__ import annotations

import gc
from collections.abc import Iterable

import numpy as np

from fjmpc_lab.engine.contact import Collision, Contact
from fjmpc_lab.engine.controllers import Controller, MPCFast, make_controller
from fjmpc_lab.engine.controllers.base import RefRows
from fjmpc_lab.engine.disturbances import Disturbance, PendulumImpact
from fjmpc_lab.engine.drive import drive_torque
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import Reference, make_reference
from fjmpc_lab.engine.safety import SafetyEnvelope, SafetyStop
from fjmpc_lab.engine.schema import LOG_COLUMNS, MEASURED, Block
from fjmpc_lab.engine.sensors import Sensors
from fjmpc_lab.engine.specs import check_number
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.trajectory import Trajectory

MAX_STEPS = 10_000_000  # one run: 10⁷ steps (about 2.8 h at 1 kHz)

__all__ = ["MAX_STEPS", "Block", "Runner", "simulate"]


class Runner:
    """A running closed loop: plant, controller, reference, disturbance, safety envelope.

    The controller, and with it the joint parameters, may be swapped between calls of
    ``advance`` (``set_controller``), and so may the realism (``set_realism``); the state
    and the time carry on. ``plant`` is the true plant: the controller's joint with the
    realism's ``plant.*`` values.
    """

    def __init__(
        self,
        controller: Controller,
        reference: Reference,
        *,
        disturbance: Disturbance | None = None,
        safety: SafetyEnvelope | None = None,
        x0: np.ndarray | None = None,
        realism: Realism | None = None,
    ) -> None:
        self.controller = controller
        self.realism = realism or Realism()
        self.plant = self._plant(controller.joint)
        self.reference = reference
        self.disturbance = disturbance
        self.safety = safety or SafetyEnvelope()
        self.x: tuple[float, ...] = (0.0,) * 4 if x0 is None else tuple(float(v) for v in x0)
        self.k = 0
        self.stop: SafetyStop | None = None
        self.sensors: Sensors | None = None  # the measurement chain, made on first use
        self.contact: Contact | None = None  # the pendulum as a body, or a wall: made on first use
        self._pending: list[float] = []  # commands computed, not yet applied (sensor.delay) [N·m]
        self._applied = 0.0  # the torque the drive held over the last step [N·m]

    def _plant(self, model: JointParams) -> Plant:
        self._model = model
        re = self.realism
        return Plant(re.true_joint(model), coulomb=re.coulomb, friction=re.gear_friction(), link=re.link())

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.k * self.plant.params.Ts

    def set_controller(self, controller: Controller) -> None:
        """Use ``controller`` (and its joint parameters for the plant) from the next step on."""
        if controller.joint != self._model:
            # keep simulated time continuous when Ts changes
            t = self.t
            self.plant = self._plant(controller.joint)
            self.k = round(t / controller.joint.Ts)
            self.sensors = None  # a new chain (its Ts or K may have changed)
            if self.contact is not None:
                self.contact.plant = self.plant
        self.controller = controller

    def set_realism(self, realism: Realism) -> None:
        """Use ``realism`` from the next step on; state, time and a pendulum in flight carry on.

        The measurement chain starts again on the current state (its filter at rest, the noise
        from the new seed); pending delayed commands are replaced by the torque now applied.
        """
        if realism == self.realism:
            return
        self.realism = realism
        self.plant = self._plant(self._model)
        self.sensors = None
        self._pending = []
        if self.contact is not None:
            self.contact.plant = self.plant

    def _contact(self, d: Disturbance) -> Contact:
        """The stepper of the joint with ``d`` in the loop: the pendulum as a body, or a wall."""
        if self.plant.friction is not None:
            raise ParameterError("plant.stiction", "false with a pendulum body or a wall (no bristle state)", True)
        if self.plant.link is not None:
            raise ParameterError("plant.link_mode", "0 with a pendulum body or a wall (no load state there)", True)
        if isinstance(d, PendulumImpact):
            return Collision(d, self.plant)
        return d.contact(self.plant)  # type: ignore[attr-defined, no-any-return]

    def advance(self, n: int) -> Block:
        """Run n steps (fewer if the safety stop trips) and return their log.

        The garbage collector is held off while the steps run: the loop makes no reference
        cycles, and a full collection started by one of its allocations (the growing log is
        thousands of tuples) stretched single steps from ~5 µs to 14-24 ms.
        """
        collect = gc.isenabled()
        gc.disable()
        try:
            return self._advance(n)
        finally:
            if collect:
                gc.enable()

    def _advance(self, n: int) -> Block:
        d = self.disturbance
        if not self.realism.sensors_ideal or (d is not None and d.in_loop(self.realism)):
            return self._advance_measured(n)
        ctrl, plant, safety = self.controller, self.plant, self.safety
        Ts, tau_max, M = plant.params.Ts, plant.params.tau_max, plant.params.M
        P = ctrl.preview
        # inside these the envelope holds; the full check (with its message) runs only outside
        dq_ok, defl_ok = safety.box(plant.params.K, tau_max)
        t = (self.k + np.arange(n + P + 1)) * Ts
        R = self.reference.evaluate(t)
        d = self.disturbance
        tau_ext = d.torque(t[:n], Ts, M) if d is not None else np.zeros(n)
        rows: list[tuple[float, ...]] = []
        append = rows.append
        x, compute, step, violation, drive = self.x, ctrl.compute, plant.stepper, safety.violation, drive_torque
        K = plant.params.K
        q, dq, th, dth = x
        y = (q, dq, th, dth, K * (th - q), K * (dth - dq))  # the ideal measurement
        ext = tau_ext.tolist()
        # each step's reference rows k … k + P; controllers that look at most one row ahead
        # get them as tuples of list rows (cheaper to index than numpy rows)
        if P <= 1:
            Rl = R.tolist()
            windows: Iterable[RefRows] = zip(*(Rl[j : j + n] for j in range(P + 1)), strict=True)
        else:
            windows = (R[j : j + P + 1] for j in range(n))
        stop = self.stop
        i = 0
        tm = self._applied
        for r, e in zip(windows, ext, strict=True) if stop is None else ():
            out = compute(y, r)
            cmd = out[0]
            # inside ±τ_max the drive passes the command on: checked here, the call (~0.1 µs) only outside
            tm = cmd if -tau_max <= cmd <= tau_max else drive(cmd, tau_max)
            append((*x, *out, tm))  # the columns of schema.LOG
            x = step(x, tm, e)
            i += 1
            q, dq, th, dth = x
            if not (-dq_ok < dq < dq_ok and -defl_ok < th - q < defl_ok):
                why = violation(q, dq, th, K, tau_max)
                if why is not None:
                    stop = SafetyStop((self.k + i) * Ts, why)
                    break
            y = (q, dq, th, dth, K * (th - q), K * (dth - dq))
        self.stop = stop
        self.x = x
        self.k += i
        self._applied = tm
        log = np.array(rows, dtype=float).reshape(i, len(LOG_COLUMNS))
        return Block(t[:i], R[:i], tau_ext[:i], log, stop)

    def _advance_measured(self, n: int) -> Block:
        """``_advance`` through the measurement chain, the computation delay and the collision."""
        ctrl, plant, safety, realism = self.controller, self.plant, self.safety, self.realism
        Ts, tau_max, M = plant.params.Ts, plant.params.tau_max, plant.params.M
        P = ctrl.preview
        t = (self.k + np.arange(n + P + 1)) * Ts
        R = self.reference.evaluate(t)
        windows: Iterable[RefRows] = (
            (R[j : j + P + 1] for j in range(n))
            if P > 1
            else (tuple(R[j + i].tolist() for i in range(P + 1)) for j in range(n))
        )
        if self.sensors is None:
            self.sensors = Sensors(realism, plant.params.K, Ts, self.x, K_model=ctrl.joint.K)
        sensors = self.sensors
        d = self.disturbance
        contact = None
        if d is not None and d.in_loop(realism):
            if self.contact is None or self.contact.source is not d:
                self.contact = self._contact(d)
            contact = self.contact
            tau_ext = np.zeros(n)
        else:
            tau_ext = d.torque(t[:n], Ts, M) if d is not None else np.zeros(n)
        ext = tau_ext.tolist()
        delay = realism.delay
        pending = self._pending
        if len(pending) != delay:  # a new delay: the drive keeps the torque it holds
            pending[:] = [self._applied] * delay
        noise = sensors.draw(n)
        rows: list[tuple[float, ...]] = []
        x, stop, tm, i = self.x, self.stop, self._applied, 0
        for r, w in zip(windows, noise, strict=True) if stop is None else ():
            y = sensors.measure(x, w)
            out = ctrl.compute(y, r)
            c = drive_torque(out[0], tau_max)
            if delay:
                pending.append(c)
                tm = pending.pop(0)
            else:
                tm = c
            rows.append((*x, *out, tm, *y))  # schema.LOG, then schema.MEASURED
            if contact is not None:
                x, ext[i] = contact.step(x, tm, float(t[i]))
            else:
                x = plant.step(x, tm, ext[i])
            i += 1
            why = safety.violation(x[0], x[1], x[2], plant.params.K, tau_max)
            if why is not None:
                stop = SafetyStop((self.k + i) * Ts, why)
                break
        self.stop, self.x, self._applied = stop, x, tm
        self.k += i
        data = np.array(rows, dtype=float).reshape(i, len(LOG_COLUMNS) + len(MEASURED))
        tau_ext = np.array(ext[:i], dtype=float)
        return Block(t[:i], R[:i], tau_ext, data[:, : len(LOG_COLUMNS)], stop, data[:, len(LOG_COLUMNS) :])


def _as_int_steps(duration: float, Ts: float) -> int:
    duration = check_number("duration", duration)
    n = round(duration / Ts)
    if not 1 <= n <= MAX_STEPS:
        raise ParameterError("duration", f"between Ts and {MAX_STEPS:g}·Ts (= {MAX_STEPS * Ts:g} s)", duration)
    return n


def simulate(
    controller: str | Controller = MPCFast.name,
    reference: str | Reference = "septic",
    *,
    joint: JointParams | None = None,
    gains: Gains | None = None,
    duration: float | None = None,
    disturbance: Disturbance | None = None,
    safety: SafetyEnvelope | None = None,
    x0: np.ndarray | None = None,
    realism: Realism | None = None,
) -> Trajectory:
    """Run one closed-loop experiment and return its trajectory.

    Args:
        controller: a registered name (``fjmpc_lab.CONTROLLERS``) or a Controller.
        reference: a name (step, septic, chirp, sine, hold) or a reference object.
        joint: joint parameters (paper defaults if None); ignored for a Controller.
        gains: controller gains (the controller's Table I preset if None).
        duration: run length [s]; the reference's own duration if None.
        disturbance: e.g. ``PendulumImpact()`` for the Fig. 9 experiment, a ``Push`` or a
            ``Wall`` (``fjmpc_lab.engine.environment``) for the interaction of Sec. IV-C.
        safety: safety envelope (default: ``SafetyEnvelope()``, on).
        x0: initial state [q, q̇, θ, θ̇] (rest at zero if None).
        realism: the true plant, the sensors and the impact model (``Realism()``, the ideal
            twin, if None; ``make_realism("hardware")`` for the hardware preset).
    """
    if isinstance(controller, str):
        controller = make_controller(controller, joint or JointParams(), gains)
    ref = make_reference(reference) if isinstance(reference, str) else reference
    n = _as_int_steps(ref.duration if duration is None else duration, controller.joint.Ts)
    runner = Runner(controller, ref, disturbance=disturbance, safety=safety, x0=x0, realism=realism)
    block = runner.advance(n)
    return Trajectory.from_block(block, controller, ref, plant=runner.plant.params, realism=runner.realism)
