"""PNGs of the running lab, from headless Chromium (for the README).

``python -m fjmpc_lab.devtools.screenshot assets/lab.png [WxH]`` (1600x1000 by default; the
README's other is 1280x720) starts a server on a free port, opens the page, lets the septic
reference run for a few seconds, releases the pendulum and captures the page 1.4 s later, the
strike in the plots. ``... screenshot --lesson assets/lab-lesson.png``
captures a lesson step after Set up, a prediction, Run and Check; ``... screenshot --lecturer
assets/lab-lecturer.png`` a lecturer's tab with its Class panel after pushing a step to three
raw-client students (two following, who answer); ``... screenshot --arm assets/lab-arm.png``
arm-3 under MPC-fast on its septic, chosen in the page, with the elbow's plots. Needs playwright and Debian's chromium.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


@contextlib.contextmanager
def _lab_page(executable: str, width: int, height: int) -> Iterator[tuple[Any, Any]]:
    """A lab server on a free port and one page of it in headless Chromium, its controls shown:
    (the server, the page); both closed afterwards."""
    from playwright.sync_api import sync_playwright

    from fjmpc_lab.app.server import serve

    lab = serve(port=0, block=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(lab.url)
            page.locator("label", has_text="Joint stiffness K").first.wait_for(timeout=60_000)
            # headless Chromium renders WebGL in software, and viser says so in a notice
            page.evaluate("document.getElementById('webgl-software-rendering')?.remove()")
            yield lab, page
            browser.close()
    finally:
        lab.stop()


def take_screenshot(
    path: str | Path,
    *,
    executable: str = "/usr/bin/chromium",
    width: int = 1600,
    height: int = 1000,
    settle_s: float = 8.0,
) -> Path:
    """Save a screenshot of a fresh lab page to ``path`` (PNG) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _lab_page(executable, width, height) as (lab, page):
        time.sleep(settle_s)
        lab_session = next(iter(lab.labs.values())).session
        lab_session.set_value("exaggeration", 25.0)
        lab_session.release_pendulum()
        time.sleep(1.4)  # the swing, the strike and the first of its ringing
        page.screenshot(path=str(path))
    return path


def take_lesson_screenshot(
    path: str | Path, *, executable: str = "/usr/bin/chromium", width: int = 1280, height: int = 900
) -> Path:
    """Save a lesson step (torque limits, step 1) after its check to ``path``."""
    path = Path(path)
    with _lab_page(executable, width, height) as (lab, page):
        page.get_by_role("tab", name="Lessons").click()
        tab = next(iter(lab.labs.values())).lessons
        title = next(t for t in tab._titles() if "Torque limits" in t)
        page.locator("label", has_text="Lesson").first.click()
        page.get_by_role("option", name=title, exact=True).click()
        page.get_by_text("Predict:", exact=False).first.wait_for(timeout=30_000)
        page.get_by_role("button", name="Set up", exact=True).click()
        page.get_by_text("Set up: predict", exact=False).first.wait_for(timeout=30_000)
        page.get_by_role("button", name="Run", exact=True).click()
        page.get_by_text("now Check", exact=False).first.wait_for(timeout=120_000)
        page.get_by_role("button", name="Check my prediction", exact=True).click()
        page.get_by_text("It did not", exact=False).first.wait_for(timeout=30_000)
        time.sleep(1.0)
        page.screenshot(path=str(path))
    return path


def take_lecturer_screenshot(
    path: str | Path, *, executable: str = "/usr/bin/chromium", width: int = 1280, height: int = 900
) -> Path:
    """Save the lecturer's panel after a pushed step and two students' answers to ``path``."""
    from fjmpc_lab.app.infra.viser_adapter import handle_id
    from fjmpc_lab.devtools.rawclient import RawClient

    def until(cond: Any, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise TimeoutError("the lab did not get there")
            time.sleep(0.05)

    path = Path(path)
    students: list[RawClient] = []
    with _lab_page(executable, width, height) as (lab, page):
        try:
            (lecturer,) = lab.labs.values()
            for _ in range(3):
                students.append(RawClient(lab.port))
            until(lambda: len(lab.labs) == 4)
            pupils = [lab.labs[c] for c in sorted(lab.labs) if lab.labs[c] is not lecturer]
            for rc, s in zip(students[:2], pupils[:2], strict=True):
                rc.send_gui_value(handle_id(s.lessons.follow), True)
            until(lambda: sum(s.lessons.following for s in pupils) == 2)
            page.get_by_role("tab", name="Lessons").click()
            tab = lecturer.lessons
            title = next(t for t in tab._titles() if "Torque limits" in t)
            page.locator("label", has_text="Lesson").first.click()
            page.get_by_role("option", name=title, exact=True).click()
            until(lambda: tab.current_lesson().id == "torque-limits")
            page.get_by_text("Lecturer", exact=True).first.click()
            box = page.locator("label", has_text="Lecturer code").first.locator("xpath=../../..").locator("input")
            box.first.fill(lab.classroom.code)
            until(lambda: tab.lecturer is not None and tab.lecturer.code.value == lab.classroom.code)
            page.get_by_role("button", name="Enter code", exact=True).click()
            page.get_by_role("button", name="Push this lesson step to followers", exact=True).click()
            for k, (rc, s) in enumerate(zip(students[:2], pupils[:2], strict=True)):
                until(lambda s=s: "pushed this step" in s.lessons.followed.content)
                rc.send_gui_value(handle_id(s.lessons.run_button), True)
                until(lambda s=s: "now Check" in s.lessons.verdict.content, 120.0)
                rc.send_gui_value(handle_id(s.lessons.choice), s.lessons.choice.options[k])
                until(lambda s=s, k=k: s.lessons.choice.value == s.lessons.choice.options[k])
                rc.send_gui_value(handle_id(s.lessons.check_button), True)
            # the Class panel above the controls counts them (no scrolling: it is at the top)
            page.get_by_text("2 of 2 following checked", exact=False).first.wait_for(timeout=60_000)
            time.sleep(1.0)
            page.screenshot(path=str(path))
        finally:
            for rc in students:
                rc.close()
    return path


def take_arm_screenshot(
    path: str | Path, *, executable: str = "/usr/bin/chromium", width: int = 1600, height: int = 1000
) -> Path:
    """Save arm-3 under MPC-fast on the septic, chosen in the page, the elbow's plots shown, to ``path``."""
    path = Path(path)
    with _lab_page(executable, width, height) as (lab, page):
        (tab,) = lab.labs.values()
        page.set_default_timeout(180_000)  # (software WebGL on a busy machine: clicks wait for the CPU)
        for label, option in (("Robot", "arm-3"), ("Arm controller", "mpc-fast"), ("Arm reference", "septic")):
            control = page.locator("label", has_text=label).first
            control.wait_for(timeout=120_000)  # (the Arm folder's appear once the arm is built)
            page.locator(f'[id="{control.get_attribute("for")}"]').click()
            page.get_by_role("option", name=option, exact=True).click()
        page.get_by_role("tab", name="Arm joint").click()
        arm = tab.session.arm
        end = time.monotonic() + 300.0
        # mid-motion on the way out (the septic from 0.5 s after it was chosen, over 1 s, repeated every 6 s)
        while arm.reference_name != "septic" or not 1.05 < (arm.t - arm.references[0].t_start) % 6.0 < 1.2:
            if time.monotonic() > end:
                raise TimeoutError("the arm did not get to its motion")
            time.sleep(0.01)
        arm.set_value("paused", True)  # (the picture: the plots and the scene of one moment)
        time.sleep(1.5)
        page.screenshot(path=str(path))
    return path


if __name__ == "__main__":
    if sys.argv[1:2] == ["--arm"]:
        print(take_arm_screenshot(sys.argv[2] if len(sys.argv) > 2 else "assets/lab-arm.png"))
    elif sys.argv[1:2] == ["--lecturer"]:
        print(take_lecturer_screenshot(sys.argv[2] if len(sys.argv) > 2 else "assets/lab-lecturer.png"))
    elif sys.argv[1:2] == ["--lesson"]:
        print(take_lesson_screenshot(sys.argv[2] if len(sys.argv) > 2 else "assets/lab-lesson.png"))
    else:
        w, h = (int(v) for v in sys.argv[2].split("x")) if len(sys.argv) > 2 else (1600, 1000)
        print(take_screenshot(sys.argv[1] if len(sys.argv) > 1 else "assets/lab.png", width=w, height=h))
