"""A lesson step on the lab's own session: set up, run, measure, judge. No GUI here.

Everything goes through ``LabSession``'s public methods (``set_value`` validates like a
slider, ``apply_preset``, ``reset``, ``release_pendulum``) and, to run at full speed, its
``runner`` under its ``lock``, recorded into its history exactly as ``run_due`` does. The
measure reads the session as it is afterwards, so a student who changed something after
setting up is judged on what ran.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.lessons.format import Lesson, LessonError, Step
from fjmpc_lab.lessons.measures import MEASURES, MeasureError, measure_session

if TYPE_CHECKING:
    from fjmpc_lab.session.lab_session import LabSession

CHUNK = 500  #: steps per ``Runner.advance`` call when running at full speed [steps]
#: what setting up restores before a step's own values: everything that changes what runs
DEFAULTS = ("realism", "controller", "reference", "safety", "m_p", "release_angle", "paused")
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
    """Put ``session`` in the step's state: the lab's defaults, the step's values, reset to rest.

    Compare mode ends (a step is one run); the view (speed, plot window, torque view unless
    the step sets it) stays as the student has it.

    Raises:
        ParameterError: a value the session refuses in combination (e.g. N_C > N_P).
    """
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
    """Run the step's ``run`` seconds from where the session is (after ``setup``: from rest)."""
    return advance(session, step, step.duration)


def measure(session: LabSession, step: Step) -> float | bool:
    """The step's measure of ``session`` as it is now (``MeasureError`` if it holds no data for it)."""
    m = step.measure
    return measure_session(session, m.quantity, m.t_from, m.t_to)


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
    """Set up, run and measure one step; returns the measured value."""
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


def run_lesson(lesson: Lesson, session: LabSession | None = None) -> list[tuple[Step, float | bool, Verdict]]:
    """Every step of ``lesson`` run headless, judged with the lesson's own answer."""
    from fjmpc_lab.session.lab_session import LabSession

    s = session or LabSession()
    out = []
    for st in lesson.steps:
        try:
            x = run_step(s, st)
        except MeasureError as exc:
            raise LessonError(f"{lesson.path.name}: step {st.number}: measure", str(exc)) from None
        out.append((st, x, verdict(st, st.prediction.answer, x)))
    return out
