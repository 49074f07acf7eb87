"""The Lessons tab: a guided lesson's step, the student's prediction, the verdict and progress.

A step is read from the lesson files (``fjmpc_lab.lessons``) and is a deterministic
experiment: *Set up* puts the tab's own session in the step's state, at rest and paused
(the lab's controls follow); the student commits to a prediction; *Run* runs exactly the
step's script from t = 0 at full speed (its seconds, the pendulum released at its time, at
any simulation speed) and pauses, and the step's measure is taken from that run's own
record at once; *Check* judges only that record, a completed run of the shown step since
its last Set up, and otherwise says what to do. The student may change anything between Set
up and Run: the run is what is judged, and the verdict says the setup was changed. Every
checked step is kept in ``progress`` (shown in the tab, downloaded as JSON with the
student's name, and put into the lab report's zip). With "Follow lecturer" on, the
lecturer's pushes (``classroom``) replace this tab's setup or step; with it off nothing does.

Every input is validated raw at the server's gate (``validators``); the buttons' jobs and
the lecturer's pushes run on the tab's own work queue, never on the 1 kHz loop. The marks
✔ and ✘ are in DejaVu Sans, which Debian's Chromium falls back to (it has no emoji font).
"""

from __future__ import annotations

import datetime
import json
import math
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import viser

from fjmpc_lab.app.infra.classroom import Classroom
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.app.views.glyphs import page_text
from fjmpc_lab.app.views.lecturer_panel import LecturerPanel
from fjmpc_lab.errors import FjmpcLabError, ParameterError
from fjmpc_lab.lessons import (
    Lesson,
    Outcome,
    Record,
    Step,
    lab_lessons,
    markdown_text,
    outcome,
    setup,
    setup_print,
    verdict,
)
from fjmpc_lab.session.controls import check_click, one_of
from fjmpc_lab.session.lab_session import LabSession
from fjmpc_lab.version import __version__


def md(text: object) -> str:
    """A lesson or student string as markdown: its raw HTML as text, in glyphs the page draws."""
    return markdown_text(page_text(str(text)))


NUMBER_LIMIT = 1e9  #: largest |prediction| accepted for a number step
#: the number input's step: viser's number input keeps (shows and lets one type) as many
#: decimals as its step, value and bounds have; without a step it kept none (4.95 became 495)
NUMBER_STEP = 1e-4
NAME_MAX = 60  #: longest student name [characters]
PROGRESS_FORMAT = "fjmpc-lab-progress-2"
NOT_RUN = "Set up, then Run this step before checking"


def _number(raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw) or abs(raw) > NUMBER_LIMIT:
        raise ParameterError("prediction", f"a finite number within ±{NUMBER_LIMIT:g}", str(raw)[:40])
    return float(raw)


def _name(raw: Any) -> str:
    """A student's name as typed; the refusal does not repeat it (it is kept nowhere but the tab and the file)."""
    if not isinstance(raw, str) or len(raw) > NAME_MAX or not raw.isprintable():
        raise ParameterError("name", f"printable text of at most {NAME_MAX} characters")
    return raw


def progress_file_name(name: str, day: datetime.date) -> str:
    """The hand-in's file name: ``fjmpc_lab_progress_<name>_<YYYY-MM-DD>.json``, the name reduced to
    letters, digits, ``-`` and ``_`` (any script), at most 40 of them; without a name, the date alone."""
    safe = re.sub(r"[^\w-]+", "_", name).strip("_-")[:40]
    return f"fjmpc_lab_progress_{safe + '_' if safe else ''}{day.isoformat()}.json"


def _flag(raw: Any) -> bool:
    if not isinstance(raw, bool):
        raise ParameterError("Follow lecturer", "true or false", str(raw)[:40])
    return raw


@dataclass(frozen=True)
class Answered:
    """One checked step of a student's progress."""

    lesson: str  #: the lesson's id
    step: int
    question: str
    answer: str | float  #: a choice's key, or the number
    answer_text: str  #: the choice's text, or the number with its unit
    right_answer: str | float | None  #: the choice the run shows, or the measured number (None: not reached)
    right_text: str  #: the right choice's text, or the measured number with its unit ("" if not reached)
    measured: float | bool | None  #: None: the run never reached the event the step measures
    held: bool  #: False also when not reached (``reached_event``)
    reached_event: bool
    not_reached: str  #: why the run did not reach its event ("" if it did)
    setup_changed: bool  #: the student changed the step's setup before or during the run
    t: float  #: the run's end [s of simulated time]
    controller: str


@dataclass(frozen=True)
class _Running:
    """A Run under way: its step (lesson id, number), set-up generation and the setup it ran from."""

    lesson: str
    step: Step
    generation: int
    setup: str  #: ``setup_print`` right after Set up
    changed: bool  #: already changed at Run


@dataclass(frozen=True)
class Ran:
    """A completed scripted run of a step, measured at its end from its own record."""

    lesson: str
    step: int
    generation: int
    outcome: Outcome
    changed: bool
    t_end: float  #: [s]
    controller: str


class LessonsTab:
    """The lesson controls of one tab, in the current GUI container of ``client``.

    Args:
        session: the tab's session, which the lesson sets up and measures.
        mailbox: the tab's work queue.
        on_change: called after a set-up (the control panel shows the new values).
        refuse: shows a one-line refusal in this tab.
        classroom: the server's class (None: no lecturer, e.g. a lab outside a server).
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        session: LabSession,
        mailbox: Mailbox,
        on_change: Callable[[], None],
        refuse: Callable[[str], None],
        classroom: Classroom | None = None,
    ) -> None:
        self.client, self.session, self.mailbox = client, session, mailbox
        self.on_change, self.refuse = on_change, refuse
        self.lessons: list[Lesson] = lab_lessons()
        self.progress: dict[tuple[str, int], Answered] = {}  # (lesson id, step) -> the last check
        self.generation = 0  # bumped by every Set up: a run is judged only against its own set-up
        self._set_up: tuple[str, int] | None = None  # the step last set up (lesson id, number)
        self._setup_print = ""  # ``setup_print`` right after that Set up
        self._running: _Running | None = None  # the Run under way (read by the scheduler's thread)
        self.result: Ran | None = None  # the last completed run, kept until the next Set up or Run
        self._classroom = classroom
        gui = client.gui
        gui.add_markdown(
            "<small>Each lesson step: read, <b>Set up</b> (at rest, paused), predict, <b>Run</b> (the step's "
            "experiment from t = 0), <b>Check</b>. If you change a value after Set up, the check judges the "
            "run as you changed it.</small>"
        )
        self.follow: Any = gui.add_checkbox(
            "Follow lecturer",
            initial_value=False,
            visible=classroom is not None,
            hint="let the lecturer's pushes replace this tab's setup or step",
        )
        self.followed = gui.add_markdown("")
        self.lesson: Any = gui.add_dropdown("Lesson", self._titles(), initial_value=self._titles()[0])
        self.step: Any = gui.add_dropdown("Step", self._step_names(), initial_value="1")
        self.text = gui.add_markdown("")
        self.choice: Any = gui.add_dropdown("Your prediction", ("–",), initial_value="–")
        self.number: Any = gui.add_number("Your prediction", initial_value=0.0, step=NUMBER_STEP, visible=False)
        self.setup_button = gui.add_button("Set up")
        self.run_button = gui.add_button("Run")
        self.check_button = gui.add_button("Check my prediction")
        self.verdict = gui.add_markdown("")
        with gui.add_folder("My progress", expand_by_default=False):
            self.progress_md = gui.add_markdown("*No step checked yet.*")
            self.name: Any = gui.add_text(
                "Your name", initial_value="", hint="for the hand-in: kept only in this tab and the downloaded file"
            )
            self.download = gui.add_button("Download my progress (JSON)")
        self.lecturer: LecturerPanel | None = None
        if classroom is not None:
            with gui.add_folder("Lecturer", expand_by_default=False):
                self.lecturer = LecturerPanel(client, self, classroom, mailbox, refuse)
        self.validators: dict[str, Callable[[Any], Any]] = {
            handle_id(self.lesson): one_of("lesson", self._titles),
            handle_id(self.step): one_of("step", self._step_names),
            handle_id(self.choice): one_of("prediction", lambda: tuple(self.choice.options)),
            handle_id(self.number): _number,
            handle_id(self.name): _name,
            handle_id(self.follow): _flag,
            **{
                handle_id(b): check_click
                for b in (self.setup_button, self.run_button, self.check_button, self.download)
            },
            **(self.lecturer.validators if self.lecturer else {}),
        }
        self._wire()
        self._show()

    # ---- what is shown -------------------------------------------------------------------

    def _titles(self) -> tuple[str, ...]:
        return tuple(f"{i + 1}. {les.title}" for i, les in enumerate(self.lessons))

    def current_lesson(self) -> Lesson:
        """The lesson shown now."""
        return self.lessons[self._titles().index(self.lesson.value)]

    def _step_names(self) -> tuple[str, ...]:
        return tuple(str(s.number) for s in self.current_lesson().steps) if hasattr(self, "lesson") else ("1",)

    def current_step(self) -> Step:
        """The step shown now."""
        lesson = self.current_lesson()
        return lesson.steps[min(int(self.step.value), len(lesson.steps)) - 1]

    def _key(self) -> tuple[str, int]:
        return self.current_lesson().id, self.current_step().number

    def _show(self) -> None:
        lesson, step = self.current_lesson(), self.current_step()
        p = step.prediction
        lines = [
            f"**{md(lesson.title)}** · step {step.number} of {len(lesson.steps)} · compare with the paper's "
            f"{md(lesson.paper)}",
            md(step.text),
            f"**Predict:** {md(p.question)}",
        ]
        if p.kind == "choice":
            lines.append("  \n".join(f"*{md(k)}*: {md(text)}" for k, text in p.choices))
            options = tuple(f"{k}: {text}"[:80] for k, text in p.choices)  # a dropdown shows its options as text
            self.choice.options = options
            self.choice.value = options[0]
        else:
            lines.append(f"(a number{', in ' + md(p.unit) if p.unit else ''}; decimals and a sign as you need)")
            self.number.label = f"Your prediction [{p.unit}]" if p.unit else "Your prediction"
        self.choice.visible = p.kind == "choice"
        self.number.visible = p.kind == "number"
        self.text.content = "\n\n".join(lines)
        self.verdict.content = ""

    def show(self, lesson_id: str, number: int) -> None:
        """Show step ``number`` of the lesson ``lesson_id`` (ParameterError if there is none)."""
        i = next((i for i, les in enumerate(self.lessons) if les.id == lesson_id), None)
        if i is None or not 1 <= number <= len(self.lessons[i].steps):
            raise ParameterError("lesson step", "a step of a lesson this lab offers", f"{lesson_id} {number}"[:60])
        self.lesson.value = self._titles()[i]  # (server-side: the handlers below ignore it)
        self.step.options = self._step_names()
        self.step.value = str(number)
        self._show()

    # ---- actions (on the tab's work queue) --------------------------------------------------

    def _wire(self) -> None:
        def queued(key: str, job: Callable[[], None]) -> Callable[[Any], Any]:
            async def handler(event: Any) -> None:
                if event.client is not None:  # a student's input, not the server setting the value
                    self.mailbox.put("lesson:" + key, lambda: self.guarded(job))

            return handler

        self.lesson.on_update(queued("lesson", self._on_lesson))
        self.step.on_update(queued("step", self._show))
        self.setup_button.on_click(queued("setup", self.set_up))
        self.run_button.on_click(queued("run", self.run))
        self.check_button.on_click(queued("check", self.check))
        self.download.on_click(queued("download", self._on_download))
        self.follow.on_update(queued("follow", self._on_follow))

    def guarded(self, job: Callable[[], None]) -> None:
        """Run ``job``; a refusal (no data yet, a bad value) is said in this tab, the session goes on."""
        try:
            job()
        except FjmpcLabError as exc:
            self.refuse(str(exc))

    def _on_lesson(self) -> None:
        names = self._step_names()
        self.step.options = names
        self.step.value = names[0]
        self._show()

    def _on_follow(self) -> None:
        self.followed.content = (
            "<small>Following the lecturer: a push replaces this tab's setup.</small>" if self.follow.value else ""
        )
        if self._classroom is not None:
            self._classroom.changed()

    def set_up(self) -> None:
        """Put the session in the shown step's state, at rest, paused; forget any earlier run's result."""
        self.generation += 1
        self._set_up, self.result, self._running = None, None, None
        setup(self.session, self.current_step())  # (its reset cancels a run under way)
        self._set_up, self._setup_print = self._key(), setup_print(self.session)
        self.verdict.content = "*Set up: at rest, paused. Predict, then Run.*"
        self.on_change()

    def run(self) -> None:
        """Run the shown step's script from rest (t = 0) at full speed, then pause there.

        Refused unless this step is the one set up. The scheduler steps the run in slices of
        this tab's share of the server (as it steps a flat-out session), so a slow setup's run
        holds no worker and delays no other tab; the simulation speed changes nothing in it."""
        lesson, step = self.current_lesson(), self.current_step()
        if self._set_up != (lesson.id, step.number):
            self.verdict.content = "*Set up this step first, then Run.*"
            self.refuse("Run: set up this step first (Set up), then Run")
            return
        self.result = None
        changed = setup_print(self.session) != self._setup_print
        self._running = _Running(lesson.id, step, self.generation, self._setup_print, changed)
        try:
            self.session.start_script(step.duration, step.release, self._ran, from_rest=True)
        except FjmpcLabError:
            self._running = None
            raise
        self.verdict.content = "*Running the step from rest at full speed …*"

    def _ran(self, completed: bool) -> None:
        """The run ended (the scheduler's thread, the session locked): its record is copied now,
        before anything can change the session, and measured on the tab's queue."""
        running, self._running = self._running, None
        record = Record.of(self.session) if completed and running is not None else None
        changed = running is not None and (running.changed or setup_print(self.session) != running.setup)

        def job() -> None:
            if running is not None and running.generation != self.generation:
                return  # set up again since: this run is no longer the tab's
            if record is not None and running is not None:
                out = outcome(running.step, record)
                self.result = Ran(
                    running.lesson,
                    running.step.number,
                    running.generation,
                    out,
                    changed,
                    record.t_end,
                    record.controller_name,
                )
                stop = " (a safety stop ended it)" if record.stop_event is not None else ""
                self.verdict.content = (
                    f"*Ran the step from t = 0 to {record.t_end:.2f} s{stop} and paused: now Check.*"
                    if out.measured is not None
                    else f"*Ran to t = {record.t_end:.2f} s{stop}, but {md(out.missed)}: Check will not judge it.*"
                )
            elif completed:
                self.verdict.content = f"*Ran to t = {self.session.t:.2f} s and paused.*"
            else:
                self.verdict.content = "*The run was stopped by a reset: Set up, then Run again.*"
            self.on_change()

        self.mailbox.put("lesson:ran", lambda: self.guarded(job))

    def answer(self) -> str | float:
        """The student's prediction: a choice's key, or the number."""
        step = self.current_step()
        if step.prediction.kind == "choice":
            return str(self.choice.value).split(":", 1)[0]
        return float(self.number.value)

    def _text_of(self, step: Step, value: str | float | bool | None) -> str:
        """A choice key's text, or a number with its unit."""
        p = step.prediction
        if value is None:
            return ""
        if isinstance(value, str):
            return dict(p.choices).get(value, value)
        if isinstance(value, bool):
            return "yes" if value else "no"
        return f"{value:g}" + (f" {p.unit}" if p.unit else "")

    def check(self) -> None:
        """Judge the last completed run of the shown step (since its Set up), show the verdict and keep it.

        Anything else (no run, a run of another step, a run under way, a Set up since) is
        refused in one line and nothing is stored."""
        lesson, step = self.current_lesson(), self.current_step()
        key, r = (lesson.id, step.number), self.result
        if self._running is not None:
            self.verdict.content = "*The step is still running: Check when it has paused.*"
            self.refuse("Check: the step is still running; check when it has paused")
            return
        if r is None or (r.lesson, r.step) != key or r.generation != self.generation or self._set_up != key:
            self.verdict.content = f"*{NOT_RUN}.*"
            self.refuse(f"Check: {NOT_RUN.lower()}")
            return
        answer = self.answer()
        measured = r.outcome.measured
        note = (
            "\n\n*You changed the setup after Set up: this is the verdict on the run as you changed it, "
            "not on the lesson's experiment.*"
            if r.changed
            else ""
        )
        if measured is None:
            held, right = False, None
            self.verdict.content = (
                f"– **Not judged:** the run never reached what this step measures ({md(r.outcome.missed)}). "
                f"Set up and Run again.{note}"
            )
        else:
            v = verdict(step, answer, measured)
            held, right = v.correct, v.right_answer
            shown = f"{md(right)}* ({md(self._text_of(step, right))})" if isinstance(right, str) else f"{right:.3g}*"
            head = "✔ **Your prediction held.**" if held else f"✘ **It did not:** the run shows *{shown}."
            self.verdict.content = f"{head} {md(v.explanation)}\n\nCompare with the paper's {md(lesson.paper)}.{note}"
        self.progress[key] = Answered(
            lesson.id,
            step.number,
            step.prediction.question,
            answer,
            self._text_of(step, answer),
            right,
            self._text_of(step, right),
            measured,
            held,
            measured is not None,
            r.outcome.missed,
            r.changed,
            round(r.t_end, 6),
            r.controller,
        )
        self._show_progress()
        if self._classroom is not None:
            self._classroom.changed()

    # ---- progress ------------------------------------------------------------------------

    def _show_progress(self) -> None:
        titles = {les.id: les.title for les in self.lessons}
        held = sum(a.held for a in self.progress.values())
        rows = [
            f"{('✔' if a.held else '✘') if a.reached_event else '–'} {md(titles.get(a.lesson, a.lesson))}, "
            f"step {a.step}: answered *{md(a.answer_text)}*{'' if a.reached_event else ' (not judged: no event)'}"
            for a in sorted(self.progress.values(), key=lambda a: (a.lesson, a.step))
        ]
        self.progress_md.content = f"**{len(self.progress)} steps checked, {held} held.**  \n" + "  \n".join(rows)

    def progress_json(self) -> str:
        """The progress as JSON to hand in: the student's name, every checked step, the date and version."""
        titles = {les.id: les.title for les in self.lessons}
        doc = {
            "format": PROGRESS_FORMAT,
            "version": __version__,
            "student": str(self.name.value),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "checked": len(self.progress),
            "held": sum(a.held for a in self.progress.values()),
            "not_reached": sum(not a.reached_event for a in self.progress.values()),
            "steps": [{**asdict(a), "title": titles.get(a.lesson, a.lesson)} for _, a in sorted(self.progress.items())],
        }
        return json.dumps(doc, indent=2, ensure_ascii=False)

    def progress_file_name(self) -> str:
        """The hand-in's file name, with the student's name and today's date (UTC)."""
        return progress_file_name(str(self.name.value), datetime.datetime.now(datetime.timezone.utc).date())

    def report_files(self) -> dict[str, bytes]:
        """What the lab report's zip gets from this tab: the progress, once a step is checked."""
        return {"lessons_progress.json": self.progress_json().encode()} if self.progress else {}

    def _on_download(self) -> None:
        self.client.send_file_download(self.progress_file_name(), self.progress_json().encode(), save_immediately=True)

    # ---- the class (``classroom.Member``) ---------------------------------------------------

    @property
    def following(self) -> bool:
        return bool(self.follow.value)

    def answer_to(self, lesson: str, step: int) -> tuple[str, bool] | None:
        """The checked prediction of that step: (a choice's key, or the number to 4 digits), held."""
        a = self.progress.get((lesson, step))
        if a is None or a is self._checked_before_push(lesson, step):  # a check of an earlier push
            return None
        if not a.reached_event:  # not judged (the run missed its event): not a count of the class's verdicts
            return None
        if isinstance(a.answer, str):
            return a.answer.split(":", 1)[0].strip(), a.held  # the key, also if the text is kept with it
        return f"{a.answer:.4g}", a.held  # 4.95 stays 4.95 on the projector (not 5)

    def follow_setup(self, setup_json: str) -> None:
        """Queue: take the lecturer's setup and run it live from rest, t = 0, traces cleared."""

        def job() -> None:
            if not self.following:  # unticked since the push: nothing changes
                return
            self.session.load_json(setup_json)
            self.session.reset()  # (ends a lesson run in progress; its verdict line says so)
            self.session.set_value("paused", False)  # a paused tab (e.g. after a lesson Run) runs too
            self.followed.content = (
                "<small>The lecturer pushed a setup: this tab runs it live from rest (t = 0).</small>"
            )
            self.on_change()

        self.mailbox.put("lesson:follow-setup", lambda: self.guarded(job))

    def _checked_before_push(self, lesson: str, step: int) -> object:
        """The check of that step this tab had when the lecturer last pushed it (None if none)."""
        pushed = getattr(self, "_pushed", None)
        return pushed[1] if pushed is not None and pushed[0] == (lesson, step) else None

    def follow_step(self, lesson: str, step: int) -> None:
        def job() -> None:
            if not self.following:
                return
            # a step pushed again is a new experiment: the class's counts start from 0
            self._pushed = ((lesson, step), self.progress.get((lesson, step)))
            self.show(lesson, step)
            self.set_up()
            self.followed.content = "<small>The lecturer pushed this step: predict, then Run.</small>"

        self.mailbox.put("lesson:follow-step", lambda: self.guarded(job))

    def class_changed(self) -> None:
        panel = self.lecturer
        if panel is not None:
            self.mailbox.put("lesson:class", lambda: self.guarded(panel.show_counts))
