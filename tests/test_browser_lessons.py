"""Lesson verdicts in real Chromium at a student's pace: the same as the headless run.

One page (1280×720). The two-time-scales lesson (01) and the impact lesson (06), every step,
clicked in the on-screen order Set up → Run → Check, the student typing or choosing the
lesson's own answer (4.95 Hz, 290 N·m/rad, 0.78 rad/s: decimals as typed). Covered:

- waits of 0 and 5 s between the clicks, at the lab's speed 0.1× and 1× (set in the page's
  "Simulation speed" box): every step of both lessons;
- a wait of 30 s between the clicks, with the lab resumed (Pause clicked) during the wait
  after Set up, at 0.1× and 1×: step 2 of lesson 01 (K from the frequency) and step 1 of
  lesson 06 (SP one second after the strike), the two verdicts the issue saw go wrong.

Each gives the verdict of ``run_step`` on a fresh session, and the measured value the server
kept equals the headless one to 1e-9; the page shows it to its 3 digits. The progress JSON
holds 4.95 and 0.78 as typed. A table of every case is printed (``-s`` shows it).
"""

from __future__ import annotations

import json
import re

import pytest
from test_app_browser import PAGE_MS, _choose, _control, _lessons, _number_box, _open, _wait, browser  # noqa: F401

from fjmpc_lab.app.server import LabServer
from fjmpc_lab.lessons import lab_lessons, run_step, verdict
from fjmpc_lab.session.lab_session import LabSession

pytestmark = [
    pytest.mark.browser,
    pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection"),
]

LESSONS = {les.id: les for les in lab_lessons()}
PAIRS = ("two-time-scales", "impact")
LONG = {("two-time-scales", 2), ("impact", 1)}  #: the steps also clicked with 30 s waits
RUN_MS = 120_000  #: a 3 s step's run flat out on a busy 2-core machine [ms]


def _headless(lesson: str, number: int) -> float | bool:
    return run_step(LabSession(), LESSONS[lesson].steps[number - 1])


def _set_speed(page, lab, speed: float) -> None:  # noqa: ANN001
    page.get_by_role("tab", name="Lab").click()
    box = _number_box(page, "Simulation speed")
    box.fill(f"{speed:g}")
    box.press("Enter")
    _wait(lambda: lab.session.speed == speed)
    _lessons(page)


def _resume(page, lab) -> None:  # noqa: ANN001
    """The student presses Resume in the Lab tab while thinking (Set up paused it): the loop runs live."""
    page.get_by_role("tab", name="Lab").click()
    page.get_by_role("button", name="Resume", exact=True).click()
    _wait(lambda: not lab.session.paused)
    _lessons(page)


def _pick(page, label: str, option: str) -> None:  # noqa: ANN001
    """Choose ``option`` in the dropdown labelled exactly ``label`` (other labels contain "Step")."""
    cid = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first.get_attribute("for")
    page.locator(f'[id="{cid}"]').click()
    page.get_by_role("option", name=option, exact=True).click()


def _show(page, tab, lesson: str, number: int) -> None:  # noqa: ANN001
    les = LESSONS[lesson]
    if tab.current_lesson().id != lesson:
        title = next(t for t in tab._titles() if t.endswith(les.title))
        _choose(page, "Lesson", title)
        _wait(lambda: tab.current_lesson().id == lesson and f"step 1 of {len(les.steps)}" in tab.text.content)
    if tab.current_step().number != number:
        _pick(page, "Step", str(number))
    _wait(lambda: f"step {number} of {len(les.steps)}" in tab.text.content)
    page.get_by_text(f"step {number} of {len(les.steps)}", exact=False).first.wait_for(timeout=PAGE_MS)


def _predict(page, tab, lesson: str, number: int) -> None:  # noqa: ANN001
    """Type or choose the lesson's own answer, as a student would."""
    p = LESSONS[lesson].steps[number - 1].prediction
    if p.kind == "choice":
        option = next(o for o in tab.choice.options if o.startswith(f"{p.answer}:"))
        _pick(page, "Your prediction", option)
        _wait(lambda: tab.choice.value == option)
    else:
        box = _number_box(page, f"Your prediction [{p.unit}]")
        box.fill(f"{p.answer:g}")
        box.press("Tab")
        _wait(lambda: tab.number.value == float(p.answer))


def _verdict_text(page) -> str:
    held = page.get_by_text(re.compile(r"Your prediction held|It did not|Not judged")).first
    held.wait_for(timeout=PAGE_MS)
    return held.locator("xpath=../..").inner_text()


TABLE: list[tuple] = []  #: every case's row, printed at the end of the module


@pytest.fixture(scope="module", autouse=True)
def _table():  # noqa: ANN202
    yield
    print("\nlesson, step, wait [s], speed, measured (browser), measured (headless), verdict")
    for r in TABLE:
        print(f"{r[0]}, {r[1]}, {r[2]:g}, {r[3]:g}×, {r[4]!r}, {r[5]!r}, {r[6]}")


def _cases(chromium, server: LabServer, cases: list[tuple[str, int, float, float]]):  # noqa: ANN001, ANN202
    """Click every case (lesson, step, wait [s], speed) on one page; returns the tab."""
    ref = {(les, n): _headless(les, n) for les, n, _, _ in cases}
    page, lab = _open(chromium, server, size=(1280, 720))
    tab = lab.lessons
    try:
        _lessons(page)
        for lesson, number, wait_s, speed in cases:
            if lab.session.speed != speed:
                _set_speed(page, lab, speed)
            _show(page, tab, lesson, number)
            step = LESSONS[lesson].steps[number - 1]
            gen = tab.generation
            page.get_by_role("button", name="Set up", exact=True).click()
            page.get_by_text("Predict, then Run", exact=False).first.wait_for(timeout=PAGE_MS)
            assert tab.generation == gen + 1 and lab.session.paused and lab.session.t == 0.0
            _predict(page, tab, lesson, number)
            if wait_s >= 30.0:
                _resume(page, lab)  # the lab runs live while the student thinks
            page.wait_for_timeout(wait_s * 1000)
            page.get_by_role("button", name="Run", exact=True).click()
            page.get_by_text("now Check", exact=False).first.wait_for(timeout=RUN_MS)
            page.wait_for_timeout(wait_s * 1000)
            before = tab.progress.get((lesson, number))  # (an earlier case's entry, or None)
            page.get_by_role("button", name="Check my prediction", exact=True).click()
            key = (lesson, number)
            _wait(lambda k=key, b=before: tab.progress.get(k) is not b)  # judged: this case's entry is in
            text = _verdict_text(page)
            a = tab.progress[(lesson, number)]
            x = ref[(lesson, number)]
            expected = verdict(step, step.prediction.answer, x).correct
            assert a.reached_event and a.held == expected, (lesson, number, wait_s, speed, text)
            assert a.measured == pytest.approx(x, rel=1e-9, abs=1e-12), (lesson, number, wait_s, speed)
            assert ("Your prediction held" in text) == expected
            shown = f"{x:.3g}" if not isinstance(x, bool) else ("yes" if x else "no")
            assert shown in text, (shown, text)
            TABLE.append((lesson, number, wait_s, speed, a.measured, x, "held" if a.held else "did not hold"))
        return tab
    finally:
        page.close()


def test_lesson_verdicts_after_30_s_waits_with_the_lab_running_live(browser, lab_server: LabServer) -> None:  # noqa: ANN001, F811
    _cases(browser, lab_server, [(les, n, 30.0, v) for v in (0.1, 1.0) for les, n in sorted(LONG)])


def test_lesson_verdicts_at_0_and_5_s_waits_and_decimals_as_typed(browser, lab_server: LabServer) -> None:  # noqa: ANN001, F811
    steps = [(les, n) for les in PAIRS for n in range(1, len(LESSONS[les].steps) + 1)]
    tab = _cases(browser, lab_server, [(les, n, w, v) for v in (0.1, 1.0) for les, n in steps for w in (0.0, 5.0)])
    doc = json.loads(tab.progress_json())
    answers = {(s["lesson"], s["step"]): s["answer"] for s in doc["steps"]}
    assert answers[("two-time-scales", 1)] == 4.95 and answers[("impact", 3)] == 0.78  # as typed
