"""One student's simulation: parameters, the running loop, its history. No GUI here.

A ``LabSession`` owns a ``Runner`` (plant + controller + reference), a ring buffer of the
logged steps (the columns of ``fjmpc-lab run``'s CSV) and the real-time pacing. The
scheduler's tick calls ``run_steps`` with its share of the tick; GUI callbacks call ``set_value`` and friends from
viser's thread pool. Two locks keep them apart:

- ``lock`` guards the runner and the history; ``run_due`` holds it while it advances a
  chunk of steps, so a change lands between two steps, never inside one;
- ``_config_lock`` serialises parameter changes; the new controller (and its MPC
  matrices, a few ms) is built under it but *outside* ``lock``, off the 1 kHz path.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from fjmpc_lab.engine.controllers import Controller, controller_names, make_controller
from fjmpc_lab.engine.disturbances import Disturbance, PendulumImpact
from fjmpc_lab.engine.environment import Push, Wall
from fjmpc_lab.engine.params import PRESETS, Gains, JointParams
from fjmpc_lab.engine.realism import NAMES as REALISM_NAMES
from fjmpc_lab.engine.realism import REALISM, Realism
from fjmpc_lab.engine.references import Reference
from fjmpc_lab.engine.safety import SafetyEnvelope, SafetyStop
from fjmpc_lab.engine.scenario import GAIN_NAMES, MODEL_NAMES, Scenario, ScenarioDisturbance, check_names
from fjmpc_lab.engine.schema import CSV_COLUMNS, CSV_INDEX, csv_rows
from fjmpc_lab.engine.solvers import available_solvers
from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.csvio import format_rows
from fjmpc_lab.runs.runner_batch import batchable
from fjmpc_lab.runs.simulate import Block, Runner
from fjmpc_lab.session.arm_session import ArmSession, check_robot
from fjmpc_lab.session.compare_runs import CompareRuns
from fjmpc_lab.session.controls import CONTROLS, check_value
from fjmpc_lab.session.live_reference import DEFAULT_AMPLITUDE, LiveReference
from fjmpc_lab.session.ring import RingBuffer

COL = CSV_INDEX  # column name -> index in the history rows
MAX_CHUNK = 200  # most steps advanced per call (a tick at 1× is ≈17) [steps]
SUB_CHUNK = 50  # steps per Runner.advance call within run_due [steps]
MAX_LAG = 1.0  # behind real time by more than this [s of wall time]: drop the backlog, do not catch up
JSON_FORMAT = "fjmpc-lab/session-parameters/1"


@dataclass(frozen=True)
class Script:
    """A run to a set end, flat out, that the scheduler pays for in slices (a lesson step's Run).

    Attributes:
        k_end: the clock's step to stop at (then the session pauses) [steps].
        t_release: when to release the pendulum [s], or None.
        done: called once when the run ends (``True``: it reached its end or a safety stop;
            ``False``: a reset cancelled it), under the session's lock: it must only hand work off.
    """

    k_end: int
    t_release: float | None
    done: Callable[[bool], None]


#: the lab's model errors [%]: the true plant's K, B, M relative to the model's (``error.K`` …)
ERRORS = ("K", "B", "M")
#: the realism entries the lab sets directly (registry names); plant.K/B/M come from ``ERRORS``
HARDWARE = tuple(n for n in REALISM_NAMES if n not in {f"plant.{p}" for p in ERRORS})
#: what acts on the link, as the lab starts: the pendulum folder's and the Interaction folder's
#: values (a ticked push or wall with them); the parameters file's ``environment`` entry
ENVIRONMENT: dict[str, Any] = {
    "m_p": SPECS["m_p"].default,
    "release_angle": SPECS["release_angle"].default,
    "tau_push": SPECS["tau_push"].default,
    "push": False,
    "wall": False,
    "q_wall": SPECS["q_wall"].default,
    "k_wall": SPECS["k_wall"].default,
}
#: the plant effects the wall's stepper carries no state for: the value that allows the wall, the state
_NOT_BESIDE_WALL = {"plant.stiction": ("false", "bristle"), "plant.link_mode": ("0", "load")}


def _wall_conflict(realism: Realism) -> str | None:
    """The effect of ``realism`` a wall cannot stand beside (its registry name), or None."""
    return "plant.stiction" if realism.stiction else "plant.link_mode" if realism.link_mode else None


def _named(settings: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """The entries ``names`` of a scenario's ``settings()``, tuples as lists (as JSON has them)."""
    return {n: list(v) if isinstance(v, tuple) else v for n, v in ((n, settings[n]) for n in names)}


class LabSession:
    """The state of one browser tab's lab.

    Args:
        controller: Initial controller (one of ``fjmpc_lab.engine.controllers.CONTROLLERS``).
        reference: Initial reference (step, septic, chirp, sine, hold).
        history_s: Length of the kept history (ring buffer, CSV export) [s of simulated time].
    """

    def __init__(
        self,
        controller: str = SPECS["controller"].default,
        reference: str = SPECS["reference"].default,
        *,
        history_s: float = 30.0,
    ) -> None:
        self.lock = threading.RLock()
        self._config_lock = threading.Lock()
        self.joint = JointParams()
        self.gains_by_controller: dict[str, Gains] = dict(PRESETS)
        self.controller_name = check_value("controller", controller)
        self.reference_name = check_value("reference", reference)
        self.amplitude = DEFAULT_AMPLITUDE[self.reference_name]
        self.speed = 1.0
        self.max_speed = False
        self.paused = False
        self.safety_on = True
        self.stop_rule = SPECS["stop"].default  #: the safety stop's rule (engine.safety)
        self.tau_stop: float | None = None  #: the torque rule's limit [N·m] (None: the drive's τ_max)
        self.exaggeration = 10.0
        self.torque_view = SPECS["torque_view"].default  # the torque plot: limits or components
        self.plot_window = SPECS["plot_window"].default  # seconds of history the time plots show [s]
        self.plot_back = SPECS["plot_back"].default  # how far before now the plots' window ends [s]
        env = ENVIRONMENT
        self.m_p, self.release_angle = env["m_p"], env["release_angle"]
        self.pendulum_release_t: float | None = None  # simulated time of the last release [s]
        # the Interaction folder (Sec. IV-C): a push of τ_push held while ``push``, a wall while ``wall``
        self.tau_push, self.pushing = env["tau_push"], env["push"]
        self.q_wall, self.k_wall, self.wall_on = env["q_wall"], env["k_wall"], env["wall"]
        self.solvers = available_solvers()
        self.realism_preset = "ideal"
        self.hardware: dict[str, Any] = {}  # realism entries set (registry names of HARDWARE)
        self.model_error = dict.fromkeys(ERRORS, 0.0)  # [%] of the model's K, B, M
        self.history = RingBuffer(round(history_s / self.joint.Ts), len(CSV_COLUMNS), side=COL["qp_solve_s"])
        self.deadline_misses = 0
        self.steps_total = 0
        self.dropped_s = 0.0  # wall time the loop could not catch up on (overload) [s]
        self.held_back = False  # the scheduler gave it fewer steps than due: its steps cost more than its share
        self.stop_event: SafetyStop | None = None  # set when the safety stop trips; read by the GUI
        self.version = 0  # bumped on every accepted change (the GUI refreshes its controls)
        self.compare_with: tuple[str, ...] = ()  # controllers run beside the selected one (compare mode)
        self.compare: CompareRuns | None = None
        self.script: Script | None = None  # a run to a set end (a lesson's Run), stepped flat out
        #: the Robot is an arm (``set_robot``): the scheduler steps it instead of the joint, which waits
        self.arm: ArmSession | None = None
        self.runner = self._new_runner(self._build(self.joint, self.gains))
        self._rebase()

    # ---- parameters --------------------------------------------------------------------

    @property
    def gains(self) -> Gains:
        """Gains of the current controller."""
        return self.gains_by_controller[self.controller_name]

    @property
    def controller(self) -> Controller:
        """The controller stepping now."""
        return self.runner.controller

    def value(self, name: str) -> Any:
        """Current value of the control ``name`` (weights as tuples)."""
        if name in MODEL_NAMES:
            return getattr(self.joint, name)
        if name in GAIN_NAMES:
            return getattr(self.gains, name)
        if name in HARDWARE:
            if name not in self.hardware and name[6:] in MODEL_NAMES:  # unset plant.*: the model's value
                return getattr(self.joint, name[6:])
            return self.hardware.get(name, SPECS[name].default)
        if name.startswith("error."):
            return self.model_error[name[6:]]
        return {
            "controller": self.controller_name,
            "reference": self.reference_name,
            "amplitude": self.amplitude,
            "speed": self.speed,
            "max_speed": self.max_speed,
            "paused": self.paused,
            "safety": self.safety_on,
            "stop": self.stop_rule,
            "tau_stop": self.joint.tau_max if self.tau_stop is None else self.tau_stop,
            "exaggeration": self.exaggeration,
            "m_p": self.m_p,
            "release_angle": self.release_angle,
            "tau_push": self.tau_push,
            "push": self.pushing,
            "wall": self.wall_on,
            "q_wall": self.q_wall,
            "k_wall": self.k_wall,
            "torque_view": self.torque_view,
            "plot_window": self.plot_window,
            "plot_back": self.plot_back,
            "realism": self.realism_preset,
        }[name]

    def set_value(self, name: str, value: Any) -> None:
        """Validate ``value`` for the control ``name`` and apply it from the next step on.

        Raises:
            ParameterError: The value is of the wrong type, non-finite or out of range, or
                the resulting controller cannot be built (e.g. N_C > N_P); nothing changes
                then.
        """
        if name in MODEL_NAMES and name not in CONTROLS:  # as ``load_json``: Ts, friction and gravity stay
            raise ParameterError(name, f"{getattr(JointParams(), name)} (fixed in the lab)", value)
        v = check_value(name, value, self.solvers if name == "solver" else None)
        if name == "N_P" and v < self.gains.N_C:  # name the parameter that was changed, not N_C
            allowed = f"an integer in [N_C={self.gains.N_C}, {CONTROLS['N_P'].hi:g}] (lower N_C first)"
            raise ParameterError("N_P", allowed, v)
        if name in MODEL_NAMES or name in GAIN_NAMES or name == "controller":
            with self._config_lock:
                joint, gains_by = self.joint, dict(self.gains_by_controller)
                ctrl = self.controller_name
                if name == "controller":
                    ctrl = v
                elif name in MODEL_NAMES:
                    joint = dataclasses.replace(joint, **{name: v})
                else:
                    gains_by[ctrl] = dataclasses.replace(gains_by[ctrl], **{name: v})
                self._commit(joint, gains_by, ctrl)
            return
        if name == "realism" or name in HARDWARE or name.startswith("error."):
            with self._config_lock:
                hardware, errors = dict(self.hardware), dict(self.model_error)
                if name == "realism":
                    preset = REALISM[v]
                    hardware = {n: x for n, x in preset.items() if n in HARDWARE}
                    # the preset's plant values as errors of the paper's joint, which it was argued for
                    paper = JointParams()
                    errors = {
                        p: 100.0 * (preset[f"plant.{p}"] / getattr(paper, p) - 1.0) if f"plant.{p}" in preset else 0.0
                        for p in ERRORS
                    }
                elif name in HARDWARE:
                    hardware[name] = v
                else:
                    errors[name[6:]] = v
                realism = self._realism(self.joint, hardware, errors)  # checks every entry first
                effect = _wall_conflict(realism)
                if effect and self.wall_on:
                    off, state = _NOT_BESIDE_WALL[effect]
                    raise ParameterError(effect, f"{off} while the wall stands (no {state} state there)", True)
                with self.lock:
                    self.runner.set_realism(realism)
                    if self.compare is not None:
                        self.compare.share(realism=realism)
                    self.hardware, self.model_error = hardware, errors
                    if name == "realism":
                        self.realism_preset = v
                    self.version += 1
            return
        with self.lock:
            if name == "reference":
                self.reference_name, self.amplitude = v, DEFAULT_AMPLITUDE[v]
                self._set_reference(self.runner.t)
            elif name == "amplitude":
                self.amplitude = v
                self._set_reference(self.live_reference.t_start)
            elif name in ("speed", "max_speed", "paused"):
                setattr(self, name, v)
                self._rebase()
            elif name in ("push", "wall", "tau_push", "q_wall", "k_wall"):
                self._set_interaction(name, v)
            elif name in ("safety", "stop", "tau_stop"):
                if name == "safety":
                    self.safety_on = v
                elif name == "stop":
                    self.stop_rule = v
                else:
                    self.tau_stop = v
                self.runner.safety = self._envelope()
                if self.compare is not None:
                    self.compare.share(safety=self.runner.safety)
            else:  # exaggeration, torque_view, plot_window/back, m_p, release_angle: display and pendulum only
                setattr(self, name, v)
            self.version += 1

    def apply_preset(self, preset: str) -> None:
        """Apply "table-i" (this controller's Table I gains) or "paper" (all defaults)."""
        with self._config_lock:
            if preset == "table-i":
                gains_by = dict(self.gains_by_controller)
                gains_by[self.controller_name] = PRESETS[self.controller_name]
                self._commit(self.joint, gains_by, self.controller_name)
            elif preset == "paper":
                self._commit(JointParams(), dict(PRESETS), self.controller_name)
            else:
                raise ParameterError("preset", "table-i or paper", preset)

    def _build(self, joint: JointParams, gains: Gains, name: str | None = None) -> Controller:
        try:
            return make_controller(name or self.controller_name, joint, gains)
        except ParameterError:
            raise
        except Exception as exc:  # a backend that fails to set up: refuse like a bad value
            raise ParameterError("controller", f"buildable ({type(exc).__name__}: {exc})") from None

    def _realism(
        self, joint: JointParams, hardware: dict[str, Any] | None = None, errors: dict[str, float] | None = None
    ) -> Realism:
        """The realism of these settings for the model ``joint``: its plant K, B, M off by ``errors`` [%]."""
        errors = self.model_error if errors is None else errors
        plant = {f"plant.{p}": getattr(joint, p) * (1.0 + e / 100.0) for p, e in errors.items() if e}
        return Realism.from_settings({**(self.hardware if hardware is None else hardware), **plant})

    @property
    def realism(self) -> Realism:
        """The true plant, sensors and impact model the loop runs with now."""
        return self.runner.realism

    @property
    def scenario(self) -> Scenario:
        """The selected controller's setup now: model, gains, realism, reference and amplitude, safety,
        the pendulum once released (the caller holds ``lock`` for a consistent read)."""
        return Scenario(
            self.controller_name,
            self.joint,
            self.gains,
            self.realism,
            self.reference_name,
            self.amplitude,
            None,
            self.runner.safety,
            self._disturbance(),
        )

    def _disturbance(self) -> ScenarioDisturbance | None:
        """What acts on the link now, as a scenario holds it."""
        d = self.runner.disturbance
        return d if isinstance(d, (PendulumImpact, Push, Wall)) else None

    def _commit(self, joint: JointParams, gains_by: dict[str, Gains], ctrl: str) -> None:
        controller = self._build(joint, gains_by[ctrl], ctrl)  # the slow part, outside self.lock
        realism = self._realism(joint)  # the plant keeps its errors relative to the new model
        switched = ctrl != self.controller_name and self.compare is not None
        with self.lock:  # the loop reads under the lock; the controller first for lock-free readers
            self.runner.set_realism(realism)
            self.runner.set_controller(controller)
            if self.compare is not None:
                self.compare.share(realism=realism)
                self.compare.set_joint(joint, gains_by)
            self.joint, self.gains_by_controller, self.controller_name = joint, gains_by, ctrl
            self.version += 1
        if switched:  # compare mode: another selected run, so the runs start together again
            self._restart(controller)

    # ---- JSON ----------------------------------------------------------------------------

    def to_json(self) -> str:
        """The session's parameters as JSON (joint, every controller's gains, the run, what acts
        on the link).

        The joint, the reference and each controller's gains are read off that controller's
        ``Scenario`` (``settings()``, the names ``load_json`` gives back to ``from_settings``);
        the run's pace, the Hardware folder's preset and model errors, and the pendulum's and
        the Interaction folder's values (a ticked push or wall with them) are the lab's own."""
        with self.lock:
            sc = self.scenario
            each = {k: dataclasses.replace(sc, controller=k, gains=g) for k, g in self.gains_by_controller.items()}
            doc = {
                "format": JSON_FORMAT,
                "controller": sc.controller,
                "reference": {"name": sc.reference, "amplitude": sc.amplitude},
                "joint": _named(sc.settings(), MODEL_NAMES),
                "gains": {k: _named(c.settings(), GAIN_NAMES) for k, c in each.items()},
                "run": {
                    "speed": self.speed,
                    "safety": self.safety_on,
                    "stop": self.stop_rule,
                    "tau_stop": self.tau_stop,
                    "exaggeration": self.exaggeration,
                },
                "hardware": {
                    "realism": self.realism_preset,
                    "errors": dict(self.model_error),
                    "settings": dict(self.hardware),
                },
                "environment": {name: self.value(name) for name in ENVIRONMENT},
            }
        return json.dumps(doc, indent=2)

    def load_json(self, text: str | bytes) -> None:
        """Load parameters saved by ``to_json``; everything is checked before anything changes."""
        try:
            doc = json.loads(text)
        except (ValueError, UnicodeDecodeError) as exc:
            raise ParameterError("file", "JSON saved by this lab", str(exc)[:60]) from None
        if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT:
            raise ParameterError("format", JSON_FORMAT)
        try:
            model = {k: check_value(k, v) for k, v in doc["joint"].items() if k in CONTROLS}
            fixed = JointParams()  # Ts, friction and gravity are not adjustable in the lab
            for k, v in doc["joint"].items():
                if k not in CONTROLS and (k not in MODEL_NAMES or v != getattr(fixed, k)):
                    raise ParameterError(f"joint.{k}"[:40], f"{getattr(fixed, k, 'absent')} (fixed in the lab)", v)
            ctrl = check_value("controller", doc["controller"])
            ref = check_value("reference", doc["reference"]["name"])
            amp = check_value("amplitude", doc["reference"]["amplitude"])
            run = doc.get("run", {})
            speed = check_value("speed", run.get("speed", 1.0))
            safety = check_value("safety", run.get("safety", True))
            stop = check_value("stop", run.get("stop", SPECS["stop"].default))  # absent before the rule was a setting
            tau_stop = None if run.get("tau_stop") is None else check_value("tau_stop", run["tau_stop"])
            exaggeration = check_value("exaggeration", run.get("exaggeration", 10.0))
            hw = doc.get("hardware", {})  # absent in files saved before the Hardware folder: the ideal twin
            preset = check_value("realism", hw.get("realism", "ideal"))
            errors = {p: check_value(f"error.{p}", hw.get("errors", {}).get(p, 0.0)) for p in ERRORS}
            hardware = {}
            for k, v in hw.get("settings", {}).items():
                if k not in HARDWARE:
                    raise ParameterError(f"hardware.{k}"[:40], "one of " + ", ".join(HARDWARE))
                hardware[k] = check_value(k, v)
            realism = self._realism(JointParams(**model), hardware, errors)  # every entry valid together
            env = self._environment(doc.get("environment", {}), realism)
            # each controller the file names: one scenario (the shared settings, its gains), buildable
            shared = {
                **model,
                "reference": ref,
                "amplitude": amp,
                "safety": safety,
                "stop": stop,
                "tau_stop": tau_stop,
                **realism.settings(),
            }
            joint, gains_by = JointParams(**model), dict(PRESETS)
            for name, g in doc["gains"].items():
                check_value("controller", name)
                try:
                    check_names(g, GAIN_NAMES, "a gain")  # a gains entry never sets the joint
                    checked = {
                        k: (check_value(k, v, self.solvers if k == "solver" else None) if k in CONTROLS else v)
                        for k, v in g.items()
                    }
                    sc = Scenario.from_settings({**shared, **checked, "controller": name})
                    self._build(sc.model, sc.gains, name)
                except ParameterError as exc:
                    raise ParameterError(f"gains.{name}.{exc.name}"[:60], exc.allowed, exc.got) from None
                joint, gains_by[name] = sc.model, sc.gains
        except (KeyError, TypeError, AttributeError) as exc:
            raise ParameterError("file", "JSON saved by this lab", f"bad entry {exc}") from None
        with self._config_lock:
            self.hardware, self.model_error, self.realism_preset = hardware, errors, preset
            self._commit(joint, gains_by, ctrl)
        with self.lock:
            self.reference_name, self.amplitude = ref, amp
            self._set_reference(self.runner.t)
            self.speed, self.safety_on, self.exaggeration = speed, safety, exaggeration
            self.stop_rule, self.tau_stop = stop, tau_stop
            self.runner.safety = self._envelope()
            if self.compare is not None:
                self.compare.share(safety=self.runner.safety)
            self.m_p, self.release_angle = env["m_p"], env["release_angle"]
            self.tau_push, self.q_wall, self.k_wall = env["tau_push"], env["q_wall"], env["k_wall"]
            self.pushing = self.wall_on = False
            self._set_interaction("wall" if env["wall"] else "push", env["wall"] or env["push"])
            self._rebase()
            self.version += 1

    @staticmethod
    def _environment(saved: Any, realism: Realism) -> dict[str, Any]:
        """The ``environment`` entry of a file, checked (its defaults where absent, as in files
        saved before it); a push and a wall together, or a wall the realism cannot carry, refused."""
        if not isinstance(saved, dict):
            raise ParameterError("environment", "an object of " + ", ".join(ENVIRONMENT), type(saved).__name__)
        for k in saved:
            if k not in ENVIRONMENT:
                raise ParameterError(f"environment.{k}"[:40], "one of " + ", ".join(ENVIRONMENT))
        env = {k: check_value(k, saved.get(k, default)) for k, default in ENVIRONMENT.items()}
        if env["push"] and env["wall"]:
            raise ParameterError("environment.wall", "false while push is true (one thing acts on the link)", True)
        effect = _wall_conflict(realism) if env["wall"] else None
        if effect:
            state = _NOT_BESIDE_WALL[effect][1]
            raise ParameterError(
                "environment.wall", f"false while {effect} is on (the wall's stepper has no {state} state)", True
            )
        return env

    # ---- running -------------------------------------------------------------------------

    def _new_runner(self, controller: Controller) -> Runner:
        self.live_reference = LiveReference(self.reference_name, self.amplitude, 0.0, Ts=self.joint.Ts)
        # LiveReference has the reference interface the Runner uses (evaluate, duration, final)
        ref = cast(Reference, self.live_reference)
        return Runner(controller, ref, safety=self._envelope(), realism=self._realism(self.joint))

    def _envelope(self) -> SafetyEnvelope:
        """The safety envelope of the Run folder: on/off and the stop rule."""
        return SafetyEnvelope(enabled=self.safety_on, stop=self.stop_rule, tau_stop=self.tau_stop)

    def _set_reference(self, t_start: float) -> None:
        """Use the current reference and amplitude, started at ``t_start`` [s]."""
        self.live_reference = LiveReference(self.reference_name, self.amplitude, t_start, Ts=self.joint.Ts)
        self.runner.reference = cast(Reference, self.live_reference)
        if self.compare is not None:
            self.compare.share(reference=self.runner.reference)

    def reset(self) -> None:
        """Start over at rest at t = 0 with the current parameters (history cleared)."""
        with self._config_lock:
            self._restart(self._build(self.joint, self.gains))

    def _restart(self, controller: Controller) -> None:
        """``reset`` with ``controller`` built (the caller holds ``_config_lock``)."""
        with self.lock:
            self._end_script(completed=False)
            self.runner = self._new_runner(controller)
            # a ticked push or wall stays: pushing from t = 0, or standing (the pendulum does not)
            if self.wall_on:
                self.runner.disturbance = Wall(q_wall=self.q_wall, k_wall=self.k_wall)
            elif self.pushing:
                self.runner.disturbance = Push(tau_push=self.tau_push, t_push=0.0)
            self.compare = self._new_compare()
            self.history.clear()
            self.deadline_misses = 0
            self.steps_total = 0
            self.stop_event = None
            self.pendulum_release_t = None
            self._rebase()
            self.version += 1

    def _set_interaction(self, name: str, v: Any) -> None:
        """A push or the wall on or off, or their values (the caller holds ``lock``). One thing
        acts on the link at a time: the pendulum, a push or the wall; a new one replaces it."""
        effect = _wall_conflict(self.runner.realism) if name == "wall" and v else None
        if effect:
            state = _NOT_BESIDE_WALL[effect][1]
            raise ParameterError("wall", f"off while {effect} is on (the wall's stepper has no {state} state)", v)
        if name == "push":
            self.pushing, self.wall_on = v, self.wall_on and not v
        elif name == "wall":
            self.wall_on, self.pushing = v, self.pushing and not v
        else:  # tau_push, q_wall, k_wall
            setattr(self, name, v)
        d, t = self.runner.disturbance, self.t
        new: Disturbance | None = d
        if self.wall_on:
            if not (isinstance(d, Wall) and (d.q_wall, d.k_wall) == (self.q_wall, self.k_wall)):
                new = Wall(q_wall=self.q_wall, k_wall=self.k_wall)
        elif self.pushing:
            if not (isinstance(d, Push) and d.tau_push == self.tau_push and d.t_release > t):
                new = Push(tau_push=self.tau_push, t_push=t)  # from now, with the torque of now
        elif isinstance(d, Wall):
            new = None
        elif isinstance(d, Push) and d.t_release > t:  # let go now; one not yet begun is no push
            new = dataclasses.replace(d, t_release=t) if t > d.t_push else None
        if new is not d:
            self.runner.disturbance = new
            if self.compare is not None:
                self.compare.share(disturbance=self._disturbance())

    def release_pendulum(self) -> float:
        """Release the pendulum now; it strikes the link its ``swing_time`` later. Returns t_impact [s]."""
        with self.lock:
            t = self.t
            self.pendulum_release_t = t
            self.pushing = self.wall_on = False  # the pendulum takes their place
            self.runner.disturbance = d = PendulumImpact(m_p=self.m_p, release_angle=self.release_angle).released_at(t)
            if self.compare is not None:
                self.compare.share(disturbance=self.runner.disturbance)
            return d.t_impact

    def _new_compare(self) -> CompareRuns | None:
        """The compared runs for ``compare_with``, at the (new) runner's state; None when off."""
        others = tuple(n for n in self.compare_with if n != self.controller_name)
        if not others:
            return None
        return CompareRuns(self.controller_name, others, self.runner, self.gains_by_controller, self.history.capacity)

    @property
    def robot(self) -> str:
        """The Robot the tab runs: "joint" (this session's joint) or an arm's name."""
        arm = self.arm
        return "joint" if arm is None else arm.name

    def set_robot(self, name: Any, **arm_options: Any) -> None:
        """Run the joint (``"joint"``) or a fresh arm (``arm-2``, ``arm-3``: an ``ArmSession``,
        ``arm_options`` passed to it); the joint waits where it is meanwhile and goes on after.

        Raises:
            ParameterError: an unknown robot, or an arm while compare mode or a lesson's run is on.
        """
        name = check_robot(name)
        if name == self.robot:
            return
        arm = ArmSession(name, **arm_options) if name != "joint" else None  # built outside the loop's lock
        with self.lock:
            if arm is not None and (self.compare is not None or self.script is not None):
                arm.close()
                what = "compare mode" if self.compare is not None else "a lesson's run"
                raise ParameterError("robot", f"joint while {what} is on (not on the arm yet)", name)
            old, self.arm = self.arm, arm
            self._rebase()  # the joint goes on from where it waited, not catching up
            self.version += 1
        if old is not None:
            old.close()

    def _joint_only(self, what: str) -> None:
        """Refuse ``what`` while the Robot is an arm (it works on the single joint only so far)."""
        if self.arm is not None:
            raise ParameterError("robot", f"joint for {what} (not on the arm yet)", self.arm.name)

    def set_compare(self, names: tuple[str, ...]) -> None:
        """Run ``names`` beside the selected controller (at most 4 others; () ends compare mode).

        The runs start together: the session resets, at rest at t = 0.

        Raises:
            ParameterError: an unknown controller, or more than 5 runs in all.
        """
        if names:
            self._joint_only("compare mode")
        if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
            raise ParameterError("compare", "a list of controller names", str(names)[:60])
        known = controller_names()
        others = tuple(dict.fromkeys(n for n in names if n != self.controller_name))
        for n in others:
            if n not in known:
                raise ParameterError("compare", "controllers among " + ", ".join(known), n[:40])
        if len(others) > 4:
            raise ParameterError("compare", "at most 4 controllers beside the selected one (5 runs)", len(others))
        with self._config_lock:
            self.compare_with = others
            self._restart(self._build(self.joint, self.gains))

    def clock(self) -> int:
        """The session's step count: the selected run's, or the furthest compared run's."""
        k = self.runner.k
        return k if self.compare is None else max(k, self.compare.k)

    def _rebase(self) -> None:
        self._wall0 = time.perf_counter()
        self._k0 = self.clock()

    def lag_s(self) -> float:
        """How far the loop is behind real-time pacing now [s of wall time] (0 when paused)."""
        with self.lock:
            if not self.running or self.flat_out:
                return 0.0
            Ts = self.runner.plant.params.Ts
            due = (time.perf_counter() - self._wall0) * self.speed / Ts - (self.clock() - self._k0)
            return max(0.0, due * Ts / self.speed)

    @property
    def running(self) -> bool:
        """Stepping (not paused, and some run not stopped by the safety envelope)."""
        if self.paused:
            return False
        return self.runner.stop is None or (self.compare is not None and not self.compare.all_stopped())

    def run_due(self, now: float | None = None, *, budget_steps: int = MAX_CHUNK, budget_s: float = 0.002) -> int:
        """Advance the steps due by real-time pacing at ``speed`` (at most ``budget_steps``).

        The steps run in sub-chunks of ``SUB_CHUNK`` and stop once ``budget_s`` of wall
        time is used, so a session made slow (a slow QP solver, a long horizon) falls
        behind on its own instead of holding up every other session. Returns the number
        of steps taken. With ``max_speed`` it takes up to ``budget_steps``; a scripted run
        keeps its marks as under the scheduler (``run_steps``).
        """
        with self.lock:
            return self._advance(self.due_steps(now, budget_steps), budget_s)

    def due_steps(self, now: float | None = None, budget_steps: int = MAX_CHUNK) -> int:
        """The steps real-time pacing at ``speed`` asks for now, at most ``budget_steps`` (0 when
        not running); a backlog beyond ``MAX_LAG`` is dropped here. The caller holds ``lock``."""
        if self.arm is not None:
            return self.arm.due_steps(now, budget_steps)
        if not self.running:
            return 0
        if self.flat_out:
            return budget_steps
        now = time.perf_counter() if now is None else now
        Ts = self.runner.plant.params.Ts
        due = int((now - self._wall0) * self.speed / Ts) - (self.clock() - self._k0)
        lag_steps = MAX_LAG * self.speed / Ts
        if due > lag_steps:  # fell behind (machine overloaded): drop the backlog
            self.dropped_s += (due - lag_steps) * Ts / self.speed
            self._wall0 = now - lag_steps * Ts / self.speed
            self._k0 = self.clock()
            due = int(lag_steps)
        return min(due, budget_steps)

    def batch_key(self) -> Hashable | None:
        """The key of the sessions whose steps the scheduler may take as one batch with this one's
        (``runner_batch.batchable``), or None: flat out, compare mode, or the measured loop
        step alone. The caller holds ``lock``."""
        if self.flat_out or self.compare is not None or not self.running or self.arm is not None:
            return None
        return batchable(self.runner)

    @property
    def flat_out(self) -> bool:
        """Stepping as fast as the scheduler allows: "as fast as possible", or a scripted run."""
        return self.max_speed or self.script is not None

    def start_script(
        self, t_end: float, t_release: float | None, done: Callable[[bool], None], *, from_rest: bool = False
    ) -> None:
        """Run flat out to ``t_end`` [s], releasing the pendulum at ``t_release`` [s] (at once if
        that has passed), then pause; ``done`` as ``Script`` says. With ``from_rest`` the session
        first resets to rest at t = 0 (a lesson step's Run: the same run whenever it is clicked),
        in one critical section with the start, so no live step comes between.
        The scheduler steps it in slices of its fair share (``run_steps``), as the headless
        ``lessons.advance`` would in one go; a reset cancels it."""
        self._joint_only("a lesson's run")
        if not from_rest:
            with self.lock:
                self._start_script(Script(round(t_end / self.joint.Ts), t_release, done))
            return
        with self._config_lock:  # the lock order of ``reset``: config, then the loop's
            controller = self._build(self.joint, self.gains)
            with self.lock:
                self.script = None  # replaced, not cancelled: its owner hears of this run's end
                self._restart(controller)
                self._start_script(Script(round(t_end / self.joint.Ts), t_release, done))

    def _start_script(self, script: Script) -> None:
        """Start ``script`` (``lock`` held), replacing a run under way without telling its owner."""
        self.script = script
        self.paused = False
        self._rebase()
        self.version += 1
        if self.clock() >= script.k_end:
            self._end_script(completed=True)

    def _end_script(self, *, completed: bool) -> None:
        """End the scripted run, if any (``lock`` held): paused at its end, its owner told."""
        script, self.script = self.script, None
        if script is None:
            return
        if completed:
            self.paused = True
            self._rebase()
            self.version += 1
        script.done(completed)

    def run_steps(self, n: int, now: float | None = None) -> int:
        """Advance at most ``n`` of the steps due now (the scheduler's share for this session), in
        sub-chunks of ``SUB_CHUNK``; a scripted run releases its pendulum and ends at its marks.
        Returns the steps taken."""
        arm = self.arm
        if arm is not None:
            return arm.run_steps(n, now)
        with self.lock:
            return self._advance(self.due_steps(now, n))

    def _advance(self, n: int, budget_s: float | None = None) -> int:
        """Take up to ``n`` steps (``lock`` held) in sub-chunks, stopping after ``budget_s`` of wall
        time if given; a scripted run's chunks end at its release and its end, so any slicing
        takes the same steps as ``lessons.advance``. Returns the steps taken."""
        start, done = time.perf_counter(), 0
        while done < n and self.running:
            chunk = min(SUB_CHUNK, n - done)
            script = self.script
            if script is not None:  # the marks of ``lessons.advance``, so both take the same steps
                Ts = self.joint.Ts
                if script.t_release is not None and self.pendulum_release_t is None:
                    if self.t >= script.t_release - Ts / 2:
                        self.release_pendulum()
                    else:
                        chunk = min(chunk, max(1, round(script.t_release / Ts) - self.clock()))
                chunk = min(chunk, script.k_end - self.clock())
                if chunk <= 0:
                    break
            taken = self.step(chunk)
            if taken == 0:
                break
            done += taken
            if budget_s is not None and time.perf_counter() - start > budget_s:
                break
        script = self.script
        if script is not None and (self.clock() >= script.k_end or not (self.running or self.paused)):
            self._end_script(completed=True)
        return done

    def take(self, block: Block) -> None:
        """Keep the log of steps the scheduler took for this session's runner in a batch (``lock`` held)."""
        self._record(block)

    def step(self, n: int) -> int:
        """Advance every run n steps on the one clock and keep their logs (the caller holds
        ``lock``); a stopped run takes none. Returns the steps the clock moved."""
        block = self.runner.advance(n)
        self._record(block)
        compare = self.compare
        if compare is None:
            return len(block.t)
        compare.record_main(block, self.joint.tau_max)
        compare.advance(n, self.joint.tau_max)
        return n

    def _record(self, block: Block) -> None:
        n = len(block.t)
        if n:
            self.history.extend(csv_rows(block, self.runner.plant.params.K))
            self.deadline_misses += int(np.count_nonzero(block.column("qp_solve_s") > self.joint.Ts))
            self.steps_total += n
        if block.stop is not None:
            self.stop_event = block.stop

    @property
    def t(self) -> float:
        """Simulated time [s] (in compare mode the clock of every run)."""
        return self.clock() * self.joint.Ts

    def report(self) -> tuple[str, dict[str, bytes]]:
        """The lab report of the comparison: its HTML and each run's CSV (file name → bytes).

        The report reruns the comparison headless from t = 0 to now (at most ``REPORT_MAX_S``),
        on the lab's live reference, with the settings of now (``compare_runs.live_runs``): with
        no setting changed on the way its table is the live ranking's figures, and the
        ``fjmpc-lab compare --repeat`` command it prints reproduces its table; changes on the way
        are listed in it (the rerun has the settings of the end from the start).

        Raises:
            ParameterError: compare mode is off (the report compares at least two runs).
        """
        from fjmpc_lab.runs.lockstep import Setup
        from fjmpc_lab.runs.report import render
        from fjmpc_lab.session.compare_runs import REPORT_MAX_S, live_runs

        with self.lock:
            if self.compare is None:
                raise ParameterError("compare", "at least one controller ticked under Compare for a report")
            names = self.compare.names
            clock = self.t
            steps = max(1, min(self.clock(), round(REPORT_MAX_S / self.joint.Ts)))
            duration = float(f"{steps * self.joint.Ts:.12g}")  # k·Ts without its rounding error: the same steps
            d = self._disturbance()
            if isinstance(d, PendulumImpact) and d.t_impact >= duration:
                d = None  # it strikes after the report's end
            sc = dataclasses.replace(self.scenario, duration=duration, safety=self._envelope(), disturbance=d)
            setup = Setup.of(names, sc, {n: self.gains_by_controller[n] for n in names})
            changes = tuple(self.compare.changes)
        runs = live_runs(setup, steps)  # off the loop: the tab's worker runs this
        csvs = {
            f"{setup.reference}_{n}.csv": ",".join(CSV_COLUMNS).encode()
            + b"\n"
            + format_rows(np.column_stack([tr.columns[c] for c in CSV_COLUMNS]))
            for n, tr in runs.items()
        }
        html = render(setup, runs, csv_files=tuple(csvs), changes=changes, repeat=True, clock=clock, rerun=True)
        return html, csvs

    def csv_bytes(self) -> bytes:
        """The kept history as CSV, the columns of ``fjmpc-lab run`` (``CSV_COLUMNS``)."""
        with self.lock:
            data = self.history.last()
        return ",".join(CSV_COLUMNS).encode() + b"\n" + format_rows(data)
