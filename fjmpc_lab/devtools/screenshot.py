"""A PNG of the running lab, from headless Chromium (for the README).

``python -m fjmpc_lab.devtools.screenshot assets/lab.png`` starts a server on a free port,
opens the page, lets the septic reference run for a few seconds, releases the pendulum
and captures the page as it strikes the link. Needs playwright and Debian's chromium.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]  # fmt: skip


def take_screenshot(path: str | Path, *, executable: str = "/usr/bin/chromium", width: int = 1600,
                    height: int = 1250, settle_s: float = 6.0) -> Path:  # fmt: skip
    """Save a screenshot of a fresh lab page to ``path`` (PNG) and return the path."""
    from playwright.sync_api import sync_playwright

    from fjmpc_lab.app.server import serve

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lab = serve(port=0, block=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(lab.url)
            page.locator("label", has_text="Joint stiffness K").first.wait_for(timeout=60_000)
            time.sleep(settle_s)
            # headless Chromium renders WebGL in software, and viser says so in a notice
            page.evaluate("document.getElementById('webgl-software-rendering')?.remove()")
            lab_session = next(iter(lab.labs.values())).session
            lab_session.set_value("exaggeration", 25.0)
            lab_session.release_pendulum()
            time.sleep(0.25)
            page.screenshot(path=str(path))
            browser.close()
    finally:
        lab.stop()
    return path


if __name__ == "__main__":
    print(take_screenshot(sys.argv[1] if len(sys.argv) > 1 else "assets/lab.png"))
