"""The Lessons tab's "Lecturer" folder: enter the code, then lead the class.

Before the code: a text box and *Enter*. A wrong code is refused and this connection's next
attempt waits (``classroom``); the box is emptied at once, so the code stays in the tab only
as long as it takes to check it, and nothing the server sends ever contains it. After the
code: *Push my setup* (this tab's parameters, ``LabSession.to_json``) and *Push this lesson
step* to every following student, and the class's counts, redrawn whenever they change.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser

from fjmpc_lab.app.infra.classroom import MAX_CODE, Classroom
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.lessons import markdown_text  # lesson titles and answer keys: their raw HTML as text
from fjmpc_lab.session.controls import check_click

if TYPE_CHECKING:
    from fjmpc_lab.app.views.lessons_tab import LessonsTab


def _code_text(raw: Any) -> str:
    """The code box's raw value: text, bounded (never echoed in the refusal)."""
    if not isinstance(raw, str) or len(raw) > 2 * MAX_CODE:
        raise ParameterError("lecturer code", f"text of at most {2 * MAX_CODE} characters")
    return raw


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
        self.cid, self.tab, self.classroom = client.client_id, tab, classroom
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
            "a student's own session is never touched otherwise.</small>"
        )
        self.show_counts()

    def _on_push_setup(self) -> None:
        n = self.classroom.push_setup(self.cid, self.tab.session.to_json())
        self.status.content = f"<small>Setup pushed to {n} following tabs.</small>"

    def _on_push_step(self) -> None:
        lesson, step = self.tab.current_lesson(), self.tab.current_step()
        n = self.classroom.push_step(self.cid, lesson.id, step.number)
        self.status.content = (
            f"<small>{markdown_text(lesson.title)}, step {step.number}, pushed to {n} following tabs.</small>"
        )

    def show_counts(self) -> None:
        """Redraw the class's counts (students, followers, answers to the pushed step)."""
        if not self.leads:
            return
        c = self.classroom.counts()
        lines = [f"**Class:** {c.students} student tabs, **{c.following} follow** you."]
        if c.step is None:
            lines.append("No lesson step pushed yet.")
        else:
            titles = {les.id: markdown_text(les.title) for les in self.tab.lessons}
            how = " · ".join(f"*{markdown_text(a)}*: {n}" for a, n in sorted(c.answers.items()))
            lines.append(
                f"**Pushed:** {titles.get(c.step[0], c.step[0])}, step {c.step[1]}: "
                f"**{c.answered} answered**" + (f" ({how}); {c.held} held" if c.answered else "")
            )
        self.counts.content = "  \n".join(lines)
