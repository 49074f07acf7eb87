"""The Lessons tab over a raw websocket client: a step set up, predicted, run and judged."""

from __future__ import annotations

import contextlib
import json
import re

import pytest
from _util import pick, wait

from fjmpc_lab import lessons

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
    key = ("torque-limits", 1)
    wait(lambda: key in tab.progress)  # (the progress is written just after the verdict)
    assert f"*{step.prediction.answer}*" in tab.verdict.content and tab.progress[key].held is False
    right = next(o for o in tab.choice.options if o.startswith(str(step.prediction.answer) + ":"))
    pick(rc, tab.choice, right)
    wait(lambda: tab.choice.value == right)
    pick(rc, tab.check_button, True)
    wait(lambda: "Your prediction held" in tab.verdict.content)
    wait(lambda: tab.progress[key].held is True)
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


TAGS = (
    "<style>body{background:red}</style> <iframe src=x></iframe> <img src=x onerror=alert(1)> <script>alert(1)</script>"
)
HTML_LESSON = f"""id = "html"
title = "Raw HTML <style>body{{background:red}}</style>"
paper = "Fig. 8 <img src=x>"

[[step]]
text = "{TAGS}, and x < 1 stays a comparison."
setup = {{ controller = "sp", reference = "chirp" }}
run = 0.2
measure = "max_abs_tau_m_cmd"
check = "a if x < 1e9 else b"
explain = "{TAGS} peak {{measured}}"

[step.prediction]
question = "{TAGS}?"
choices = {{ a = "{TAGS} yes", b = "{TAGS} no" }}
answer = "a"
"""
RAW_TAG = re.compile(r"<[A-Za-z/!?]")  # what viser's markdown would render as HTML


@contextlib.contextmanager
def _new_tab(server):  # noqa: ANN001, ANN202
    """A raw websocket client's tab opened now on ``server``: (the client, its ClientLab)."""
    from fjmpc_lab.devtools.rawclient import RawClient

    before = set(server.labs)
    rc = RawClient(server.port)
    try:
        wait(lambda: set(server.labs) - before, timeout=60.0)
        (cid,) = set(server.labs) - before
        yield rc, server.labs[cid]
    finally:
        rc.close()


@pytest.fixture
def html_lessons(tmp_path):  # noqa: ANN001, ANN201
    """The lab serves the shipped lessons and ``html.toml`` (as ``serve --lessons DIR``), then the shipped ones."""
    d = tmp_path / "lessons"
    d.mkdir()
    (d / "html.toml").write_text(HTML_LESSON, encoding="utf-8")
    lessons.use_lessons_dir(d)
    try:
        yield d
    finally:
        lessons.use_lessons_dir(None)


def test_lesson_files_saved_while_serving_change_no_new_tab(lab_server, html_lessons) -> None:  # noqa: ANN001
    """The lessons are read once: a half-saved new file, an edited and a removed lesson in the
    served directory, and a FIFO, and new tabs still build, with the lessons as they were read."""
    import os

    served = [les.id for les in lessons.lab_lessons()]
    assert served[-1] == "html"
    (html_lessons / "zz-half.toml").write_text('id = "half', encoding="utf-8")  # an editor's save, half done
    os.mkfifo(html_lessons / "pipe.toml")  # reading it would block the tab's build for ever
    (html_lessons / "html.toml").write_text(HTML_LESSON.replace("Raw HTML", "Edited"), encoding="utf-8")
    for _ in range(2):
        with _new_tab(lab_server) as (_, lab):
            assert [les.id for les in lab.lessons.lessons] == served
            assert lab.lessons.lessons[-1].title.startswith("Raw HTML")
    (html_lessons / "html.toml").unlink()
    with _new_tab(lab_server) as (_, lab):
        assert [les.id for les in lab.lessons.lessons] == served


def test_raw_html_in_a_lesson_reaches_the_page_as_text(lab_server, html_lessons) -> None:  # noqa: ANN001
    """<style>, <iframe>, <img> and <script> in the title, paper, text, question, choices and
    explanation: what the tab's markdown elements get holds no raw tag, each shown as &lt;... text
    (viser's markdown shows the entity as the character, never a tag); ``x < 1`` stays."""
    with _new_tab(lab_server) as (rc, lab):
        tab = lab.lessons
        title = next(t for t in tab._titles() if "Raw HTML" in t)
        pick(rc, tab.lesson, title)
        wait(lambda: tab.current_lesson().id == "html" and "&lt;iframe" in tab.text.content)
        shown = tab.text.content
        assert not RAW_TAG.search(shown), shown
        for tag in (
            "&lt;style>body{background:red}&lt;/style>",
            "&lt;iframe src=x>&lt;/iframe>",
            "&lt;img src=x onerror=alert(1)>",
            "&lt;script>alert(1)&lt;/script>",
        ):
            assert shown.count(tag) >= 4, tag  # the text, the question and both choices (the title too)
        assert "x < 1 stays" in shown and "Fig. 8 &lt;img src=x>" in shown
        pick(rc, tab.setup_button, True)
        pick(rc, tab.run_button, True)
        wait(lambda: lab.session.paused and "now Check" in tab.verdict.content, timeout=60.0)
        pick(rc, tab.check_button, True)
        wait(lambda: "Your prediction held" in tab.verdict.content)
        assert not RAW_TAG.search(tab.verdict.content) and "&lt;script>alert(1)" in tab.verdict.content
        wait(lambda: "1 steps checked" in tab.progress_md.content)  # (written just after the verdict)
        assert not RAW_TAG.search(tab.progress_md.content) and "&lt;style>" in tab.progress_md.content


def _impact(rc, tab, number: int = 1) -> None:  # noqa: ANN001
    """Show the impact lesson's step ``number`` (a strike at 0.46 s, measured from 1.46 s)."""
    title = next(t for t in tab._titles() if t.split(". ", 1)[1].startswith("The impact"))
    if tab.current_lesson().id != "impact":
        pick(rc, tab.lesson, title)
        wait(lambda: "The impact" in tab.text.content)  # shown at its step 1: the step can be picked now
    pick(rc, tab.step, str(number))
    wait(lambda: "The impact" in tab.text.content and f"step {number} of 4" in tab.text.content)


def _refusals(lab) -> int:  # noqa: ANN001
    return sum("before checking" in m or "set up this step first" in m for m in lab.panel.refused)


def test_check_judges_only_a_run_of_the_shown_step_since_its_set_up(lab) -> None:  # noqa: ANN001
    """Check before Set up, after Set up without Run, and after changing step are refused in one line
    and store nothing; Run without Set up of the shown step is refused; the run of step 1 then
    judged equals the headless run's measure to 1e-9; a new Set up forgets it."""
    rc, lab = lab
    tab = lab.lessons
    _impact(rc, tab)
    refused = _refusals(lab)
    pick(rc, tab.check_button, True)  # nothing set up, nothing run
    wait(lambda: _refusals(lab) == refused + 1)
    assert "Set up, then Run this step before checking" in tab.verdict.content and not tab.progress
    pick(rc, tab.setup_button, True)
    wait(lambda: "at rest, paused" in tab.verdict.content)
    assert lab.session.paused and lab.session.t == 0.0 and lab.session.controller_name == "sp"
    pick(rc, tab.check_button, True)  # set up, not run
    wait(lambda: _refusals(lab) == refused + 2)
    assert not tab.progress
    pick(rc, tab.run_button, True)
    wait(lambda: "now Check" in tab.verdict.content, timeout=60.0)
    assert lab.session.paused and lab.session.t == pytest.approx(3.0)
    pick(rc, tab.step, "2")
    wait(lambda: "step 2 of 4" in tab.text.content)
    pick(rc, tab.check_button, True)  # step 2 shown: step 1's run is not its run
    wait(lambda: _refusals(lab) == refused + 3)
    pick(rc, tab.run_button, True)  # step 2 was not set up
    wait(lambda: _refusals(lab) == refused + 4)
    assert not tab.progress and lab.session.t == pytest.approx(3.0)
    pick(rc, tab.step, "1")
    wait(lambda: "step 1 of 4" in tab.text.content)
    pick(rc, tab.check_button, True)
    wait(lambda: ("impact", 1) in tab.progress)
    a = tab.progress[("impact", 1)]
    ref = lessons.run_step(_fresh(), tab.current_step())  # the headless run: the independent reference
    assert a.measured == pytest.approx(ref, rel=1e-9, abs=1e-12) and a.reached_event and not a.setup_changed
    assert a.right_answer == "b" and a.right_text == "no, it still swings" and a.t == pytest.approx(3.0)
    pick(rc, tab.setup_button, True)
    wait(lambda: "at rest, paused" in tab.verdict.content)
    pick(rc, tab.check_button, True)  # set up again: the earlier run is forgotten
    wait(lambda: _refusals(lab) == refused + 5)
    assert len(tab.progress) == 1


def _fresh():  # noqa: ANN202
    from fjmpc_lab.session.lab_session import LabSession

    return LabSession()


def test_the_hand_in_has_the_name_the_choice_texts_and_marks_a_run_without_its_event(lab) -> None:  # noqa: ANN001
    """The name field (validated, never echoed in a refusal) goes into the JSON and the file name;
    a choice is kept with its text, a number with its decimals and unit; a run whose safety stop
    came before the measure's window is marked not reached and not judged; a setup changed after
    Set up is noted."""
    rc, lab = lab
    tab = lab.lessons
    _impact(rc, tab, 3)  # a number: the peak |q̇| [rad/s]
    assert tab.number.visible and "rad/s" in tab.number.label
    pick(rc, tab.setup_button, True)
    wait(lambda: "at rest, paused" in tab.verdict.content)
    pick(rc, tab.run_button, True)
    wait(lambda: "now Check" in tab.verdict.content, timeout=60.0)
    pick(rc, tab.number, 0.78)
    wait(lambda: tab.number.value == 0.78)
    pick(rc, tab.check_button, True)
    wait(lambda: ("impact", 3) in tab.progress)
    _impact(rc, tab, 1)
    pick(rc, tab.setup_button, True)
    wait(lambda: "at rest, paused" in tab.verdict.content)
    for name, value in (("controller", "mpc-fast"), ("terminal_cost", False), ("N_P", 10)):  # unstable: stops at 1.08 s
        lab.session.set_value(name, value)
    pick(rc, tab.run_button, True)
    wait(lambda: "Check will not judge it" in tab.verdict.content, timeout=60.0)
    wrong = next(o for o in tab.choice.options if o.startswith("a:"))
    pick(rc, tab.choice, wrong)
    wait(lambda: tab.choice.value == wrong)
    pick(rc, tab.check_button, True)
    wait(lambda: ("impact", 1) in tab.progress)
    assert "Not judged" in tab.verdict.content and "You changed the setup" in tab.verdict.content
    refused = len(lab.panel.refused)
    secret = "x" * 61
    pick(rc, tab.name, secret)  # too long: refused, and the refusal does not repeat it
    wait(lambda: len(lab.panel.refused) > refused)
    assert "'name'" in lab.panel.refused[-1] and secret not in lab.panel.refused[-1]
    pick(rc, tab.name, "Ada\nLovelace")  # not printable
    wait(lambda: len(lab.panel.refused) > refused + 1)
    pick(rc, tab.name, "Ada Lovelace-Byron")
    wait(lambda: tab.name.value == "Ada Lovelace-Byron")
    doc = json.loads(tab.progress_json())
    assert doc["student"] == "Ada Lovelace-Byron" and doc["checked"] == 2 and doc["not_reached"] == 1
    by = {(s["lesson"], s["step"]): s for s in doc["steps"]}
    one, three = by[("impact", 1)], by[("impact", 3)]
    assert one["answer"] == "a" and one["answer_text"] == "yes" and one["reached_event"] is False
    assert one["measured"] is None and one["held"] is False and "safety stop" in one["not_reached"]
    assert one["setup_changed"] is True and one["controller"] == "mpc-fast"
    assert three["answer"] == 0.78 and three["answer_text"] == "0.78 rad/s" and three["held"] is True
    assert three["reached_event"] is True and three["setup_changed"] is False
    assert tab.answer_to("impact", 1) is None and tab.answer_to("impact", 3) == (
        "0.78",
        True,
    )  # the class counts judged runs
    assert re.fullmatch(r"fjmpc_lab_progress_Ada_Lovelace-Byron_\d{4}-\d\d-\d\d\.json", tab.progress_file_name())


def test_a_progress_file_name_is_safe_for_any_name() -> None:
    import datetime

    from fjmpc_lab.app.views.lessons_tab import progress_file_name

    day = datetime.date(2026, 12, 24)
    assert progress_file_name("Zoë O'Brien", day) == "fjmpc_lab_progress_Zoë_O_Brien_2026-12-24.json"
    assert progress_file_name("../../etc/passwd", day) == "fjmpc_lab_progress_etc_passwd_2026-12-24.json"
    assert progress_file_name("  ", day) == "fjmpc_lab_progress_2026-12-24.json"
    assert progress_file_name("a" * 60, day) == f"fjmpc_lab_progress_{'a' * 40}_2026-12-24.json"


DEJAVU = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"  #: Debian's fallback font (fonts-dejavu-core)


def test_the_lessons_tab_and_the_shipped_lessons_use_only_glyphs_debian_chromium_has() -> None:
    """Debian's Chromium has no emoji font: ✅ is an empty box there. Every non-ASCII character of the
    Lessons tab's own strings (✔, ✘, –, …) and of the shipped lessons is in DejaVu Sans."""
    import os

    ttlib = pytest.importorskip("fontTools.ttLib")
    if not os.path.exists(DEJAVU):
        pytest.skip(f"{DEJAVU} not installed")
    cmap = ttlib.TTFont(DEJAVU).getBestCmap()
    from fjmpc_lab.app.views import lessons_tab

    with open(lessons_tab.__file__, encoding="utf-8") as f:
        texts = [f.read()]
    for les in lessons.load_lessons():
        texts += [les.title, les.paper, les.summary]
        for st in les.steps:
            p = st.prediction
            texts += [st.text, st.explain, p.question, p.unit or "", *(t for _, t in p.choices)]
    missing = {c for t in texts for c in t if ord(c) > 127 and ord(c) not in cmap}
    assert not missing, sorted(missing)
    assert ord("✅") not in cmap  # (the check can fail: the emoji is not in the font)


def test_every_shown_step_writes_its_derivatives_out(lab) -> None:  # noqa: ANN001
    """Debian's Chromium draws τ̇ as "ŧ" (no font composes U+0307 with a Greek letter): every step's
    text, as the tab shows it, writes dτ/dt instead, and the lessons do use such symbols."""
    _, lab = lab
    tab = lab.lessons
    raw = "".join(st.text + st.explain + st.prediction.question for les in tab.lessons for st in les.steps)
    assert "\u0307" in raw  # the shipped lessons write τ̇ and q̇: the check can fail
    seen = ""
    for les in tab.lessons:
        for st in les.steps:
            tab.show(les.id, st.number)
            shown = tab.text.content + "".join(tab.choice.options)
            assert "\u0307" not in shown and "\u0308" not in shown, (les.id, st.number)
            seen += shown
    assert "dτ/dt" in seen and "dq/dt" in seen
