"""The Lessons tab over a raw websocket client: a step set up, predicted, run and judged."""

from __future__ import annotations

import pytest
from _util import pick, wait

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")


def test_a_student_sets_up_predicts_runs_and_gets_the_verdict(lab) -> None:  # noqa: ANN001
    """torque-limits, step 1 (SP on the chirp): Set up gives the session the step's state and the
    panel shows it; the wrong prediction after Run is judged wrong with the right answer and
    the measured peak; the right one is judged right; a forged option is refused."""
    rc, lab = lab
    tab = lab.lessons
    title = next(t for t in tab._titles() if "Torque limits" in t)
    pick(rc, tab.lesson, title)
    wait(lambda: tab.current_lesson().id == "torque-limits" and "chirp" in tab.text.content)
    step = tab.current_step()
    assert step.number == 1 and step.prediction.kind == "choice"
    pick(rc, tab.setup_button, True)
    wait(lambda: lab.session.controller_name == "sp" and lab.session.reference_name == "chirp")
    wait(lambda: lab.panel.inputs["controller"].value == "sp")  # the controls follow the set-up
    wrong = next(o for o in tab.choice.options if not o.startswith(str(step.prediction.answer) + ":"))
    pick(rc, tab.choice, wrong)
    wait(lambda: tab.choice.value == wrong)
    pick(rc, tab.run_button, True)
    wait(lambda: lab.session.paused and "now Check" in tab.verdict.content, timeout=60.0)
    assert lab.session.t >= step.duration - 1e-9 or lab.session.stop_event is not None
    pick(rc, tab.check_button, True)
    wait(lambda: "It did not" in tab.verdict.content)
    assert f"*{step.prediction.answer}*" in tab.verdict.content and tab.progress[("torque-limits", 1)].held is False
    right = next(o for o in tab.choice.options if o.startswith(str(step.prediction.answer) + ":"))
    pick(rc, tab.choice, right)
    wait(lambda: tab.choice.value == right)
    pick(rc, tab.check_button, True)
    wait(lambda: "Your prediction held" in tab.verdict.content)
    assert tab.progress[("torque-limits", 1)].held is True
    pick(rc, tab.choice, "z: forged")  # not an offered option: the gate refuses it
    wait(lambda: any("prediction" in m for m in lab.panel.refused))
    assert tab.choice.value == right


def test_a_number_prediction_is_judged_within_its_tolerance(lab) -> None:  # noqa: ANN001
    """The first number step of the shipped lessons: the lesson's own answer holds, and a number
    far outside the tolerance does not; a non-finite number is refused at the gate."""
    rc, lab = lab
    tab = lab.lessons
    found = next((i, s) for i, les in enumerate(tab.lessons) for s in les.steps if s.prediction.kind == "number")
    i, step = found
    pick(rc, tab.lesson, tab._titles()[i])
    wait(lambda: tab.current_lesson() is tab.lessons[i])
    pick(rc, tab.step, str(step.number))
    wait(lambda: tab.current_step() is step and tab.number.visible)
    pick(rc, tab.setup_button, True)
    pick(rc, tab.run_button, True)
    wait(lambda: lab.session.paused and "now Check" in tab.verdict.content, timeout=60.0)
    pick(rc, tab.number, float(step.prediction.answer))
    wait(lambda: tab.number.value == float(step.prediction.answer))
    pick(rc, tab.check_button, True)
    wait(lambda: "Your prediction held" in tab.verdict.content)
    pick(rc, tab.number, float(step.prediction.answer) + 100 * step.prediction.tolerance + 1.0)
    wait(lambda: tab.number.value != float(step.prediction.answer))
    pick(rc, tab.check_button, True)
    wait(lambda: "It did not" in tab.verdict.content)
    pick(rc, tab.number, float("nan"))
    wait(lambda: any("prediction" in m and "finite" in m for m in lab.panel.refused))
