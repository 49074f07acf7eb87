"""A lesson step on the lab's own session: set up, run, measure, judge. No GUI here.

A step is a deterministic experiment: ``setup`` puts the session in the step's state at
rest, paused; ``run`` runs exactly the step's script from t = 0 (its ``run`` seconds, the
pendulum released at its ``release`` time) and pauses; the measure reads that run's own
``Record``. Everything goes through ``LabSession``'s public methods (``set_value`` validates
like a slider, ``apply_preset``, ``reset``, ``release_pendulum``) and, to run at full speed,
its ``step`` under its ``lock``, the marks the scheduler's ``run_steps`` keeps for a
scripted run, so the lab's Run and this headless run take the same steps. A student who
changed something after setting up is judged on what ran.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.lessons.format import Lesson, LessonError, Step
from fjmpc_lab.lessons.measures import MEASURES, MeasureError, measure_rows

if TYPE_CHECKING:
    from fjmpc_lab.engine.controllers import Controller
    from fjmpc_lab.engine.params import Gains, JointParams
    from fjmpc_lab.engine.realism import Realism
    from fjmpc_lab.engine.safety import SafetyStop
    from fjmpc_lab.session.lab_session import LabSession

CHUNK = 500  #: steps per ``Runner.advance`` call when running at full speed [steps]
#: what setting up restores before a step's own values: everything that changes what runs
DEFAULTS = (
    *("realism", "controller", "reference", "safety", "stop", "m_p", "release_angle"),
    *("push", "wall", "tau_push", "q_wall", "k_wall"),
)
#: set first, in this order: a preset resets the hardware entries, gains belong to the controller
FIRST = ("realism", "controller", "reference")


@dataclass(frozen=True)
class Verdict:
    """Whether a prediction held: the right answer, the measured value and the explanation."""

    correct: bool
    right_answer: str | float  #: a choice's key, or the measured number
    measured: float | bool
    explanation: str


def _ordered(step: Step, session: LabSession) -> list[tuple[str, Any]]:
    values = dict(step.setup)
    order = [n for n in FIRST if n in values] + [n for n in values if n not in FIRST]
    if "N_P" in values and "N_C" in values and values["N_P"] < session.value("N_C"):
        order.remove("N_C")
        order.insert(order.index("N_P"), "N_C")  # a shorter horizon: lower N_C first
    return [(n, values[n]) for n in order]


def setup(session: LabSession, step: Step) -> None:
    """Put ``session`` in the step's state: the lab's defaults, the step's values, at rest, paused.

    Compare mode ends (a step is one run); the view (speed, plot window, torque view unless
    the step sets it) stays as the student has it. Paused first, so no live step runs between
    the values (a scripted run under way is cancelled by the reset).

    Raises:
        ParameterError: a value the session refuses in combination (e.g. N_C > N_P).
    """
    session.set_value("paused", True)
    if session.compare_with:
        session.set_compare(())  # a step is one run: compare mode ends
    session.apply_preset("paper")  # the paper's joint, every controller's Table I gains
    for name in DEFAULTS:
        session.set_value(name, SPECS[name].default if name != "realism" else "ideal")
    for name, value in _ordered(step, session):
        session.set_value(name, value)
    session.reset()


def advance(session: LabSession, step: Step, t_end: float) -> int:
    """Step ``session`` at full speed up to ``t_end`` [s] (or its safety stop); returns the steps taken.

    Releases the pendulum when the run passes the step's ``release`` time (at once if the
    session is already past it and has not released it), so the lab may call this in chunks
    (its own pacing) or once. Compared runs, if a student turned compare mode on after
    setting up, take the same steps, through ``LabSession.step``.
    """
    Ts = session.joint.Ts
    k_end, done = round(t_end / Ts), 0
    while session.clock() < k_end and session.running:
        with session.lock:
            if step.release is not None and session.pendulum_release_t is None and session.t >= step.release - Ts / 2:
                session.release_pendulum()
            k_stop = k_end  # the next stop: the release, then the end
            if step.release is not None and session.pendulum_release_t is None:
                k_stop = round(step.release / Ts)
            taken = session.step(min(CHUNK, max(1, k_stop - session.clock())))
            if taken == 0:  # nothing more to step (stopped)
                break
            done += taken
    return done


def run(session: LabSession, step: Step) -> int:
    """Run the step's script: from rest (t = 0, the session's values now) for its ``run`` seconds,
    the pendulum released at its ``release`` time, then paused. Returns the steps taken."""
    session.reset()
    session.set_value("paused", False)
    try:
        return advance(session, step, step.duration)
    finally:
        session.set_value("paused", True)


@dataclass(frozen=True)
class Record:
    """One run's own record, taken at its end: what a step's measure reads (a ``measures.Source``).

    Later changes to the session (a student unpausing, a new controller) do not reach it: the
    rows are a copy, and the controller, model and plant are the objects that ran.
    """

    rows: np.ndarray  #: the history's rows (``CSV_COLUMNS``), oldest first
    joint: JointParams
    gains: Gains
    controller_name: str
    controller: Controller
    realism: Realism
    stop_event: SafetyStop | None
    t_impact: float | None  #: when the pendulum released in this run struck the link [s], or None
    t_end: float  #: the session's time at the end of the run [s]

    @classmethod
    def of(cls, session: LabSession) -> Record:
        """The record of ``session`` now (its lock taken: a consistent copy)."""
        with session.lock:
            d = session.runner.disturbance
            hit = getattr(d, "t_impact", None) if session.pendulum_release_t is not None else None
            return cls(
                session.history.last(),
                session.joint,
                session.gains,
                session.controller_name,
                session.controller,
                session.realism,
                session.stop_event,
                None if hit is None else float(hit),
                session.t,
            )


@dataclass(frozen=True)
class Outcome:
    """A step's measure of one run, or why the run never reached the event the step measures."""

    measured: float | bool | None  #: None: not reached (``missed`` says why)
    missed: str = ""


def measure(session: LabSession, step: Step) -> float | bool:
    """The step's measure of ``session`` as it is now (``MeasureError`` if it holds no data for it)."""
    m = step.measure
    return measure_rows(rec := Record.of(session), rec.rows, m.quantity, m.t_from, m.t_to)


def outcome(step: Step, record: Record) -> Outcome:
    """The step's measure of ``record``, or ``missed`` when the run never reached its event.

    Not reached: the pendulum's strike came after the window's start (a window that starts
    after the release reads what follows the strike) or after the window's end; the run
    (a safety stop) ended before the window; or the measure read nothing it can use (too few
    oscillations, no step). Each is said in one line instead of judged as a normal run.
    """
    m = step.measure
    Ts = record.joint.Ts
    end = record.t_end if m.t_to is None else min(record.t_end, m.t_to)
    stop_t = record.stop_event.t if record.stop_event is not None else None  # (the selected run's, in compare mode)
    if stop_t is not None and stop_t < m.t_from - Ts / 2 and MEASURES[m.quantity].needs_rows:
        stop = f"the safety stop at t = {stop_t:.3g} s"
        return Outcome(None, f"{stop} came before the measure's window, from t = {m.t_from:g} s")
    if step.release is not None:
        due = m.t_from if m.t_from > step.release else end
        if record.t_impact is None or record.t_impact > due + Ts / 2:
            when = "never came" if record.t_impact is None else f"came at t = {record.t_impact:.3g} s"
            return Outcome(None, f"the pendulum's strike {when}, not by t = {due:.3g} s as the step measures")
    try:
        return Outcome(measure_rows(record, record.rows, m.quantity, m.t_from, m.t_to))
    except MeasureError as exc:
        return Outcome(None, str(exc))


def setup_print(session: LabSession) -> str:
    """What decides a run of ``session``, as text: equal before and after means nothing that runs
    was changed (the view, the speed and the 3-D exaggeration left out: they change no run)."""
    doc = json.loads(session.to_json())
    for view in ("speed", "exaggeration"):
        doc["run"].pop(view, None)
    doc["pendulum"] = [session.m_p, session.release_angle]
    doc["compare"] = list(session.compare_with)
    return json.dumps(doc, sort_keys=True)


def _format(step: Step, x: float | bool) -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    unit = MEASURES[step.measure.quantity].unit
    return f"{x:.3g}" + (f" {unit}" if unit else "")


def verdict(step: Step, answer: str | float, measured: float | bool) -> Verdict:
    """Judge the student's ``answer`` (a choice's key or a number) against the ``measured`` value."""
    p = step.prediction
    text = step.explain.replace("{measured}", _format(step, measured))
    if step.check is not None:
        right: str | float = step.check.right(measured)
        return Verdict(answer == right, right, measured, text)
    if isinstance(answer, bool) or not isinstance(answer, (int, float)):
        return Verdict(False, float(measured), measured, text)
    return Verdict(abs(float(answer) - float(measured)) <= p.tolerance, float(measured), measured, text)


def run_step(session: LabSession, step: Step) -> float | bool:
    """Set up, run and measure one step; returns the measured value (``MeasureError``: none)."""
    setup(session, step)
    run(session, step)
    return measure(session, step)


def check_setups(lessons: list[Lesson], session: LabSession | None = None) -> None:
    """Apply every step's setup to a session (no run): refused combinations as ``LessonError``."""
    from fjmpc_lab.errors import ParameterError
    from fjmpc_lab.session.lab_session import LabSession

    s = session or LabSession()
    for les in lessons:
        for st in les.steps:
            try:
                setup(s, st)
            except ParameterError as exc:
                raise LessonError(f"{les.path.name}: step {st.number}: setup.{exc.name}", str(exc)) from None


def check_facts(lesson: Lesson, step: Step, session: LabSession) -> None:
    """Each stated fact of ``step`` measured on the session's run of it: ``LessonError`` if one is off."""
    rec = Record.of(session)
    for i, f in enumerate(step.facts, 1):
        m = f.measure
        where = f"{lesson.path.name}: step {step.number}: fact {i}"
        try:
            x = float(measure_rows(rec, rec.rows, m.quantity, m.t_from, m.t_to))
        except MeasureError as exc:
            raise LessonError(where, str(exc)) from None
        if not abs(x - f.value) <= f.tolerance:
            raise LessonError(where, f"{m.quantity} is {x:.6g}, the lesson says {f.value:g} ± {f.tolerance:g}")


def run_lesson(lesson: Lesson, session: LabSession | None = None) -> list[tuple[Step, float | bool, Verdict]]:
    """Every step of ``lesson`` run headless, judged with the lesson's own answer; its stated
    facts (``[[step.fact]]``) checked on the same run (``LessonError`` if one is off)."""
    from fjmpc_lab.session.lab_session import LabSession

    s = session or LabSession()
    out = []
    for st in lesson.steps:
        try:
            x = run_step(s, st)
        except MeasureError as exc:
            raise LessonError(f"{lesson.path.name}: step {st.number}: measure", str(exc)) from None
        check_facts(lesson, st, s)
        out.append((st, x, verdict(st, st.prediction.answer, x)))
    return out
