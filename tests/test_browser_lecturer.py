"""The lecturer's projector in headless Chromium at 1280 × 720: the Class panel's counts in view.

Fixtures and helpers come from ``test_app_browser.py`` (the same Chromium, page waits and
skips without playwright or Chromium). Students are raw clients' tabs: one page renders
its scene in software at about one core, and this machine has two.
"""

from __future__ import annotations

import pytest
from test_app_browser import PAGE_MS, _choose, _enter_code, _lessons, _open, _wait, browser  # noqa: F401 (a fixture)

from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.devtools.rawclient import RawClient

pytestmark = [
    pytest.mark.browser,
    pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection"),
]

#: the element at an element's centre is that element or inside it: on screen, not scrolled
#: away or hidden under another panel (a bounding box inside the window does not tell that)
_SEEN = """e => { const r = e.getBoundingClientRect();
  const top = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
  return top !== null && (top === e || e.contains(top)); }"""


def _px(element) -> float:  # noqa: ANN001
    """The element's computed font size [px]."""
    return float(element.evaluate("e => getComputedStyle(e).fontSize").removesuffix("px"))


def test_the_projector_shows_the_class_counts_above_the_fold_at_1280x720(browser, lab_server) -> None:  # noqa: ANN001, F811
    """A lecturer page at 1280 × 720 enters the code and pushes step 1 of the slow-and-fast
    command lesson (a number, in N·m) to two following raw-client tabs; they answer 3.15 and
    2.5 and check. Without any scrolling the page shows the Class panel's "2 of 2 following
    checked" line inside the window and on top (``elementFromPoint``), its words at ≥ 24 px
    and its numbers at ≥ 28 px, and the bar of 3.15 N·m; the lecturer's own tab is set up to
    the step."""
    page, lab = _open(browser, lab_server, (1280, 720))
    students = [RawClient(lab_server.port) for _ in range(3)]
    try:
        _wait(lambda: len(lab_server.labs) == 4)
        pupils = [s for s in lab_server.labs.values() if s is not lab]
        for rc, s in zip(students[:2], pupils[:2], strict=True):
            rc.send_gui_value(handle_id(s.lessons.follow), True)
        _wait(lambda: sum(s.lessons.following for s in pupils) == 2)
        _lessons(page)
        page.get_by_text("Lecturer", exact=True).first.click()  # the folder
        _enter_code(page, lab, lab_server.classroom.code)
        page.get_by_text("You lead the class", exact=False).first.wait_for(timeout=PAGE_MS)
        i = next(i for i, les in enumerate(lab.lessons.lessons) if les.id == "slow-and-fast-command")
        _choose(page, "Lesson", lab.lessons._titles()[i])
        _wait(lambda: lab.lessons.current_lesson().id == "slow-and-fast-command")
        page.get_by_role("button", name="Push this lesson step to followers", exact=True).click()
        page.get_by_text("set up here", exact=False).first.wait_for(timeout=PAGE_MS)
        step = lab.lessons.current_step()
        assert step.prediction.kind == "number"
        _wait(lambda: lab.session.controller_name == dict(step.setup)["controller"])  # the lecturer's tab too
        for rc, s, value in zip(students, pupils, (3.15, 2.5), strict=False):
            _wait(lambda s=s: "pushed this step" in s.lessons.followed.content)
            rc.send_gui_value(handle_id(s.lessons.number), value)
            _wait(lambda s=s, v=value: s.lessons.number.value == v)
            rc.send_gui_value(handle_id(s.lessons.run_button), True)
            _wait(lambda s=s: "now Check" in s.lessons.verdict.content, timeout=PAGE_MS / 1000)
            rc.send_gui_value(handle_id(s.lessons.check_button), True)
        checked = page.get_by_text("following checked:", exact=False).first
        checked.wait_for(timeout=PAGE_MS)
        _wait(lambda: checked.inner_text().startswith("2 of 2 following checked"))  # both results came
        box = checked.bounding_box()
        assert box is not None and 0 <= box["x"] and box["x"] + box["width"] <= 1280
        assert 0 <= box["y"] and box["y"] + box["height"] <= 720, box
        assert checked.evaluate(_SEEN), checked.inner_text()
        assert _px(checked) >= 24 and all(_px(n) >= 28 for n in checked.locator("span").all())
        assert page.get_by_text("3.15 N·m", exact=True).first.evaluate(_SEEN)  # a bar, its decimals kept
    finally:
        page.close()
        for rc in students:
            rc.close()
