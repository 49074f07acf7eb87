"""Lecturer mode: the code, its rate limit, pushes to following tabs only, counts, progress, lifecycle.

The class logic (``Classroom``) with a test clock; the server with raw websocket clients
(a lecturer tab and three students, two of them following). The browser's path is in
``test_app_browser.py``.
"""

from __future__ import annotations

import json

import pytest
from _util import pick, wait

from fjmpc_lab.app.infra.classroom import FIRST_WAIT_S, Classroom, check_code, new_code, normalized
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
    lecturer; a non-lecturer cannot push; the counts give numbers and answers, no tab ids."""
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
    assert (counts.students, counts.following, counts.answered, counts.held) == (3, 2, 3, 2)
    assert counts.answers == {"b": 2, "a": 1} and lecturer.redraws > 0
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
    wait(lambda: "2 follow" in panel.counts.content)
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
    wait(lambda: "1 answered" in panel.counts.content)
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
    assert doc["format"] == "fjmpc-lab-progress-1" and doc["checked"] == 1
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
