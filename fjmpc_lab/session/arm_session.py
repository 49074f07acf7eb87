"""One tab's arm: an n-joint flexible arm in the running 1 kHz loop, its history, its controls.

An ``ArmSession`` is what a tab's lab steps when its *Robot* is an arm (``LabSession.arm``):
the scheduler asks it for its due steps and gives it its fair share of a tick, as it does
the single joint (``due_steps``, ``run_steps``). Each period is ``runs.arm_run``'s: its
exact sensors (``measure``: y = q, q̇, θ, θ̇, τ, τ̇ of every joint), the arm controller's
τ_m,cmd (``ArmController.compute``), clipped per joint to ±τ_max, one period of its plant
(``make_arm``: the compiled twin when it can be built). Not an ``ArmRunner`` itself: that
keeps its whole log, which over a lab's hours at 1 kHz grows without bound, where a tab
keeps the last ``history_s`` in a ring buffer of per-joint columns (``columns``: ``q_2``
is joint 2's q, joints counted from 1 as the page shows them). A run starts at rest,
hanging (q = θ = 0), as the single joint's.

Controls (``set_value``), each checked raw and refused in one line naming it:
``controller``, ``reference``, ``amplitude.i`` [rad], ``K.i`` [N·m/rad], ``B.i``
[kg·m²], ``tau_max.i`` [N·m] (the single joint's slider ranges, per joint), ``payload``
[kg] (a point mass at the last link's tip: ``payload_urdf`` writes a copy of the URDF with
the last link's mass, centre and inertia combined with it, so the plant and the
controllers both carry it), ``paused``, ``plot_joint``, ``strike_form`` (the next strike's: ``pulse``
or ``collision``), ``push`` [N·m] (a known push on the last link's far end from now on, τ_push
about the last joint, ``engine.arm_push``; 0 ends it). A change of the arm (K, B, τ_max,
payload, controller) builds the new arm and controller off the loop and swaps them in
between two steps, keeping the state x; a reference change starts the new references at
the present time.

``release_pendulum`` lets the pendulum go now (``engine.arm_strike``: the single joint's
pendulum, striking the last link's far end one swing time later, its impulse fixed by the
arm's effective mass there when it arrives); the periods its pulse may act in run in Python
with τ_ext, the rest as before (MPC-fast's C loop has no τ_ext), and the log's ``tau_ext_i``
columns carry it. One thing acts on the link at a time: a push is refused while the pendulum is
on its way or striking, the pendulum while a push acts; ``reset`` ends a push.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fjmpc_lab.engine.arm import ROBOTS, ArmParams, robot
from fjmpc_lab.engine.arm_push import ArmPush, PushOnArm
from fjmpc_lab.engine.arm_strike import FORMS, SWING, ArmCollision, ArmStrike, StrikeOnArm
from fjmpc_lab.engine.arm_urdf import chain
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.environment import Push
from fjmpc_lab.engine.params import PRESETS, Gains
from fjmpc_lab.engine.references import REFERENCES
from fjmpc_lab.engine.specs import check
from fjmpc_lab.errors import FjmpcLabError, ParameterError
from fjmpc_lab.runs.arm_run import can_run_flat, make_arm, measure
from fjmpc_lab.session.live_reference import DEFAULT_AMPLITUDE, LiveReference
from fjmpc_lab.session.ring import RingBuffer

ARM_ROBOTS = ("arm-2", "arm-3")  #: the arms the lab offers (arm-1 is the single joint's twin)
MAX_JOINTS = 3  #: the most joints of an arm the lab offers
MAX_CHUNK = 200  # most steps per call (a tick at 1× is ≈17) [steps]
MAX_LAG = 1.0  # behind real time by more than this [s of wall time]: the backlog is dropped
PAYLOAD_STEP = 0.1  # the payload's grid [kg] (the slider's step)
PUSH_FOR_S = 3600.0  # a push set in the lab acts this long at most [s] (or until set to 0)
PAYLOAD_MAX = 5.0  # heaviest payload at the tip [kg]: arm-3 held horizontal needs 68, 32, 8 N·m of 100, 60, 20
Q_LIMIT = 20.0  # |q|, |θ| beyond this [rad] or a non-finite state: the run diverged and stops
#: per joint, in this order after t: the columns of the log (and of the arm's CSV)
PER_JOINT = (
    "q",
    "dq",
    "theta",
    "dtheta",
    "q_d",
    "tau_m",
    "tau_m_slow",
    "tau_m_fast",
    "tau_m_cmd",
    "tau",
    "dtau",
    "tau_ext",
)
_INDEXED = re.compile(r"^(K|B|tau_max|amplitude)\.(\d)$")


def columns(n: int) -> tuple[str, ...]:
    """The log's columns for an arm of ``n`` joints: t [s], then ``PER_JOINT`` per joint
    (``q_1`` … in rad, rad/s, N·m, N·m/s; ``tau_ext_i`` a strike's mean over the step), then
    qp_solve_s [s] (all the joints' QPs of a step)."""
    return ("t", *(f"{c}_{i + 1}" for i in range(n) for c in PER_JOINT), "qp_solve_s")


def col(name: str, joint: int) -> int:
    """Index of column ``name`` of joint ``joint`` (from 1) in a row of ``columns``."""
    return 1 + (joint - 1) * len(PER_JOINT) + PER_JOINT.index(name)


class ArmControl(Protocol):
    """What the loop asks of an arm controller (``fjmpc_lab.engine.arm_control.base.ArmController``)."""

    preview: int

    def compute(self, y: np.ndarray, r: np.ndarray) -> Any: ...


#: builds the controller ``name`` for an arm with one set of gains (the contract's ``arm_controller``)
ControllerFactory = Callable[[str, Any, Gains], ArmControl]


def arm_controllers() -> tuple[str, ...]:
    """The arm controllers installed (none while ``engine.arm_control`` is not there)."""
    try:
        from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS
    except ImportError:
        return ()
    return tuple(ARM_CONTROLLERS)


def _default_factory(name: str, arm: Any, gains: Gains) -> ArmControl:
    try:
        from fjmpc_lab.engine.arm_control.registry import arm_controller
    except ImportError:
        raise ParameterError("robot", "joint (the arm's controllers are not installed yet)", None) from None
    ctrl: ArmControl = arm_controller(name, arm, gains)
    return ctrl


def payload_urdf(urdf: Path | str, mass: float) -> str:
    """The text of ``urdf`` with a point mass ``mass`` [kg] at the last link's tip (``Segment.tip``):
    the last link's mass, centre of mass and inertia about it combined with the point's
    (parallel-axis theorem; the URDFs' inertial frames are not rotated)."""
    tree = ET.parse(urdf)
    seg = chain(urdf)[-1]
    links = {el.get("name"): el for el in tree.getroot().findall("link")}
    joint = next(j for j in tree.getroot().findall("joint") if j.get("name") == seg.name)
    child = joint.find("child")
    body = links[child.get("link") if child is not None else None]
    inertial = body.find("inertial")
    if inertial is None:
        raise ParameterError("urdf", "an inertial for the last link (the payload's carrier)", seg.name)
    m_el, o_el, i_el = inertial.find("mass"), inertial.find("origin"), inertial.find("inertia")
    m = float(m_el.get("value", 0.0)) if m_el is not None else 0.0
    c = np.array([float(v) for v in (o_el.get("xyz", "0 0 0") if o_el is not None else "0 0 0").split()])
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    v = {k: float(i_el.get(k, 0.0)) if i_el is not None else 0.0 for k in keys}
    inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]])
    total = m + mass
    com = (m * c + mass * seg.tip) / total

    def shift(mm: float, d: np.ndarray) -> np.ndarray:
        return mm * (float(d @ d) * np.eye(3) - np.outer(d, d))

    inertia = inertia + shift(m, c - com) + shift(mass, seg.tip - com)
    for el in inertial.findall("*"):
        inertial.remove(el)
    ET.SubElement(inertial, "origin", xyz=" ".join(f"{x:.17g}" for x in com), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{total:.17g}")
    idx = {"ixx": (0, 0), "ixy": (0, 1), "ixz": (0, 2), "iyy": (1, 1), "iyz": (1, 2), "izz": (2, 2)}
    ET.SubElement(inertial, "inertia", {k: f"{inertia[a, b]:.17g}" for k, (a, b) in idx.items()})
    return ET.tostring(tree.getroot(), encoding="unicode")


def build_arm(params: ArmParams, payload: float, path: Path) -> Any:
    """The plant of ``params`` (``make_arm``) with ``payload`` [kg] at the tip, its URDF written to
    ``path`` (``payload_urdf``; the controllers read it too, so it must outlive the arm)."""
    if payload <= 0.0:
        return make_arm(params)
    path.write_text(payload_urdf(params.urdf, payload))
    return make_arm(dataclasses.replace(params, urdf=path))


class ArmSession:
    """The arm of one tab.

    Args:
        name: one of ``ARM_ROBOTS`` (``engine.arm.ROBOTS``).
        controller: one of the arm controllers.
        reference: one of the references (every joint gets one, each its amplitude).
        factory: builds a controller (default: the arm controllers' registry); tests pass a stand-in.
        controllers: the names ``factory`` builds (default: the registry's, ``arm_controllers``).
        history_s: seconds of the log kept [s].
    """

    def __init__(
        self,
        name: str = "arm-3",
        controller: str = "mpc-fast",
        reference: str = "septic",
        *,
        factory: ControllerFactory | None = None,
        controllers: tuple[str, ...] | None = None,
        history_s: float = 30.0,
    ) -> None:
        if name not in ARM_ROBOTS:
            raise ParameterError("robot", "one of joint, " + ", ".join(ARM_ROBOTS), name)
        self.lock = threading.RLock()
        self._config_lock = threading.Lock()
        self.name = name
        self.factory = factory or _default_factory
        self.controllers = arm_controllers() if controllers is None else tuple(controllers)
        self.params: ArmParams = robot(name)
        self.n = len(self.params.K)
        self.Ts = self.params.Ts
        self.segments = chain(self.params.urdf)
        self.payload = 0.0
        # the payload's URDFs: one per built arm, the last one's kept (the dir goes with the session)
        self._tmp = tempfile.TemporaryDirectory(prefix="fjmpc-arm-")
        self._builds = 0
        self._urdf: Path | None = None
        self.controller_name = self._check_controller(controller)
        self.reference_name = check("reference", reference, choices=tuple(REFERENCES))
        self.paused = False
        self.plot_joint = min(2, self.n)  # the elbow: the joint most coupled to the others
        self.version = 0
        self.held_back = False
        self.stop_reason: str | None = None  # set when the run diverged (then it stops)
        self.history = RingBuffer(round(history_s / self.Ts), len(columns(self.n)), side=len(columns(self.n)) - 1)
        self.arm, self.controller = self._build(self.params, self.payload, self.controller_name)
        self.amplitudes = self._default_amplitudes(self.reference_name)
        self.x = np.zeros(4 * self.n)
        self.k = 0  # the clock [steps]
        self.steps_total = 0
        self.deadline_misses = 0
        self.closed = False
        self._flat: tuple[Any, Any] | None = None  # (controller, its flat_law()) of the C loop
        self.flat_periods = 0  #: periods run by the C loop (the rest in Python)
        self.pendulum = PendulumImpact()  #: the pendulum the strike releases (the single joint's default)
        self.strike_form = "pulse"  #: the next strike's form: the prescribed pulse or the pendulum a body
        self.strike: StrikeOnArm | None = None  #: the last released strike (its impulse once it hit), or the push
        self.pendulum_release_t: float | None = None  #: when it was let go [s] (None: held aside)
        self.push = 0.0  #: the push acting now, τ_push about the last joint [N·m] (0: none)
        self._set_references(0.0)
        self._rebase()

    # ---- building ----------------------------------------------------------------------

    def _check_controller(self, name: Any) -> str:
        names = self.controllers
        if not isinstance(name, str) or name not in names:
            raise ParameterError("controller", "one of " + (", ".join(names) or "(none installed yet)"), str(name)[:40])
        return name

    def _build(self, params: ArmParams, payload: float, controller: str) -> tuple[Any, ArmControl]:
        """A new plant and controller (the caller holds ``_config_lock``); the URDF of the arm before is removed."""
        self._builds += 1
        path = Path(self._tmp.name) / f"payload-{self._builds}.urdf"
        arm = build_arm(params, payload, path)
        if self._urdf is not None:
            self._urdf.unlink(missing_ok=True)
        self._urdf = path if payload > 0.0 else None
        try:
            ctrl = self.factory(controller, arm, PRESETS[controller])
        except FjmpcLabError:
            raise
        except Exception as exc:  # a controller that fails to set up is refused like a bad value
            raise ParameterError("controller", f"buildable ({type(exc).__name__}: {exc})"[:200]) from None
        return arm, ctrl

    def _default_amplitudes(self, kind: str) -> list[float]:
        """The reference ``kind``'s amplitude per joint [rad]: the arm run's default, fitted to the
        arm's torque limits (``arm_reference.make_arm_reference``; the chirp is scaled down on arm-3)."""
        from fjmpc_lab.engine.arm_reference import make_arm_reference

        fitted = make_arm_reference(kind, self.n, arm=self.arm)
        return [float(getattr(r, "amplitude", DEFAULT_AMPLITUDE[kind])) for r in fitted.joints]

    def _set_references(self, t_start: float) -> None:
        self.references = [LiveReference(self.reference_name, a, t_start, self.Ts) for a in self.amplitudes]

    def _rebase(self) -> None:
        """Real-time pacing starts again from now (after a pause, a reset, a switch)."""
        self._wall0 = time.perf_counter()
        self._k0 = self.k

    # ---- values --------------------------------------------------------------------------

    def value(self, name: str) -> Any:
        """The control ``name``'s value now (``set_value``'s names)."""
        m = _INDEXED.match(name)
        if m:
            i = self._joint(m.group(2), name)
            if m.group(1) == "amplitude":
                return self.amplitudes[i - 1]
            return getattr(self.params, m.group(1))[i - 1]
        return {
            "robot": self.name,
            "controller": self.controller_name,
            "reference": self.reference_name,
            "payload": self.payload,
            "paused": self.paused,
            "plot_joint": self.plot_joint,
            "strike_form": self.strike_form,
            "push": self.push,
        }[name]

    def _joint(self, digits: str, name: str) -> int:
        i = int(digits)
        if not 1 <= i <= self.n:
            raise ParameterError(name, f"a joint index in [1, {self.n}] for {self.name}", i)
        return i

    def check_value(self, name: Any, raw: Any) -> Any:
        """``raw`` for the control ``name`` checked and typed, else ParameterError (one line)."""
        if not isinstance(name, str):
            raise ParameterError("arm control", "a control name", str(name)[:40])
        m = _INDEXED.match(name)
        if m:
            base, i = m.group(1), self._joint(m.group(2), name)
            try:
                return check(base, raw, lab=True)
            except ParameterError as exc:
                raise ParameterError(name, f"{exc.allowed} (joint {i})", exc.got) from None
        if name == "controller":
            return self._check_controller(raw)
        if name == "reference":
            return check("reference", raw, choices=tuple(REFERENCES))
        if name == "payload":
            # on the slider's grid: each payload is a plant compiled anew (and cached), so a client
            # sending ever new values must not make the server compile without bound
            ok = isinstance(raw, (int, float)) and not isinstance(raw, bool) and math.isfinite(raw)
            ok = ok and 0.0 <= raw <= PAYLOAD_MAX
            steps = raw / PAYLOAD_STEP if ok else 0.0
            if not ok or abs(steps - round(steps)) > 1e-6:
                what = f"a number in [0, {PAYLOAD_MAX:g}] kg in steps of {PAYLOAD_STEP:g}"
                raise ParameterError("payload", what, str(raw)[:40])
            return round(round(steps) * PAYLOAD_STEP, 10)
        if name == "strike_form":
            return _strike_form(raw)
        if name == "push":
            try:
                return check("tau_push", raw, lab=True)
            except ParameterError as exc:
                raise ParameterError("push", exc.allowed, exc.got) from None
        if name == "paused":
            if not isinstance(raw, bool):
                raise ParameterError("paused", "true or false", str(raw)[:40])
            return raw
        if name == "plot_joint":
            if isinstance(raw, bool) or not isinstance(raw, int) or not 1 <= raw <= self.n:
                raise ParameterError("plot_joint", f"a joint index in [1, {self.n}] for {self.name}", str(raw)[:40])
            return raw
        raise ParameterError(
            name[:40], "one of controller, reference, amplitude.i, K.i, B.i, tau_max.i, payload, strike_form, push"
        )

    def set_value(self, name: str, raw: Any) -> None:
        """Check ``raw`` and apply it from the next step on (nothing changes if it is refused)."""
        v = self.check_value(name, raw)
        m = _INDEXED.match(name)
        base = m.group(1) if m else name
        if base in ("K", "B", "tau_max", "payload", "controller"):
            with self._config_lock:  # the new arm and controller built off the loop
                params, payload, ctrl = self.params, self.payload, self.controller_name
                if base == "payload":
                    payload = v
                elif base == "controller":
                    ctrl = v
                else:
                    i = int(m.group(2)) - 1 if m else 0
                    values = list(getattr(params, base))
                    values[i] = v
                    params = dataclasses.replace(params, **{base: tuple(values)})  # type: ignore[arg-type]
                arm, controller = self._build(params, payload, ctrl)
                with self.lock:
                    self.arm, self.controller = arm, controller
                    self.params, self.payload, self.controller_name = params, payload, ctrl
                    self.version += 1
            return
        if base == "push":
            return self._set_push(v)
        with self.lock:
            if base == "amplitude":
                self.amplitudes[int(m.group(2)) - 1 if m else 0] = v
                self._set_references(self.references[0].t_start)
            elif base == "reference":
                self.reference_name = v
                self.amplitudes = self._default_amplitudes(v)
                self._set_references(self.t)
            elif base == "paused":
                self.paused = v
                self._rebase()
            else:
                setattr(self, base, v)
            self.version += 1

    def release_pendulum(self) -> float:
        """Let the pendulum go now: it strikes the last link one swing time later. Returns t_impact [s]."""
        with self.lock:
            t, arm = self.t, self.arm
            if isinstance(self.strike, PushOnArm):
                raise ParameterError("push", "0 before the pendulum is let go (one at a time)", self.push)
        form = self.strike_form
        strike = ArmStrike(self.pendulum, form=form).released_at(t).on(arm)  # (built outside the loop's lock)
        with self.lock:
            if self.closed:
                return strike.strike.t_impact
            if self.t != t:  # the loop ran meanwhile: released now
                strike = ArmStrike(self.pendulum, form=form).released_at(self.t).on(arm)
            self.strike, self.pendulum_release_t = strike, self.t
            self.version += 1
            return strike.strike.t_impact

    def _set_push(self, tau_push: float) -> None:
        """A push of ``tau_push`` about the last joint from the next period on (0: no push)."""
        with self.lock:
            s, k, arm = self.strike, self.k, self.arm
            if tau_push and s is not None and not isinstance(s, PushOnArm) and k < s.periods(self.Ts)[1]:
                raise ParameterError("push", "0 while the pendulum is on its way or striking (one at a time)", tau_push)
        push = ArmPush(Push(tau_push, 0.0, PUSH_FOR_S)).on(arm, k * self.Ts) if tau_push else None  # (off the lock)
        with self.lock:
            if self.closed:
                return
            if push is not None and self.k != k:  # the loop ran meanwhile: from now
                push = ArmPush(push.push).on(self.arm, self.t)
            if push is not None or isinstance(self.strike, PushOnArm):
                self.strike = push
            self.push = tau_push
            self.version += 1

    def reset(self) -> None:
        """At rest at t = 0 again, the log cleared (the settings kept; a push ends)."""
        with self._config_lock:
            arm, controller = self._build(self.params, self.payload, self.controller_name)
            with self.lock:
                self.arm, self.controller = arm, controller
                self.x = np.zeros(4 * self.n)
                self.k = 0
                self.history.clear()
                self.steps_total = self.deadline_misses = 0
                self.stop_reason = None
                self.strike = self.pendulum_release_t = None
                self.push = 0.0
                self._set_references(0.0)
                self._rebase()
                self.version += 1

    def close(self) -> None:
        """The tab (or its robot) is gone: no more steps; the arm and its log are dropped."""
        with self.lock:
            self.closed = True
            self.paused = True
        with self._config_lock:  # (a build under way finishes first)
            self._tmp.cleanup()

    # ---- the loop --------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.k * self.Ts

    @property
    def running(self) -> bool:
        """Stepping: not paused, not diverged, not closed."""
        return not (self.paused or self.closed or self.stop_reason is not None)

    def due_steps(self, now: float | None = None, budget_steps: int = MAX_CHUNK) -> int:
        """The steps real-time pacing asks for now, at most ``budget_steps`` (0 when not running);
        a backlog beyond ``MAX_LAG`` is dropped (the machine was overloaded)."""
        if not self.running:
            return 0
        now = time.perf_counter() if now is None else now
        due = int((now - self._wall0) / self.Ts) - (self.k - self._k0)
        lag = int(MAX_LAG / self.Ts)
        if due > lag:
            self._wall0 = now - lag * self.Ts
            self._k0 = self.k
            due = lag
        return max(0, min(due, budget_steps))

    def run_steps(self, n: int, now: float | None = None) -> int:
        """Advance at most ``n`` of the steps due now (the scheduler's share); returns the steps taken."""
        with self.lock:
            return self.step(self.due_steps(now, n))

    def step(self, n: int) -> int:
        """``n`` periods of the loop (the caller holds ``lock``, or nobody else has the session).

        MPC-fast on the compiled arm runs its periods in C while no joint's QP has a bound active
        (``FastArm.mpc_fast_periods``, as ``ArmRunner``'s flat path: the same numbers), and a
        period with a bound active in Python; every other controller runs in Python, and so do
        the periods a strike's pulse may act in (``ArmStrike.periods``)."""
        taken = 0
        while taken < n and self.running:
            k, s = self.k, self.strike
            ka, kb = s.periods(self.Ts) if s is not None else (0, 0)
            if ka <= k < kb:  # (a collision's end looked at again every 50 periods)
                done = self._step_python(min(n - taken, kb - k, 50))
            else:
                done = self._step_chunk(min(n - taken, ka - k) if k < ka else n - taken)
            if done <= 0:
                break
            taken += done
        return taken

    def _step_chunk(self, n: int) -> int:
        """``n`` periods without a strike: MPC-fast's C loop where it can, else Python."""
        if n <= 0 or not self.running:
            return 0
        if not can_run_flat(self.controller, self.arm):
            return self._step_python(n)
        if self._flat is None or self._flat[0] is not self.controller:
            self._flat = (self.controller, self.controller.flat_law())  # type: ignore[attr-defined]
        law, G = self._flat[1]
        N, K = self.n, self.arm.K
        k0, taken = self.k, 0
        rows_ref = n + max(1, int(self.controller.preview))  # each period's rows, and the last one's preview
        t_ref = (k0 + np.arange(rows_ref)) * self.Ts
        ref = np.ascontiguousarray(np.stack([r.evaluate(t_ref)[:, :3] for r in self.references], axis=-1))
        log = np.empty((n, 8 * N + 2))
        x = np.array(self.x, dtype=float)
        while taken < n and self.stop_reason is None:
            done = self.arm.mpc_fast_periods(n - taken, x, ref[taken:], log[taken:], law, G)
            if done:
                logged = self._log_flat(log[taken : taken + done], ref[taken : taken + done, 0], x, K)
                taken += logged
                self.flat_periods += logged
            if taken < n and self.stop_reason is None:  # a QP with a bound active: this period in Python
                taken += self._step_python(1)
                x[:] = self.x
        return taken

    def _log_flat(self, L: np.ndarray, q_d: np.ndarray, x: np.ndarray, K: np.ndarray) -> int:
        """Periods the C loop ran (rows ``arm_schema.ARM_LOG``, x the state after them) into the log,
        up to the first that diverged (then the run stops); returns the periods logged."""
        N, k0, m = self.n, self.k, len(L)
        q, dq, th, dth, cmd, tm, slow, fast = (L[:, i * N : (i + 1) * N] for i in range(8))
        per = np.stack((q, dq, th, dth, q_d, tm, slow, fast, cmd, K * (th - q), K * (dth - dq), 0.0 * q), axis=1)
        after = np.vstack((L[1:, : 4 * N], x))  # the state after each period
        xa = np.abs(after)
        bad = ~((xa[:, :N].max(axis=1) < Q_LIMIT) & (xa[:, 2 * N : 3 * N].max(axis=1) < Q_LIMIT))
        bad |= ~np.isfinite(xa).all(axis=1)
        taken = int(np.argmax(bad)) + 1 if bad.any() else m
        rows = np.empty((taken, len(columns(N))))
        rows[:, 0] = (k0 + np.arange(taken)) * self.Ts
        rows[:, 1:-1] = per[:taken].transpose(0, 2, 1).reshape(taken, -1)
        rows[:, -1] = L[:taken, -2]
        if taken < m or bad.any():
            self.stop_reason = f"the arm diverged at t = {(k0 + taken) * self.Ts:.3f} s (|q| or |θ| > {Q_LIMIT:g} rad)"
        else:
            self.x = x.copy()
        self.k += taken
        self.history.extend(rows)
        self.steps_total += taken
        self.deadline_misses += int(np.count_nonzero(rows[:, -1] > self.Ts))
        return taken

    def _step_python(self, n: int) -> int:
        """``n`` periods of the loop in Python: measure, ``compute``, clip, log, plant step."""
        arm, ctrl, N = self.arm, self.controller, self.n
        K = arm.K
        preview = int(getattr(ctrl, "preview", 0))
        k0 = self.k
        t_ref = (k0 + np.arange(n + preview)) * self.Ts
        # (n + preview, 4, N): [q_d, q̇_d, q̈_d, q⃛_d] of each joint over the chunk and its preview
        ref = np.stack([r.evaluate(t_ref) for r in self.references], axis=-1)
        Y = np.empty((n, 6, N))  # each step's measurement: q, q̇, θ, θ̇, τ, τ̇
        U = np.empty((n, 4, N))  # its command: τ_m, τ_m,slow, τ_m,fast, τ_m,cmd
        solve = np.empty(n)
        E = np.zeros((n, N))  # τ_ext of a strike
        s = self.strike
        ka, kb = s.periods(self.Ts) if s is not None else (0, 0)
        x, taken = self.x, n
        for j in range(n):
            y = measure(x, K, Y[j])  # (the exact sensors of ``ArmRunner``)
            out = ctrl.compute(y.copy(), ref[j : j + preview + 1])
            u = U[j]
            u[3] = out.tau_m
            u[0] = arm.clip(u[3])
            u[1], u[2] = out.tau_m_slow, out.tau_m_fast
            solve[j] = out.solve_s
            if s is not None and ka <= k0 + j < kb:  # the strike's periods: the arm stepped under it
                x, e = s.step(x, u[0], (k0 + j) * self.Ts, self.Ts, arm)
            else:
                x, e = arm.step(x, u[0]), None
            if e is not None:
                E[j] = e
            xa = np.abs(x)  # (a NaN fails both comparisons too)
            if not (xa[:N].max() < Q_LIMIT and xa[2 * N : 3 * N].max() < Q_LIMIT and np.isfinite(xa).all()):
                self.stop_reason = (
                    f"the arm diverged at t = {(k0 + j + 1) * self.Ts:.3f} s (|q| or |θ| > {Q_LIMIT:g} rad)"
                )
                taken = j + 1
                break
        # the rows, joint by joint in ``PER_JOINT``'s order: (steps, N, 12) laid out as the columns
        Y, U = Y[:taken], U[:taken]
        per = np.concatenate((Y[:, :4], ref[:taken, :1], U, Y[:, 4:], E[:taken, None]), axis=1)  # (steps, 12, N)
        rows = np.empty((taken, len(columns(N))))
        rows[:, 0] = (k0 + np.arange(taken)) * self.Ts
        rows[:, 1:-1] = per.transpose(0, 2, 1).reshape(taken, -1)
        rows[:, -1] = solve[:taken]
        if self.stop_reason is None:
            self.x = x
        self.k += taken
        self.history.extend(rows)
        self.steps_total += taken
        self.deadline_misses += int(np.count_nonzero(rows[:, -1] > self.Ts))
        return taken

    def newest(self) -> np.ndarray | None:
        """A copy of the newest logged row (``columns``), or None before the first step."""
        with self.lock:
            row = self.history.newest()
            return None if row is None else row.copy()

    def csv_bytes(self) -> bytes:
        """The kept log as CSV (``columns``)."""
        from fjmpc_lab.runs.csvio import format_rows

        with self.lock:
            data = self.history.last()
        return ",".join(columns(self.n)).encode() + b"\n" + format_rows(data)


STRIKE_FORMS = FORMS  #: the strike's forms (``ArmStrike.form``)


def _strike_form(raw: Any) -> str:
    if not isinstance(raw, str) or raw not in STRIKE_FORMS:
        raise ParameterError("strike_form", "one of " + ", ".join(STRIKE_FORMS), str(raw)[:40])
    return raw


def pendulum_phi(arm: ArmSession) -> float | None:
    """The pendulum's angle now [rad] when it is a body swinging (``collision``), else None (drawn as scripted)."""
    s = arm.strike
    if isinstance(s, ArmCollision) and s.phase == SWING:
        return float(s.phi)
    return None


def robot_names() -> tuple[str, ...]:
    """The lab's Robot choice: the single joint, then the arms."""
    return ("joint", *ARM_ROBOTS)


def check_robot(raw: Any) -> str:
    """The Robot choice's raw value checked (one of ``robot_names``), else ParameterError."""
    if not isinstance(raw, str) or raw not in robot_names():
        raise ParameterError("robot", "one of " + ", ".join(robot_names()), str(raw)[:40])
    return raw


assert set(ARM_ROBOTS) <= set(ROBOTS) and all(len(ROBOTS[r].K) <= MAX_JOINTS for r in ARM_ROBOTS)
