"""The arm in headless Chromium: choose arm-3, run MPC-fast on a septic, joint 2's plots carry
data, a bad value for one joint is refused in one line (needs playwright and Chromium, as
``test_app_browser.py``)."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
from _util import wait
from test_app_browser import _control, _open, browser  # noqa: F401 (the module's browser fixture)

from fjmpc_lab.app.server import LabServer
from fjmpc_lab.session.arm_session import col

pytestmark = [
    pytest.mark.browser,
    pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection"),
]
_wait = partial(wait, timeout=120.0, step=0.1)  # software WebGL on a loaded 2-core machine


def _choose(page, label: str, option: str) -> None:  # noqa: ANN001
    _control(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_arm_3_runs_mpc_fast_on_a_septic_plots_joint_2_and_refuses_a_bad_joint_value(
    browser,  # noqa: ANN001, F811
    lab_server: LabServer,
) -> None:
    page, lab = _open(browser, lab_server, size=(1600, 1000))
    try:
        _choose(page, "Robot", "arm-3")
        _wait(lambda: lab.arm.active() and lab.arm.folder.visible)
        _choose(page, "Arm controller", "mpc-fast")
        _choose(page, "Arm reference", "septic")
        arm = lab.session.arm
        assert arm is not None and arm.n == 3
        _wait(lambda: arm.controller_name == "mpc-fast" and arm.reference_name == "septic")
        page.get_by_role("tab", name="Arm joint").click()
        page.get_by_text("Joint 2 (elbow)").first.wait_for()  # the plots' joint, in the page
        _wait(lambda: arm.t > 1.2)  # the septic runs from 0.5 s
        view = lab.arm._view
        assert view is not None
        plots = view[2].plots
        _wait(lambda: np.ptp(np.asarray(plots["position"].data[1])) > 0.01)  # q_d of joint 2 moved on the plot
        with arm.lock:
            newest = arm.history.newest().copy()
        sent = np.asarray(plots["position"].data[2], dtype=float)  # the q series as sent
        assert np.isfinite(sent).all() and abs(sent[-1] - newest[col("q", 2)]) < 0.05
        assert np.ptp(np.asarray(plots["torque"].data[3])) > 0  # τ_m of joint 2 moves
        canvas = page.locator(".uplot canvas").filter(visible=True).first
        before = canvas.evaluate("c => c.toDataURL()")
        _wait(lambda: canvas.evaluate("c => c.toDataURL()") != before, timeout=30.0)  # the page redraws it
        # a bad value for joint 2's stiffness typed into its number box: refused in one line
        box = _control(page, "Stiffness K (joint 2)").locator("xpath=..").locator("input[inputmode]").first
        refused = len(lab.panel.refused)
        box.fill("99999")
        box.press("Enter")
        _wait(lambda: len(lab.panel.refused) > refused or arm.params.K[1] != 362.0)
        assert arm.params.K[1] == 362.0, "the page sent 99999 and it was taken"
        text = lab.panel.refused[-1]
        assert "'K.2'" in text and "[10, 3000]" in text and "\n" not in text
        page.get_by_text("parameter 'K.2' must be").first.wait_for()  # the notice, in the page
        t = arm.t
        _wait(lambda: arm.t > t + 0.3)  # the arm runs on
        assert not lab.failed
    finally:
        page.close()


def test_arm_3_struck_by_the_pendulum_its_joints_plots_react(
    browser,  # noqa: ANN001, F811
    lab_server: LabServer,
) -> None:
    """A student's pace: arm-3 holding still, the wrist's plots shown, *Release pendulum* clicked; the
    pendulum swings, strikes the last link, τ_ext arrives on the plot of joint 3 and the wrist's
    error and torque plots move with it, then settle; the page says the strike is on the arm."""
    page, lab = _open(browser, lab_server, size=(1600, 1000))
    try:
        _choose(page, "Robot", "arm-3")
        _wait(lambda: lab.arm.active() and lab.arm.folder.visible)
        page.get_by_text("the pendulum strike on the last link").first.wait_for()  # the page's note
        page.wait_for_timeout(1500)
        _choose(page, "Arm reference", "hold")
        arm = lab.session.arm
        assert arm is not None
        _wait(lambda: arm.reference_name == "hold")
        page.wait_for_timeout(1000)
        _choose(page, "Plot joint", "joint 3")
        _wait(lambda: arm.plot_joint == 3)
        page.get_by_role("tab", name="Arm joint").click()
        page.get_by_text("Joint 3 (wrist)").first.wait_for()
        view = lab.arm._view
        assert view is not None
        plots = view[2].plots
        page.wait_for_timeout(2000)  # a look at the arm at rest
        assert np.abs(np.asarray(plots["tau"].data[2])).max() == 0.0  # no τ_ext yet
        t_click = arm.t
        page.get_by_role("button", name="Release pendulum").click()
        _wait(lambda: arm.strike is not None)
        t_impact = arm.strike.strike.t_impact
        assert t_click <= arm.pendulum_release_t < t_impact
        _wait(lambda: arm.strike.P is not None and arm.t > t_impact + 0.3)
        # the wrist's plots, as sent: τ_ext of joint 3 (J(q)ᵀn·F̄ = 0.15 m · F̄ > 0), its error and torque react
        _wait(lambda: np.asarray(plots["tau"].data[2]).max() > 1.0)
        assert np.ptp(np.asarray(plots["error"].data[1])) > 1.0  # mrad
        assert np.ptp(np.asarray(plots["tau"].data[1])) > 0.5  # the wrist's spring torque
        assert np.ptp(np.asarray(plots["torque"].data[3])) > 0.1  # its motor answers
        with arm.lock:
            ext = arm.history.last()[:, col("tau_ext", 3)]
        assert np.count_nonzero(ext) == 11 and ext.max() > 5.0
        canvas = page.locator(".uplot canvas").filter(visible=True).first
        before = canvas.evaluate("c => c.toDataURL()")
        _wait(lambda: canvas.evaluate("c => c.toDataURL()") != before, timeout=30.0)  # the page redraws
        page.wait_for_timeout(2000)
        assert arm.stop_reason is None and not lab.failed
    finally:
        page.close()
