"""The lab in headless Chromium: controls by label, live data, isolated tabs, refused values.

Needs the ``playwright`` package and a Chromium (Debian: ``apt-get install -y chromium``;
never ``playwright install``). Without them these tests skip with that hint, except under
``CI=true`` where a missing browser is a failure.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from functools import partial

import pytest
from _util import wait

from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.server import LabServer
from fjmpc_lab.devtools.rawclient import RawClient
from fjmpc_lab.devtools.screenshot import CHROMIUM_ARGS

pytestmark = [
    pytest.mark.browser,
    pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection"),
]

HOW_TO = "install them with `pip install playwright` and `apt-get install -y chromium` (not `playwright install`)"


def _chromium() -> str | None:
    for path in (
        os.environ.get("CHROMIUM"),
        "/usr/bin/chromium",
        shutil.which("chromium"),
        shutil.which("chromium-browser"),
    ):
        if path and os.path.exists(path):
            return path
    return None


def _missing(what: str) -> None:
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"browser tests need {what} under CI=true; {HOW_TO}")
    pytest.skip(f"{what} not available; {HOW_TO}")


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("the playwright package")
    exe = _chromium()
    if exe is None:
        _missing("Chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        yield b
        b.close()


# Each headless page renders its WebGL scene in software (about one core for the first page on a
# 2-core machine), so a page a test opens later waits for the CPU: generous deadlines.
# (90 s was not enough for a page, nor playwright's default 30 s for a click, beside other suites)
PAGE_MS = 180_000  #: deadline for what a page shows, and for each click (the pages' default) [ms]
_wait = partial(wait, timeout=60.0, step=0.05)


def _open(browser, server: LabServer, size: tuple[int, int] = (1100, 760)):
    """Open a page of ``size`` (width, height), wait until its lab is built; returns (page, its ClientLab)."""
    before = set(server.labs)
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.set_default_timeout(PAGE_MS)
    page.goto(server.url)
    page.locator("label", has_text="Joint stiffness K").first.wait_for(timeout=PAGE_MS)
    _wait(lambda: set(server.labs) - before)
    (cid,) = set(server.labs) - before
    return page, server.labs[cid]


def _control(page, label: str):
    """The input element of the control whose label contains ``label``."""
    cid = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f'[id="{cid}"]')


def _slider(page, label: str):
    return _control(page, label).get_by_role("slider")


def _plot_pixels(page) -> str:
    """The first uPlot canvas as a data URL (cheap, unlike a screenshot of the WebGL page)."""
    return page.evaluate("() => document.querySelector('.uplot canvas').toDataURL()")


_RANKED = (("pos_rmse", ".4f"), ("vel_rmse", ".3f"), ("max_abs_tau_m_cmd", ".1f"))  #: the ranking's figures, rounded


def _sim_time(page) -> float:
    text = page.get_by_text(re.compile(r"t = +[0-9.]+ s")).first.inner_text()
    return float(re.search(r"t = +([0-9.]+) s", text).group(1))


def test_controls_by_label_time_advances_and_plots_change(browser, lab_server: LabServer) -> None:
    """Switch the controller, move the stiffness slider; time and plotted data move on."""
    page, lab = _open(browser, lab_server)
    try:
        t0 = _sim_time(page)
        _wait(lambda: _sim_time(page) > t0 + 0.5)  # the status line in the page advances
        plot0 = lab.plots.position.data[0].copy()
        pixels0 = _plot_pixels(page)

        select = _control(page, "Controller")
        select.click()
        page.get_by_role("option", name="sp", exact=True).click()
        _wait(lambda: lab.session.controller_name == "sp")
        assert select.input_value() == "sp"
        assert lab.session.controller.name == "sp"

        k = _slider(page, "Joint stiffness K")
        assert k.get_attribute("aria-valuenow") == "362"
        k.focus()
        for _ in range(5):
            page.keyboard.press("ArrowRight")
        _wait(lambda: lab.session.controller.joint.K == 367.0)  # reached the running loop
        assert lab.session.joint.K == 367.0
        assert k.get_attribute("aria-valuenow") == "367"

        t1 = lab.session.t
        _wait(lambda: lab.session.t > t1 + 0.3)
        plot1 = lab.plots.position.data[0]
        assert plot1[-1] > plot0[-1]  # the window slid on
        _wait(lambda: _plot_pixels(page) != pixels0, timeout=5)  # and the browser redrew it
        assert not lab.failed and lab.session.stop_event is None
    finally:
        page.close()


def test_two_pages_are_isolated(browser, lab_server: LabServer) -> None:
    """A change in one tab reaches neither the other tab's session nor its controls."""
    page_a, lab_a = _open(browser, lab_server)
    page_b, lab_b = _open(browser, lab_server)
    try:
        assert lab_a.session is not lab_b.session
        k = _slider(page_a, "Joint stiffness K")
        k.focus()
        for _ in range(3):
            page_a.keyboard.press("ArrowRight")
        _wait(lambda: lab_a.session.joint.K == 365.0)
        _control(page_a, "Controller").click()
        page_a.get_by_role("option", name="motor-pd", exact=True).click()
        _wait(lambda: lab_a.session.controller_name == "motor-pd")
        t_b = _sim_time(page_b)
        _wait(lambda: _sim_time(page_b) > t_b + 0.3)  # B runs on: its page has frames sent after A's changes
        assert lab_b.session.joint.K == 362.0 and lab_b.session.controller_name == "mpc-fast"  # untouched
        assert _slider(page_b, "Joint stiffness K").get_attribute("aria-valuenow") == "362"
        assert _control(page_b, "Controller").input_value() == "mpc-fast"
    finally:
        page_a.close()
        page_b.close()


def test_out_of_range_value_from_a_client_is_refused(browser, lab_server: LabServer) -> None:
    """A raw client sends K = 1e9 and NaN: refused with a notification, the session runs on,
    and a browser tab open beside it is unaffected."""
    page, lab_page = _open(browser, lab_server)
    rc = RawClient(lab_server.port)
    try:
        _wait(lambda: len(lab_server.labs) >= 2)
        raw_lab = next(lb for lb in lab_server.labs.values() if lb is not lab_page)
        uuid = handle_id(raw_lab.panel.inputs["K"])
        rc.send_gui_value(uuid, 1e9)
        _wait(lambda: len(raw_lab.panel.refused) >= 1)
        rc.send_gui_value(uuid, float("nan"))
        _wait(lambda: len(raw_lab.panel.refused) >= 2)
        assert "'K'" in raw_lab.panel.refused[0] and "[10, 3000]" in raw_lab.panel.refused[0]
        assert raw_lab.session.joint.K == 362.0
        t = raw_lab.session.t
        _wait(lambda: raw_lab.session.t > t + 0.3)  # keeps running
        assert not raw_lab.failed and not lab_page.failed
        assert lab_page.session.joint.K == 362.0
        t_page = _sim_time(page)
        _wait(lambda: _sim_time(page) > t_page + 0.3)

        # the same through the page: type an out-of-range value into K's number box
        box = _control(page, "Joint stiffness K").locator("xpath=..").locator("input[inputmode]").first
        refused = len(lab_page.panel.refused)
        box.fill("99999")
        box.press("Enter")
        # the page clamps it to the box's range (K = 3000) or the server refuses it (a notice)
        _wait(lambda: lab_page.session.joint.K != 362.0 or len(lab_page.panel.refused) > refused, timeout=60.0)
        assert lab_page.session.joint.K <= 3000.0
    finally:
        rc.close()
        page.close()


def test_csv_export_and_json_parameters_round_trip(browser, lab_server: LabServer, tmp_path) -> None:
    """The page downloads the run as CSV (run's columns) and the parameters as JSON, and
    loading that JSON back restores them."""
    from fjmpc_lab.runs.trajectory import CSV_COLUMNS

    page, lab = _open(browser, lab_server)
    try:
        page.get_by_text("Data", exact=True).click()
        with page.expect_download(timeout=PAGE_MS) as dl:
            page.get_by_role("button", name="Export run as CSV").click()
        lines = open(dl.value.path()).read().splitlines()
        assert lines[0].split(",") == list(CSV_COLUMNS) and len(lines) > 100
        with page.expect_download(timeout=PAGE_MS) as dl:
            page.get_by_role("button", name="Save parameters (JSON)").click()
        saved = tmp_path / "params.json"
        saved.write_text(open(dl.value.path()).read())
        lab.session.set_value("K", 900.0)
        page.locator("input[type=file]").first.set_input_files(str(saved))
        _wait(lambda: lab.session.joint.K == 362.0)
        assert not lab.panel.refused
    finally:
        page.close()


def test_reloads_and_closed_pages_free_their_sessions(browser, lab_server: LabServer) -> None:
    """A reload and six pages closed (some before they finished loading) leave one session, no extra thread."""
    import threading

    page, lab = _open(browser, lab_server)
    others = set(lab_server.labs) - {lab.client.client_id}
    threads = threading.active_count()
    try:
        for i in range(6):  # each a tab opened and closed; every third closed before its lab was built
            p = browser.new_page(viewport={"width": 800, "height": 600})
            p.set_default_timeout(PAGE_MS)
            p.goto(lab_server.url, wait_until="commit" if i % 3 == 0 else "load")
            if i % 3:
                p.locator("label", has_text="Joint stiffness K").first.wait_for(timeout=PAGE_MS)
            p.close()
        page.reload(wait_until="load")
        page.locator("label", has_text="Joint stiffness K").first.wait_for(timeout=PAGE_MS)
        _wait(lambda: len(set(lab_server.labs) - others) == 1 and not lab_server.building(), timeout=30)
        (cid,) = set(lab_server.labs) - others
        assert cid != lab.client.client_id and lab.closed  # the first tab's lab was let go
        assert len(lab_server.scheduler.labs()) == len(lab_server.labs)
        assert threading.active_count() <= threads
    finally:
        page.close()
    _wait(lambda: set(lab_server.labs) == others and not lab_server.building(), timeout=30)


_TITLES = """() => [...document.querySelectorAll('.uplot .u-title')]
    .map(e => [e.textContent, e.getBoundingClientRect()])
    .filter(([, r]) => r.width > 0 && r.height > 0)
    .map(([t, r]) => [t, r.left, r.top, r.right, r.bottom])"""  #: the visible plot titles' boxes


def test_a_1280x720_projector_shows_every_plot_title(browser, lab_server: LabServer) -> None:
    """On each plots tab every plot title lies inside the 1280 × 720 window, none overlapping another."""
    page, _lab = _open(browser, lab_server, (1280, 720))
    try:
        seen = set()
        for tab in ("Tracking, torque", "Sensor τ", "Solve time, eigenvalues"):
            page.get_by_text(tab, exact=False).first.click()
            time.sleep(0.5)  # a person's look at the tab after the click: its layout has settled
            _wait(lambda: page.evaluate(_TITLES), timeout=60.0)  # (a loaded machine draws late)
            boxes = page.evaluate(_TITLES)
            for title, left, top, right, bottom in boxes:
                assert 0 <= left and right <= 1280 and 0 <= top and bottom <= 720, (title, top, bottom)
                seen.add(title)
            for i, a in enumerate(boxes):
                for b in boxes[i + 1 :]:
                    assert a[4] <= b[2] or b[4] <= a[2], (a[0], b[0])  # one above the other
        assert len(seen) == 8  # position, error, torque; τ, τ̇, τ_ext against q; solve time, eigenvalues
    finally:
        page.close()


def _number_box(page, label: str):
    return _control(page, label).locator("xpath=..").locator("input[inputmode]").first


def test_the_page_shows_the_coupling_move_with_K_and_both_verdicts(browser, lab_server: LabServer) -> None:
    """Typing K = 1000, then 3000, lowers the coupling the page shows; the Analysis tab says which
    question each verdict answers."""
    page, lab = _open(browser, lab_server)
    try:
        page.get_by_text("Solve time, eigenvalues", exact=False).first.click()
        shown = []
        for K in ("1000", "3000"):
            box = _number_box(page, "Joint stiffness K")
            box.fill(K)
            box.press("Enter")
            _wait(lambda K=K: lab.session.joint.K == float(K))
            _wait(lambda: lab._analysis_version == lab.session.version)
            text = page.get_by_text(re.compile(r"coupling [0-9.]+")).first
            _wait(lambda text=text: lab.eigen.text.content.split("coupling **")[1][:5] in text.inner_text())
            shown.append(float(re.search(r"coupling ([0-9.]+)", text.inner_text()).group(1)))
        assert shown[0] > shown[1] > 0.0
        page.get_by_role("tab", name="Analysis").click()
        page.get_by_text("Do the two time scales exist?", exact=False).first.wait_for(timeout=PAGE_MS)
        page.get_by_text("Does SP still track?", exact=False).first.wait_for(timeout=60_000)
    finally:
        page.close()


def test_the_safety_stop_notice_goes_with_reset(browser, lab_server: LabServer) -> None:
    """The page shows the safety-stop notice; clicking Reset removes it and the run goes on."""
    page, lab = _open(browser, lab_server)
    try:
        with lab.session.lock:
            lab.session.runner.x = (0.0, 40.0, 0.0, 0.0)  # |q̇| = 40 rad/s: outside the envelope
        notice = page.get_by_text("Change parameters and press Reset", exact=False).first
        notice.wait_for(timeout=PAGE_MS)
        page.get_by_role("button", name="Reset", exact=True).click()
        notice.wait_for(state="detached", timeout=PAGE_MS)
        _wait(lambda: lab.session.stop_event is None and lab.session.t > 0.2)
    finally:
        page.close()


def test_the_exported_chirp_turns_back_without_a_jump(browser, lab_server: LabServer) -> None:
    """The CSV the page downloads, across the chirp's turn at T = 20 s: q̇_d changes per row no
    faster than within the sweep (a restart dropped it by 3.77 rad/s)."""
    import numpy as np

    page, lab = _open(browser, lab_server)
    try:
        _control(page, "Reference q_d").click()
        page.get_by_role("option", name="chirp", exact=True).click()
        _wait(lambda: lab.session.reference_name == "chirp")
        lab.session.reset()
        lab.session.set_value("max_speed", True)  # to the turn quickly, then hold there
        _wait(lambda: lab.session.t >= 21.0, timeout=120.0, step=0.002)  # (polled often: pause soon after)
        lab.session.set_value("paused", True)
        page.get_by_text("Data", exact=True).click()
        with page.expect_download(timeout=PAGE_MS) as dl:
            page.get_by_role("button", name="Export run as CSV").click()
        data = np.genfromtxt(dl.value.path(), delimiter=",", names=True)
        t, dqd = data["t"], data["dq_d"]
        assert t[0] < 19.0 and t[-1] > 21.0
        jumps = np.abs(np.diff(dqd))
        turn = np.abs(t[1:] - 20.0) < 0.0015  # the rows at the turn
        assert turn.any() and jumps[turn].max() <= jumps[t[1:] < 20.0].max() * (1 + 1e-6)
    finally:
        page.close()


#: per visible uPlot: its title, and the dark-pixel runs of its canvas in the bands where the
#: y-axis values (rows, right edge near the plot area) and the x-axis values (columns) are drawn
_TICK_RUNS = """() => [...document.querySelectorAll('.uplot')]
  .filter(u => u.getBoundingClientRect().height > 0).map(u => {
    const c = u.querySelector('canvas'), over = u.querySelector('.u-over');
    const cr = c.getBoundingClientRect(), o = over.getBoundingClientRect(), k = c.width / cr.width;
    const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    const dark = (x, y) => {
      const i = 4 * (Math.round(y) * c.width + Math.round(x));
      return px[i + 3] > 100 && px[i] + px[i + 1] + px[i + 2] < 300;
    };
    const runs = (n, hit, gap) => {  // [first, last] of each group of hits, split by gaps > gap
      const out = [];
      let start = -1, last = -gap;
      for (let i = 0; i < n; i++) {
        if (!hit(i)) continue;
        if (i - last > gap) { if (start >= 0) out.push([start, last]); start = i; }
        last = i;
      }
      if (start >= 0) out.push([start, last]);
      return out;
    };
    const any = (lo, hi, f) => { for (let v = lo; v < hi; v++) if (f(v)) return true; return false; };
    const left = (o.left - cr.left) * k, bottom = (o.bottom - cr.top) * k;
    const yRuns = runs(c.height, y => any(left - 30 * k, left - 8 * k, x => dark(x, y)), 2 * k);
    const xEnd = Math.min(c.height, bottom + 21 * k);
    const xRuns = runs(c.width, x => x >= left && any(bottom + 5 * k, xEnd, y => dark(x, y)), 6 * k);
    return [u.querySelector('.u-title').textContent, c.height, k, yRuns, xRuns];
})"""


def test_every_plot_has_labelled_axes_with_no_tick_label_cut(browser, lab_server: LabServer) -> None:
    """On a 1280 × 720 page every live plot's canvas shows at least three y tick labels and three
    x tick labels, and no y label is cut at the canvas edge (each as tall as the others).
    uPlot draws its axes on the canvas, so this reads the canvas's pixels."""
    page, lab = _open(browser, lab_server, (1280, 720))
    try:
        _wait(lambda: lab.session.t > 3.0, timeout=60.0)  # a septic move in the window
        seen = {}
        for tab in ("Tracking, torque", "Sensor τ", "Solve time, eigenvalues"):
            page.get_by_text(tab, exact=False).first.click()
            time.sleep(1.0)  # a person's look at the tab after the click
            # the tab's canvases drawn with their ticks (a loaded machine draws late), then checked
            _wait(lambda: (runs := page.evaluate(_TICK_RUNS)) and all(len(r[4]) >= 3 for r in runs), timeout=60.0)
            for title, height, k, y_runs, x_runs in page.evaluate(_TICK_RUNS):
                labels = [(a, b) for a, b in y_runs if b - a >= 5 * k]  # text, not a 1-2 px line
                assert len(labels) >= 3, (title, y_runs)
                assert len(x_runs) >= 3, (title, x_runs)
                tall = [b - a for a, b in labels]
                assert labels[0][0] > 0 and labels[-1][1] < height - 1, (title, labels)  # inside the canvas
                assert max(tall) - min(tall) <= 3 * k, (title, labels)  # none cut short
                seen[title] = len(labels)
        assert len(seen) == 8, seen  # position, error, torque; τ, τ̇, τ_ext against q; solve time, eigenvalues
    finally:
        page.close()


def test_the_hardware_folder_switches_the_realism_and_the_sensor_tab_shows_it(browser, lab_server: LabServer) -> None:
    """Choosing "hardware" in the Hardware folder gives the loop the preset's plant and sensors,
    the folder's other inputs show the preset's values, and the Sensor τ tab plots τ as measured."""
    page, lab = _open(browser, lab_server)
    try:
        page.get_by_text("Hardware: the real joint", exact=False).first.click()
        _control(page, "Realism preset").click()
        page.get_by_role("option", name="hardware", exact=True).click()
        _wait(lambda: not lab.session.realism.ideal)
        assert lab.session.realism.tau_noise > 0.0 and lab.session.realism.K < lab.session.joint.K
        # the preset's stiffness error appears in its input (as % of the model's K)
        box = _number_box(page, "True K vs model")
        _wait(lambda: abs(float(box.input_value()) - lab.session.value("error.K")) < 0.05)
        page.get_by_text("Sensor τ", exact=False).first.click()
        titles = page.locator(".uplot .u-title").all_inner_texts()
        assert any("as measured" in t for t in titles)
    finally:
        page.close()


def test_compare_mode_runs_sp_beside_mpc_fast_on_one_clock(browser, lab_server: LabServer) -> None:
    """Ticking "Compare sp" runs SP beside MPC-fast on the chirp: one clock, a ranking whose
    figures equal a headless Lockstep of the same steps, SP's safety stop freezing its run
    alone; a second tab is untouched throughout."""
    from fjmpc_lab.runs.lockstep import Lockstep
    from fjmpc_lab.session.live_reference import LiveReference

    page, lab = _open(browser, lab_server)
    other, lab_b = _open(browser, lab_server)
    try:
        _control(page, "Reference q_d").click()
        page.get_by_role("option", name="chirp", exact=True).click()
        _wait(lambda: lab.session.reference_name == "chirp")
        page.get_by_text("Compare (lockstep)", exact=False).first.click()
        page.locator("label", has_text="Compare sp").first.click()
        _wait(lambda: lab.session.compare is not None and lab.session.compare.names == ("mpc-fast", "sp"))
        page.get_by_role("tab", name="Compare").click()
        page.get_by_text("Ranked by position RMSE", exact=False).first.wait_for(timeout=PAGE_MS)
        alone = Lockstep(("mpc-fast", "sp"), reference=LiveReference("chirp", lab.session.amplitude, 0.0), keep=False)
        alone.advance(20_000)
        stop_t = alone.metrics()["sp"]["safety_stop_t"]  # SP's stop, headless (19.40 s under the velocity rule)
        lab.session.set_value("max_speed", True)
        _wait(lambda: lab.session.t > stop_t + 0.5, timeout=120.0)
        page.get_by_text(f"stopped at {stop_t:.2f} s", exact=False).first.wait_for(timeout=PAGE_MS)
        t = lab.session.t
        _wait(lambda: lab.session.t > t + 0.5)  # the clock goes on: mpc-fast still runs
        assert lab.session.runner.stop is None
        lab.session.set_value("paused", True)
        steps = lab.session.clock()
        ls = Lockstep(("mpc-fast", "sp"), reference=LiveReference("chirp", lab.session.amplitude, 0.0), keep=False)
        ls.advance(steps)
        figures = [f"{m[k]:{f}}" for m in ls.metrics().values() for k, f in _RANKED]
        ranking = page.get_by_text("Ranked by position RMSE", exact=False).first.locator("xpath=../..")
        _wait(lambda: all(f in ranking.inner_text() for f in figures), timeout=60.0)  # the paused state's ranking
        text = ranking.inner_text()
        for name, m in ls.metrics().items():  # the figures the page shows, as it rounds them
            assert f"{m['pos_rmse']:.4f}" in text and f"{m['vel_rmse']:.3f}" in text, (name, m, text)
            assert f"{m['max_abs_tau_m_cmd']:.1f}" in text, (name, m, text)
        with page.expect_download(timeout=60_000) as report:  # the report, then its CSVs
            page.get_by_role("button", name="Lab report (HTML + CSVs)").click()
        html = open(report.value.path(), encoding="utf-8").read()
        assert '<pre id="command">' in html and "--controllers mpc-fast,sp" in html
        assert html.count("data:image/png;base64,") >= 3 and '<pre id="table">' in html
        assert lab_b.session.compare is None and lab_b.session.controller_name == "mpc-fast"
        assert lab_b.session.reference_name != "chirp" and lab_b.session.t > 1.0
    finally:
        page.close()
        other.close()


def _lessons(page) -> None:
    page.get_by_role("tab", name="Lessons").click()


def _choose(page, label: str, option: str) -> None:
    _control(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_a_student_sets_up_a_lesson_predicts_runs_and_reads_the_verdict(browser, lab_server: LabServer) -> None:
    """In the Lessons tab: the torque-limits lesson, Set up (SP on the chirp), the wrong choice,
    Run, Check: the page says it did not hold and names the choice the run shows."""
    page, lab = _open(browser, lab_server)
    try:
        _lessons(page)
        tab = lab.lessons
        title = next(t for t in tab._titles() if "Torque limits" in t)
        _choose(page, "Lesson", title)
        _wait(lambda: tab.current_lesson().id == "torque-limits")
        page.get_by_text("Predict:", exact=False).first.wait_for(timeout=PAGE_MS)
        page.get_by_role("button", name="Set up", exact=True).click()
        _wait(lambda: lab.session.controller_name == "sp" and lab.session.reference_name == "chirp")
        step = tab.current_step()
        wrong = next(o for o in tab.choice.options if not o.startswith(f"{step.prediction.answer}:"))
        _choose(page, "Your prediction", wrong)
        _wait(lambda: tab.choice.value == wrong)
        page.get_by_role("button", name="Run", exact=True).click()
        page.get_by_text("now Check", exact=False).first.wait_for(timeout=90_000)
        page.get_by_role("button", name="Check my prediction", exact=True).click()
        verdict = page.get_by_text("It did not", exact=False).first
        verdict.wait_for(timeout=PAGE_MS)
        assert f"the run shows {step.prediction.answer}" in verdict.locator("xpath=../..").inner_text()
        assert tab.progress[("torque-limits", step.number)].held is False
    finally:
        page.close()


def _enter_code(page, lab, code: str) -> None:
    """Type ``code`` into the Lecturer folder's box (it reaches the server) and press Enter code."""
    # (viser's text box: its label's "for" names no element; the input sits beside the label)
    box = page.locator("label", has_text="Lecturer code").first.locator("xpath=../../..").locator("input").first
    box.fill(code)
    _wait(lambda: lab.lessons.lecturer.code.value == code)
    page.get_by_role("button", name="Enter code", exact=True).click()


def test_a_lecturer_pushes_a_step_to_two_following_tabs_but_not_the_third(browser, lab_server: LabServer, lab) -> None:
    """A wrong code is refused and the next attempt is slowed; the right code gives the lecturer's
    controls; the pushed step reaches the two tabs that follow, set up, and not the third. The
    lecturer and one follower are pages; the other follower and the third are raw clients' tabs
    (each page renders its scene in software: two pages, not four)."""
    third = lab[1]
    before_raw = set(lab_server.labs)
    raw = RawClient(lab_server.port)
    _wait(lambda: set(lab_server.labs) - before_raw)
    (raw_id,) = set(lab_server.labs) - before_raw
    raw_follower = lab_server.labs[raw_id]
    pages = [_open(browser, lab_server) for _ in range(2)]
    (page, lab), (student_page, student) = pages
    try:
        for p, _ in pages:
            _lessons(p)
        student_page.locator("label", has_text="Follow lecturer").first.click()
        _wait(lambda: student.lessons.following)
        time.sleep(2.0)  # a person's pace: the raw tab follows a moment later
        raw.send_gui_value(handle_id(raw_follower.lessons.follow), True)
        _wait(lambda: raw_follower.lessons.following)
        before = (third.session.controller_name, third.session.reference_name, third.lessons.lesson.value)
        page.get_by_text("Lecturer", exact=True).first.click()  # the folder
        attempts = lab_server.classroom._attempts
        _enter_code(page, lab, "WRONG-CODE")
        page.get_by_text("wrong; next attempt in 2 s", exact=False).first.wait_for(timeout=PAGE_MS)
        _enter_code(page, lab, "WRONG-CODE-2")  # slowed: refused unchecked, or checked after the 2 s with a longer wait
        page.get_by_text(re.compile("tried again after the wait|next attempt in 4 s")).first.wait_for(timeout=PAGE_MS)
        attempts[lab.client.client_id].next_ok = time.monotonic() + 60.0  # (a wait the page cannot outlast)
        _enter_code(page, lab, lab_server.classroom.code)
        page.get_by_text("tried again after the wait", exact=False).first.wait_for(timeout=PAGE_MS)
        assert not lab_server.classroom.is_lecturer(lab.client.client_id)  # refused, though right
        attempts[lab.client.client_id].next_ok = 0.0  # the wait is over
        _enter_code(page, lab, lab_server.classroom.code.lower())
        page.get_by_text("You lead the class", exact=False).first.wait_for(timeout=PAGE_MS)
        page.get_by_text("2 follow", exact=False).first.wait_for(timeout=PAGE_MS)
        title = next(t for t in lab.lessons._titles() if "Torque limits" in t)
        _choose(page, "Lesson", title)
        _wait(lambda: lab.lessons.current_lesson().id == "torque-limits")
        page.get_by_role("button", name="Push this lesson step to followers", exact=True).click()
        page.get_by_text("pushed to 2 following tabs", exact=False).first.wait_for(timeout=PAGE_MS)
        for s in (student, raw_follower):
            _wait(lambda s=s: s.session.controller_name == "sp" and s.session.reference_name == "chirp")
            assert s.lessons.lesson.value == title
        student_page.get_by_text("The lecturer pushed this step", exact=False).first.wait_for(timeout=PAGE_MS)
        assert _control(student_page, "Lesson").input_value() == title
        assert (third.session.controller_name, third.session.reference_name, third.lessons.lesson.value) == before
    finally:
        for p, _ in pages:
            p.close()
        raw.close()
