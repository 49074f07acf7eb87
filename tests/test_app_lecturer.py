"""Lecturer mode: the code, its rate limit, pushes to following tabs only, counts, progress, lifecycle.

The class logic (``Classroom``) with a test clock; the server with raw websocket clients
(a lecturer tab and three students, two of them following). The browser's path is in
``test_app_browser.py``, the projector at 1280 × 720 in ``test_browser_lecturer.py``.
"""

from __future__ import annotations

import json
import re

import pytest
from _util import pick, wait

from fjmpc_lab.app.infra.classroom import FIRST_WAIT_S, Classroom, check_code, new_code, normalized
from fjmpc_lab.app.views.lessons_tab import PROGRESS_FORMAT
from fjmpc_lab.devtools.rawclient import RawClient
from fjmpc_lab.errors import ParameterError

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")


class _Tab:
    """A stand-in member: records what the class asks of it."""

    def __init__(self, following: bool = False, answer: tuple[str, bool] | None = None) -> None:
        self.following, self._answer = following, answer
        self.setups: list[str] = []
        self.steps: list[tuple[str, int]] = []
        self.redraws = 0

    def answer_to(self, lesson: str, step: int) -> tuple[str, bool] | None:
        return self._answer

    def follow_setup(self, setup_json: str) -> None:
        self.setups.append(setup_json)

    def follow_step(self, lesson: str, step: int) -> None:
        self.steps.append((lesson, step))

    def class_changed(self) -> None:
        self.redraws += 1


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_wrong_codes_are_slowed_per_connection_and_the_wait_refuses_even_the_right_code() -> None:
    """Wrong, then waits of 2, 4, 8 s; an attempt during a wait is refused unchecked (the right
    code too); another connection is not slowed by it; the right code after the wait works,
    case, spaces and dashes ignored."""
    clock = _Clock()
    room = Classroom("ABCD-EFGH-JK", clock=clock)
    room.join(1, _Tab())
    room.join(2, _Tab())
    waits = []
    for _ in range(3):
        with pytest.raises(ParameterError, match="wrong; next attempt in") as e:
            room.enter(1, "ABCD-EFGH-JX")
        waits.append(float(str(e.value).split("next attempt in ")[1].split(" s")[0]))
        with pytest.raises(ParameterError, match="after the wait"):
            room.enter(1, "ABCD-EFGH-JK")  # during the wait: refused, though right
        assert not room.is_lecturer(1)
        clock.t += waits[-1] + 0.01
    assert waits == [FIRST_WAIT_S, 2 * FIRST_WAIT_S, 4 * FIRST_WAIT_S]
    room.enter(2, "abcd efgh jk")  # the other connection: no wait; normalised
    room.enter(1, "abcdefghjk")
    assert room.is_lecturer(1) and room.is_lecturer(2) and room.attempts_kept() == 0


def test_the_code_is_checked_never_shown_and_random_codes_differ() -> None:
    """A lecturer's own code needs 8-64 characters, not all digits (one line, the code not
    echoed); the class's repr never holds the code; random codes are 8 unambiguous characters."""
    for weak in ("ab-c", "123456", "1234-5678-9012", "Abc-123"):
        with pytest.raises(ParameterError, match="--lecturer-code") as e:
            check_code(weak)
        assert weak not in str(e.value) and "\n" not in str(e.value) and "not all digits" in str(e.value)
        with pytest.raises(ParameterError):
            Classroom(weak)  # serve(lecturer_code=...) is refused the same way
    assert check_code("Abcd-1234") == "Abcd-1234" and check_code(new_code())
    room = Classroom("secret-words")
    assert "secret" not in repr(room).lower()
    codes = {new_code() for _ in range(50)}
    alphabet = set("ABCDEFGHJKLMNPQRSTUVWXYZ23456789")
    assert len(codes) == 50 and all(len(normalized(c)) == 8 and set(normalized(c)) <= alphabet for c in codes)


def test_pushes_reach_following_students_only_and_counts_are_counts() -> None:
    """A push reaches the two following students, not the one who is not following nor the
    lecturer; a non-lecturer cannot push; the counts give numbers and the followers' answers
    (not the third student's), no tab ids."""
    room = Classroom("lecturer-1")
    lecturer, a, b = _Tab(following=True), _Tab(True, ("b", True)), _Tab(True, ("a", False))
    c = _Tab(False, ("b", True))
    for cid, tab in enumerate((lecturer, a, b, c), start=1):
        room.join(cid, tab)
    with pytest.raises(ParameterError, match="lecturer"):
        room.push_step(2, "torque-limits", 1)
    room.enter(1, "lecturer-1")
    assert room.push_setup(1, "{}") == 2 and room.push_step(1, "torque-limits", 1) == 2
    assert a.setups == b.setups == ["{}"] and a.steps == b.steps == [("torque-limits", 1)]
    assert c.setups == c.steps == [] and lecturer.steps == []
    counts = room.counts()
    assert (counts.students, counts.following, counts.answered, counts.held) == (3, 2, 2, 1)
    assert counts.answers == {"b": 1, "a": 1} and counts.held_by_answer == {"b": 1} and lecturer.redraws > 0
    for cid in range(1, 5):
        room.leave(cid)
    assert room.tabs() == 0 and not room.lecturers


@pytest.fixture
def klass():
    """A server with a known code, a lecturer tab and three student tabs (raw clients keeping frames)."""
    from fjmpc_lab.app.server import serve

    server = serve(port=0, block=False, lecturer_code="Front-Row-42")
    clients = []
    try:
        for _ in range(4):
            before = set(server.labs)
            clients.append(RawClient(server.port, keep=True))
            wait(lambda b=before: set(server.labs) - b)
        labs = [server.labs[cid] for cid in sorted(server.labs)]
        yield server, clients, labs
    finally:
        for rc in clients:
            rc.close()
        server.stop()


def test_a_lecturer_pushes_a_step_and_a_setup_to_the_followers_only(klass) -> None:  # noqa: ANN001
    """The lecturer enters the code, shows the torque-limits step and pushes it: both followers
    show it with SP on the chirp set up; the third student keeps its own session and step. A
    pushed setup (K = 250) reaches the followers only. A follower's check shows in the
    lecturer's counts. No frame the server sent to any tab holds the code."""
    server, (rl, r1, r2, r3), (lec, s1, s2, s3) = klass
    panel = lec.lessons.lecturer
    pick(r1, s1.lessons.follow, True)
    pick(r3, s3.lessons.lecturer.push_setup, True)  # a student forges the hidden lecturer button
    wait(lambda: "entered the lecturer code" in s3.lessons.lecturer.status.content)
    # (the notice is recorded after the status is shown: on a busy machine, a moment later)
    wait(lambda: s3.panel.refused and "lecturer" in s3.panel.refused[-1], timeout=60.0)
    pick(rl, panel.code, "front-row-41")  # wrong first
    pick(rl, panel.enter, True)
    wait(lambda: "wrong" in panel.status.content)
    assert not server.classroom.is_lecturer(rl and lec.client.client_id)
    pick(rl, panel.code, "front-row-42")
    pick(rl, panel.enter, True)  # at once: refused by the wait, though right
    wait(lambda: "after the wait" in panel.status.content)
    server.classroom._attempts[lec.client.client_id].next_ok = 0.0  # (the wait is the unit test's)
    pick(rl, panel.code, "front-row-42")
    wait(lambda: panel.code.value == "front-row-42")
    pick(rl, panel.enter, True)
    wait(lambda: "You lead the class" in panel.status.content)
    assert panel.code.value == "" and panel.push_step.visible and not lec.lessons.follow.visible
    for rc, s in ((r1, s1), (r2, s2)):
        pick(rc, s.lessons.follow, True)
    wait(lambda: "**2 following**" in panel.counts.content)
    s3_before = (s3.session.controller_name, s3.session.reference_name, s3.lessons.lesson.value)

    title = next(t for t in lec.lessons._titles() if "Torque limits" in t)
    pick(rl, lec.lessons.lesson, title)
    wait(lambda: lec.lessons.current_lesson().id == "torque-limits")
    pick(rl, panel.push_step, True)
    for s in (s1, s2):
        wait(lambda s=s: s.session.controller_name == "sp" and s.session.reference_name == "chirp")
        wait(lambda s=s: s.lessons.lesson.value == title and "lecturer pushed this step" in s.lessons.followed.content)
    assert (s3.session.controller_name, s3.session.reference_name, s3.lessons.lesson.value) == s3_before

    pick(rl, lec.panel.inputs["K"], 250.0)
    wait(lambda: lec.session.joint.K == 250.0)
    pick(rl, panel.push_setup, True)
    wait(lambda: s1.session.joint.K == 250.0 and s2.session.joint.K == 250.0)
    wait(lambda: s1.panel.inputs["K"].value == 250.0)  # the follower's controls show it
    assert s3.session.joint.K == 362.0 and s3.session.controller_name == s3_before[0]

    pick(rl, panel.push_step, True)  # the step again, then a follower answers it
    wait(lambda: s1.session.joint.K == 362.0)  # the step's set-up starts from the paper's joint
    pick(r1, s1.lessons.run_button, True)
    wait(lambda: s1.session.paused and "now Check" in s1.lessons.verdict.content, timeout=60.0)
    pick(r1, s1.lessons.check_button, True)
    wait(lambda: "1 of 2 checked" in panel.counts.content)
    for rc in (rl, r1, r2, r3):
        sent = rc.payloads()
        assert any(b"You lead the class" in p for p in sent) == (rc is rl)  # the payloads are read
        for form in (b"FRONT-ROW-4", b"FRONTROW4", b"ROW-42", b"ROW42"):  # the code, the wrong one, normalised
            assert not any(form in p.upper() for p in sent), ("the code was sent", form)


def test_unticking_follow_keeps_the_students_session(klass) -> None:  # noqa: ANN001
    """A student who unticks Follow lecturer is no longer pushed to."""
    server, (rl, r1, *_), (lec, s1, *_) = klass
    server.classroom.enter(lec.client.client_id, "FRONTROW42")
    pick(r1, s1.lessons.follow, True)
    wait(lambda: server.classroom.counts().following == 1)
    pick(r1, s1.lessons.follow, False)
    wait(lambda: server.classroom.counts().following == 0)
    assert server.classroom.push_setup(lec.client.client_id, lec.session.to_json()) == 0


def test_progress_is_kept_downloaded_as_json_and_goes_with_the_report(lab) -> None:  # noqa: ANN001
    """A checked step is in the tab's progress, its JSON (format, version, the step with the
    answer and whether it held) and the lab report's files."""
    rc, lab = lab
    tab = lab.lessons
    assert tab.report_files() == {} and json.loads(tab.progress_json())["steps"] == []
    pick(rc, tab.setup_button, True)
    pick(rc, tab.run_button, True)
    wait(lambda: lab.session.paused and "now Check" in tab.verdict.content, timeout=60.0)
    pick(rc, tab.check_button, True)
    wait(lambda: "steps checked" in tab.progress_md.content)
    doc = json.loads(tab.progress_json())
    step = tab.current_step()
    (row,) = doc["steps"]
    assert doc["format"] == PROGRESS_FORMAT and doc["checked"] == 1
    assert row["lesson"] == tab.current_lesson().id and row["step"] == step.number
    assert row["held"] == tab.progress[(row["lesson"], row["step"])].held
    assert json.loads(tab.report_files()["lessons_progress.json"])["steps"] == doc["steps"]
    assert lab.panel.report_files() == tab.report_files()


def test_closed_tabs_leave_the_class(klass) -> None:  # noqa: ANN001
    """Every tab closed: the class holds no member, lecturer or remembered attempt."""
    server, clients, (lec, *_) = klass
    with pytest.raises(ParameterError):
        server.classroom.enter(lec.client.client_id, "nope-nope")
    assert server.classroom.tabs() == 4 and server.classroom.attempts_kept() == 1
    for rc in clients:
        rc.close()
    wait(lambda: not server.labs)
    assert server.classroom.tabs() == 0 and server.classroom.attempts_kept() == 0 and not server.classroom.lecturers


def _text(page: str) -> str:
    """The projector's HTML as the page reads it: its tags dropped."""
    return re.sub(r"<[^>]+>", "", page)


def _step(lesson_id: str, number: int):  # noqa: ANN202
    from fjmpc_lab.lessons import lab_lessons

    return next(les for les in lab_lessons() if les.id == lesson_id).steps[number - 1]


def test_the_chart_has_a_bar_per_choice_and_per_number_or_range_and_plurals_agree() -> None:
    """A choice step: one bar per choice in the lesson's order, a choice nobody picked empty;
    a number step: a bar per distinct answer (decimals kept, with the unit), or 6 equal
    ranges covering all answers when there are more; ``plural`` says 1 tab, 2 tabs."""
    from fjmpc_lab.app.infra.classroom import ClassCounts
    from fjmpc_lab.app.views.lecturer_panel import MAX_BARS, bars, plural

    choice = ClassCounts(5, 4, ("sp-validity", 2), 3, 2, {"a": 2, "b": 1}, {"a": 2})
    a, b = bars(_step("sp-validity", 2), choice)
    assert (a[0], a[2], a[3], b[0], b[2], b[3]) == ("a", 2, 2, "b", 1, 0) and a[1] == _step(
        "sp-validity", 2
    ).prediction.choices[0][1]
    nobody = ClassCounts(5, 4, ("sp-validity", 2), 1, 0, {"b": 1}, {})
    assert [(b[0], b[2]) for b in bars(_step("sp-validity", 2), nobody)] == [("a", 0), ("b", 1)]
    few = ClassCounts(3, 3, ("two-time-scales", 1), 3, 1, {"4.95": 1, "5": 1, "10.25": 1}, {"4.95": 1})
    assert [b[0] for b in bars(_step("two-time-scales", 1), few)] == ["4.95 Hz", "5 Hz", "10.25 Hz"]
    answers = {f"{v:.4g}": 1 for v in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)}
    many = ClassCounts(7, 7, ("two-time-scales", 1), 7, 0, answers, {})
    ranges = bars(_step("two-time-scales", 1), many)
    assert len(ranges) == MAX_BARS and sum(b[2] for b in ranges) == 7 and ranges[-1][2] == 2  # 6 and 7 in the last
    assert ranges[0][0] == "1–2 Hz" and ranges[-1][0].endswith("–7 Hz")
    assert (plural(0, "tab"), plural(1, "following tab"), plural(2, "tab")) == ("0 tabs", "1 following tab", "2 tabs")


def test_the_projector_escapes_lesson_text_and_says_held_in_words() -> None:
    """A lesson's title or question with HTML in it reaches the page as text (viser renders the
    HTML element as is); the counts are written in large type with held and not held named."""
    import dataclasses

    from fjmpc_lab.app.infra.classroom import ClassCounts
    from fjmpc_lab.app.views.lecturer_panel import projector_html
    from fjmpc_lab.lessons import lab_lessons

    les = next(les for les in lab_lessons() if les.id == "sp-validity")
    step = les.steps[1]
    question = dataclasses.replace(step.prediction, question="<img src=x onerror=alert(1)>")
    evil = dataclasses.replace(step, prediction=question)
    les = dataclasses.replace(les, title="<script>alert(1)</script>", steps=(les.steps[0], evil, *les.steps[2:]))
    page = projector_html(ClassCounts(3, 2, ("sp-validity", 2), 2, 1, {"a": 1, "b": 1}, {"a": 1}), [les])
    assert "<script" not in page and "<img" not in page and "&lt;script&gt;" in page and "&lt;img" in page
    assert "2 of 2 following checked: 1 held, 1 did not" in _text(page) and "font-size:28px" in page
    assert "3 student tabs in all" in _text(page)
    assert "1 of 1 student tab follows you" in _text(projector_html(ClassCounts(1, 1, None), [les]))
    assert "No lesson step pushed yet" in projector_html(ClassCounts(1, 1, ("gone", 1)), [les])


def test_a_pushed_step_is_set_up_on_the_lecturers_tab_and_the_projector_counts_as_results_come(klass) -> None:  # noqa: ANN001
    """The lecturer enters the code: a Class panel appears. It pushes step 2 of the SP-validity
    lesson: its own tab shows the step, set up (SP on the step reference, K = 150), like the
    two followers'. The followers run it and check, one right (a), one wrong (b): the panel
    counts each result as it comes (0, 1, then 2 of 2 following checked; 1 held, 1 did not); the
    folder's line and status say "1 following tab" in the singular when one follows. The step
    pushed again counts from 0: only checks made since."""
    server, (rl, r1, r2, r3), (lec, s1, s2, s3) = klass
    panel = lec.lessons.lecturer
    pick(rl, panel.code, "front-row-42")
    wait(lambda: panel.code.value == "front-row-42")
    pick(rl, panel.enter, True)
    wait(lambda: "You lead the class" in panel.status.content and panel.view is not None)
    wait(lambda: "0 of 3 student tabs follow you" in _text(panel.view.content))
    pick(r1, s1.lessons.follow, True)
    wait(lambda: "1 of 3 student tabs follows you" in _text(panel.view.content))
    assert "**1 following** you" in panel.counts.content
    i = next(i for i, les in enumerate(lec.lessons.lessons) if les.id == "sp-validity")
    title = lec.lessons._titles()[i]
    pick(rl, lec.lessons.lesson, title)
    wait(lambda: lec.lessons.current_lesson().id == "sp-validity")
    pick(rl, lec.lessons.step, "2")
    wait(lambda: lec.lessons.current_step().number == 2)
    pick(rl, panel.push_step, True)
    wait(lambda: "pushed to 1 following tab and set up here" in panel.status.content)
    for lab in (lec, s1):  # the lecturer's tab is set up as the follower's
        wait(lambda lab=lab: lab.session.controller_name == "sp" and lab.session.joint.K == 150.0)
        assert lab.session.reference_name == "step" and lab.lessons.current_step().number == 2
    assert "Set up" in lec.lessons.verdict.content and lec.session.value("gamma_rf") == 1.0
    assert s2.session.controller_name != "sp" and s3.session.joint.K == 362.0  # not following: untouched

    pick(r2, s2.lessons.follow, True)
    pick(rl, panel.push_step, True)
    wait(lambda: "pushed to 2 following tabs" in panel.status.content)
    wait(lambda: "0 of 2 following checked" in _text(panel.view.content))
    for k, (rc, s) in enumerate(((r1, s1), (r2, s2))):
        wait(lambda s=s: s.session.joint.K == 150.0 and "lecturer pushed this step" in s.lessons.followed.content)
        option = s.lessons.choice.options[k]  # a, then b
        pick(rc, s.lessons.choice, option)
        wait(lambda s=s, o=option: s.lessons.choice.value == o)
        pick(rc, s.lessons.run_button, True)
        wait(lambda s=s: s.session.paused and "now Check" in s.lessons.verdict.content, timeout=60.0)
        pick(rc, s.lessons.check_button, True)
        wait(lambda k=k: f"{k + 1} of 2 following checked" in _text(panel.view.content))  # as it comes
    assert "2 of 2 following checked: 1 held, 1 did not" in _text(panel.view.content)
    assert [(b[0], b[2], b[3]) for b in bars_of(server, s1)] == [("a", 1, 1), ("b", 1, 0)]
    assert "2 of 2 checked the pushed step, 1 held" in panel.counts.content
    pick(rl, panel.push_step, True)  # the step again: a new experiment, counted from 0
    wait(lambda: "0 of 2 following checked" in _text(panel.view.content))
    pick(r2, s2.lessons.run_button, True)
    wait(lambda: s2.session.paused and "now Check" in s2.lessons.verdict.content, timeout=60.0)
    pick(r2, s2.lessons.check_button, True)
    wait(lambda: "1 of 2 following checked" in _text(panel.view.content))
    assert len(s1.lessons.progress) == 1  # the earlier check stays in the student's progress
    assert any(b"following checked" in p for p in rl.payloads())  # the lecturer's browser got it
    assert not any(b"following checked" in p for p in r1.payloads())  # a student's did not


def bars_of(server, member):  # noqa: ANN001, ANN201
    from fjmpc_lab.app.views.lecturer_panel import bars

    c = server.classroom.counts()
    return bars(member.lessons.current_step(), c)


def test_a_pushed_setup_runs_live_from_rest_on_a_paused_follower_with_its_traces_cleared(klass) -> None:  # noqa: ANN001
    """A follower paused at the end of a lesson run (SP on the chirp, safety-stopped) gets the
    lecturer's setup (K = 250): it runs live (not paused, time advancing), from t = 0, its
    plots begin at t = 0 and never reach the old run's end, as the tab's line says."""
    server, (rl, r1, *_), (lec, s1, *_) = klass
    room = server.classroom
    room.enter(lec.client.client_id, "FRONTROW42")
    pick(r1, s1.lessons.follow, True)
    wait(lambda: s1.lessons.following)
    title = next(t for t in s1.lessons._titles() if "Torque limits" in t)
    pick(r1, s1.lessons.lesson, title)
    wait(lambda: s1.lessons.current_lesson().id == "torque-limits")
    pick(r1, s1.lessons.setup_button, True)
    wait(lambda: s1.session.controller_name == "sp")
    pick(r1, s1.lessons.run_button, True)
    wait(lambda: s1.session.paused and "now Check" in s1.lessons.verdict.content, timeout=120.0)
    t_old = s1.session.t
    wait(lambda: s1.plots.position.data[0][-1] > t_old - 0.1)  # the old run's traces are shown
    assert t_old > 5.0  # (SP trips the safety stop before the chirp ends: the push clears it too)
    pick(rl, lec.panel.inputs["K"], 250.0)
    wait(lambda: lec.session.joint.K == 250.0)
    assert room.push_setup(lec.client.client_id, lec.session.to_json()) == 1
    wait(lambda: "runs it live from rest (t = 0)" in s1.lessons.followed.content)
    assert s1.session.joint.K == 250.0 and not s1.session.paused and s1.session.stop_event is None
    t1 = s1.session.t
    assert t1 < t_old
    wait(lambda: s1.session.t > t1 + 0.2)  # live
    wait(lambda: len(s1.plots.position.data[0]) > 2 and s1.plots.position.data[0][-1] > t1)
    t = s1.plots.position.data[0]
    assert t[0] == 0.0 and t[-1] < t_old - 1.0  # the traces begin at the reset: the old run's are gone
    assert s1.lessons.lecturer.projector is None and s1.panel.pause.label == "Pause"
