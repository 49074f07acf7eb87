"""The Lessons tab's "Lecturer" folder and the lecturer's projector view.

Before the code: a text box and *Enter*. A wrong code is refused and this connection's next
attempt waits (``classroom``); the box is emptied at once, so the code stays in the tab only
as long as it takes to check it, and nothing the server sends ever contains it. After the
code: *Push my setup* (this tab's parameters, ``LabSession.to_json``) and *Push this lesson
step* to every following student. A pushed step is also set up on the lecturer's own tab,
so the projector shows the class's experiment, and a "Class" panel docked above the
controls (the top of the screen, above the fold) shows the pushed step, the followers'
predictions as a bar chart, how many checked and whether their predictions held, in type
large enough for the back of a room; it is redrawn whenever the class changes.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser

from fjmpc_lab.app.infra.classroom import MAX_CODE, ClassCounts, Classroom
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.app.views.glyphs import page_text
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.lessons import Lesson, Step, markdown_text  # titles, answer keys: raw HTML as text
from fjmpc_lab.session.controls import check_click

if TYPE_CHECKING:
    from fjmpc_lab.app.views.lessons_tab import LessonsTab

MAX_BARS = 6  #: bars of a number step's chart: more distinct answers are put into this many ranges
#: held and not held: blue and orange (told apart with a red-green deficiency), light fills under
#: the bars' dark text, dark shades for the words
HELD, NOT_HELD = "#74c0fc", "#ffa94d"
HELD_TEXT, NOT_HELD_TEXT = "#1864ab", "#c2410c"


def plural(n: int, noun: str) -> str:
    """``1 tab``, ``2 tabs``: ``n`` and the noun, plural unless ``n`` is 1."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _code_text(raw: Any) -> str:
    """The code box's raw value: text, bounded (never echoed in the refusal)."""
    if not isinstance(raw, str) or len(raw) > 2 * MAX_CODE:
        raise ParameterError("lecturer code", f"text of at most {2 * MAX_CODE} characters")
    return raw


def _number(text: str) -> float:
    """A number step's answer as ``answer_to`` wrote it (nan, left out of the chart, if it is not one)."""
    try:
        return float(text)
    except ValueError:
        return math.nan


def bars(step: Step, counts: ClassCounts) -> list[tuple[str, str, int, int]]:
    """The chart's bars: (label, the choice's text or "", followers, of them whose prediction held).

    A choice step has one bar per choice, in the lesson's order (a choice no one picked
    shows as an empty bar); a number step one bar per distinct answer, sorted, or
    ``MAX_BARS`` equal ranges between the smallest and the largest when there are more.
    """
    p = step.prediction
    if p.kind == "choice":
        keys = [k for k, _ in p.choices] + sorted(set(counts.answers) - {k for k, _ in p.choices})
        text = dict(p.choices)
        return [(k, text.get(k, ""), counts.answers.get(k, 0), counts.held_by_answer.get(k, 0)) for k in keys]
    unit = f" {p.unit}" if p.unit else ""
    values = sorted((v, a) for a in counts.answers if math.isfinite(v := _number(a)))
    if len(values) <= MAX_BARS:
        return [(a + unit, "", counts.answers[a], counts.held_by_answer.get(a, 0)) for _, a in values]
    lo, hi = values[0][0], values[-1][0]
    width = (hi - lo) / MAX_BARS
    out = []
    for i in range(MAX_BARS):
        a, b = lo + i * width, lo + (i + 1) * width
        inside = [s for v, s in values if a <= v < b or (i == MAX_BARS - 1 and v == hi)]
        out.append(
            (
                f"{a:.3g}–{b:.3g}{unit}",
                "",
                sum(counts.answers[s] for s in inside),
                sum(counts.held_by_answer.get(s, 0) for s in inside),
            )
        )
    return out


def projector_html(counts: ClassCounts, lessons: list[Lesson]) -> str:
    """The Class panel's HTML: the pushed step, its prediction counts as bars, checked and held.

    Every text from a lesson or a student is escaped (viser's HTML element renders its
    content as is). Counts are 28 px bold, their words 24 px: readable at 1280×720 from the
    back of a room, in the ~320 px of height the panel has there (a choice's text sits in its
    bar). Held and not held are said in words, not only by colour.
    """

    def e(text: str) -> str:
        return html.escape(page_text(text))

    text = "font-size:24px;line-height:1.3;margin:4px 0"
    num = "font-size:28px;font-weight:700"
    found = None
    if counts.step is not None:
        lesson = next((les for les in lessons if les.id == counts.step[0]), None)
        if lesson is not None and 1 <= counts.step[1] <= len(lesson.steps):
            found = lesson, lesson.steps[counts.step[1] - 1]
    if found is None:
        return (
            f"<div><div style='{text}'><span style='{num}'>{counts.following}</span> of "
            f"{plural(counts.students, 'student tab')} follow{'s' if counts.following == 1 else ''} you</div>"
            "<div style='font-size:20px;line-height:1.3'>No lesson step pushed yet: choose one in the "
            "Lessons tab and press <b>Push this lesson step</b>.</div></div>"
        )
    lesson, step = found
    rows = []
    full = max(counts.following, counts.answered, 1)  # a full bar: every follower gave that answer
    seg = "position:absolute;top:0;bottom:0"
    choice_step = step.prediction.kind == "choice"
    for label, choice, n, held in bars(step, counts):
        inside = choice if choice_step else label  # a number's value (and unit) is too wide for the margin
        rows.append(
            "<div style='display:flex;align-items:center;gap:8px;margin:4px 0'>"
            + (f"<div style='font-size:24px;font-weight:700;min-width:1.2em'>{e(label)}</div>" if choice_step else "")
            + "<div style='flex:1;position:relative;height:30px;background:#e9ecef;border-radius:4px;"
            "overflow:hidden'>"
            f"<div style='{seg};left:0;width:{100 * held / full:.1f}%;background:{HELD}'></div>"
            f"<div style='{seg};left:{100 * held / full:.1f}%;width:{100 * (n - held) / full:.1f}%;"
            f"background:{NOT_HELD}'></div>"
            f"<div style='position:relative;padding:0 6px;font-size:{16 if choice_step else 20}px;line-height:30px;"
            f"font-weight:{400 if choice_step else 700};color:#212529;"
            f"white-space:nowrap;overflow:hidden;text-overflow:ellipsis'>{e(inside)}</div></div>"
            f"<div style='{num};min-width:1.1em;text-align:right'>{n}</div></div>"
        )
    # the counts first, under the title: with many bars the panel scrolls, and the bars go first
    return (
        "<div>"
        f"<div style='font-size:22px;font-weight:700;line-height:1.2'>{e(lesson.title)} · step {step.number}</div>"
        f"<div style='{text}'><span style='{num}'>{counts.answered}</span> of "
        f"<span style='{num}'>{counts.following}</span> following checked: "
        f"<b style='color:{HELD_TEXT};white-space:nowrap'>{counts.held} held</b>, "
        f"<b style='color:{NOT_HELD_TEXT};white-space:nowrap'>{counts.answered - counts.held} did not</b></div>"
        f"<div style='font-size:17px;line-height:1.3;margin:2px 0 4px 0'>{e(step.prediction.question)}</div>"
        + "".join(rows)
        + f"<div style='font-size:17px;color:#495057'>{plural(counts.students, 'student tab')} in all</div></div>"
    )


class LecturerPanel:
    """The lecturer controls of one tab (in the current GUI container of ``client``)."""

    def __init__(
        self,
        client: viser.ClientHandle,
        tab: LessonsTab,
        classroom: Classroom,
        mailbox: Mailbox,
        refuse: Callable[[str], None],
    ) -> None:
        self.client, self.cid, self.tab, self.classroom = client, client.client_id, tab, classroom
        self.projector: viser.PanelHandle | None = None  # the Class panel, once the code is entered
        self.view: Any = None  # its HTML
        self.mailbox, self.refuse = mailbox, refuse
        gui = client.gui
        self.code: Any = gui.add_text("Lecturer code", initial_value="", hint="the code `fjmpc-lab serve` printed")
        self.enter = gui.add_button("Enter code")
        self.status = gui.add_markdown(
            "<small>For the lecturer: the code `fjmpc-lab serve` printed gives this "
            "tab the controls to lead the class.</small>"
        )
        self.push_setup = gui.add_button(
            "Push my setup to followers",
            visible=False,
            hint="every student tab with Follow lecturer on takes this tab's parameters",
        )
        self.push_step = gui.add_button(
            "Push this lesson step to followers",
            visible=False,
            hint="every following tab shows the step and sets it up",
        )
        self.counts = gui.add_markdown("", visible=False)
        self.validators: dict[str, Callable[[Any], Any]] = {
            handle_id(self.code): _code_text,
            **{handle_id(b): check_click for b in (self.enter, self.push_setup, self.push_step)},
        }
        for button, job in (
            (self.enter, self._on_enter),
            (self.push_setup, self._on_push_setup),
            (self.push_step, self._on_push_step),
        ):
            button.on_click(self._queued(button.label, job))

    def _queued(self, key: str, job: Callable[[], None]) -> Callable[[Any], Any]:
        async def handler(_event: Any) -> None:
            self.mailbox.put("lecturer:" + key, lambda: self._guarded(job))

        return handler

    def _guarded(self, job: Callable[[], None]) -> None:
        try:
            job()
        except ParameterError as exc:
            self.status.content = f"<small style='color:#c00'>{exc}</small>"
            self.refuse(str(exc))

    @property
    def leads(self) -> bool:
        """This tab entered the code."""
        return self.classroom.is_lecturer(self.cid)

    def _on_enter(self) -> None:
        attempt = self.code.value
        self.code.value = ""  # out of the box at once, right or wrong
        self.classroom.enter(self.cid, attempt)
        self.code.visible = self.enter.visible = False
        self.push_setup.visible = self.push_step.visible = self.counts.visible = True
        self.tab.follow.visible = False  # a lecturer leads; it does not follow
        self.status.content = (
            "<small>**You lead the class.** Pushes reach the tabs with Follow lecturer on; "
            "a student's own session is never touched otherwise. The *Class* panel above the "
            "controls is the projector's view of the class.</small>"
        )
        if self.projector is None:  # (a second Enter cannot come: the button is hidden; a forged one is refused)
            gui = self.client.gui
            self.projector = gui.add_panel()
            with self.projector.add_tab("Class"):
                self.view = gui.add_html("")
            # above the controls, at the top of the screen: on the projector without scrolling,
            # and the scene and the plots (the class's experiment) stay in view beside it
            self.projector.dock_above(gui.main_panel)
        self.show_counts()

    def _on_push_setup(self) -> None:
        n = self.classroom.push_setup(self.cid, self.tab.session.to_json())
        self.status.content = (
            f"<small>Setup pushed to {plural(n, 'following tab')}: "
            f"{'it runs' if n == 1 else 'they run'} it live from rest (t = 0).</small>"
        )

    def _on_push_step(self) -> None:
        lesson, step = self.tab.current_lesson(), self.tab.current_step()
        n = self.classroom.push_step(self.cid, lesson.id, step.number)
        self.tab.set_up()  # the lecturer's tab too: the projector shows the class's experiment
        self.status.content = (
            f"<small>{markdown_text(lesson.title)}, step {step.number}, pushed to {plural(n, 'following tab')} "
            "and set up here: press *Run* to run it on the projector.</small>"
        )

    def show_counts(self) -> None:
        """Redraw the class: the folder's one line and the Class panel (the projector's view)."""
        if not self.leads:
            return
        c = self.classroom.counts()
        line = f"**Class:** {plural(c.students, 'student tab')}, **{c.following} following** you."
        if c.step is not None:
            line += f" {c.answered} of {c.following} checked the pushed step, {c.held} held."
        self.counts.content = line
        if self.view is not None:
            self.view.content = projector_html(c, self.tab.lessons)
