"""What a student reads: the displays follow the session (raw websocket clients on loopback)."""

from __future__ import annotations

import numpy as np
import pytest
from _util import wait

from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.server import LabServer

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")


_wait = wait


def test_the_torque_split_can_be_seen_at_its_own_scale(lab) -> None:  # noqa: ANN001
    """'components' rebuilds the torque plot, in its place, with τ_m,slow and τ_m,fast alone;
    'limits' brings the total and the command back."""
    rc, lab = lab
    _wait(lambda: lab.session.t > 1.2 and lab.plots.pushes > 3)  # into the septic's move: both components non-zero
    old = lab.plots.torque
    labels = [s["label"] for s in old.series[1:]]
    assert labels == ["τ_m,slow", "τ_m,fast", "τ_m", "τ_m,cmd", "+τ_max", "−τ_max"]
    order = old.order
    rc.send_gui_value(handle_id(lab.panel.inputs["torque_view"]), "components")
    _wait(lambda: lab.plots.torque is not old)
    pushes = lab.plots.pushes
    _wait(lambda: lab.plots.pushes > pushes + 2)
    new = lab.plots.torque
    assert new.order == order and old._impl.removed  # in its place; the old one gone (viser has no public flag)
    assert [s["label"] for s in new.series[1:]] == ["τ_m,slow", "τ_m,fast"]
    slow, fast = (np.asarray(d) for d in new.data[1:])
    assert np.all(np.isfinite(slow)) and np.all(np.isfinite(fast))
    assert np.max(np.abs(slow)) < 0.2 * lab.session.joint.tau_max  # the split is small next to the limits
    rc.send_gui_value(handle_id(lab.panel.inputs["torque_view"]), "limits")
    _wait(lambda: len(lab.plots.torque.series) == 7)


def test_the_limit_lines_come_and_go_with_two_thresholds() -> None:
    """±τ_max is drawn from half of τ_max on and taken away below 0.4 of it (no toggling near one)."""
    from fjmpc_lab.app.views.plots import LIMITS_FROM, LIMITS_HIDE, limits_wanted

    assert (LIMITS_FROM, LIMITS_HIDE) == (0.5, 0.4)
    assert not limits_wanted(False, 49.9, 100.0) and limits_wanted(False, 50.0, 100.0)
    assert limits_wanted(True, 45.0, 100.0) and limits_wanted(True, 40.0, 100.0)
    assert not limits_wanted(True, 39.9, 100.0)


def test_the_torque_axis_fits_the_torque_and_the_limits_come_when_it_nears_them(lab) -> None:  # noqa: ANN001
    """At the default ±100 N·m MPC-fast's few N·m have no ±τ_max lines beside them: the two
    series are NaN but for one point that takes τ_m,cmd's value there (uPlot draws nothing for
    a lone point, and its axis fits the torque: an all-NaN series would empty the plot); with
    τ_max set to 1.5 × the window's peak, the peak is past half of it and the lines come, at
    exactly ±τ_max, black dashed (not SP's red), without the plot being rebuilt."""
    from matplotlib.colors import to_hex

    from fjmpc_lab.engine.controllers.registry import color

    rc, lab = lab
    _wait(lambda: lab.session.t > 1.2 and lab.plots.pushes > 3)
    plot = lab.plots.torque
    assert "y" not in (plot.scales or {})  # autoscaled: no fixed y range
    data = [np.asarray(d) for d in plot.data]
    assert len(data) == 7
    for hidden in data[5:]:
        (k,) = np.flatnonzero(np.isfinite(hidden))
        assert hidden[k] == data[4][k]  # τ_m,cmd's own value: inside the axis' range
    peak = max(float(np.max(np.abs(d[np.isfinite(d)]))) for d in data[1:5])
    assert 0.5 < peak < 0.2 * lab.session.joint.tau_max
    tau_max = round(1.5 * peak, 3)
    lab.session.set_value("tau_max", tau_max)
    _wait(lambda: lab.session.joint.tau_max == tau_max)
    _wait(lambda: np.all(np.asarray(lab.plots.torque.data[5]) == np.float32(tau_max)))
    assert lab.plots.torque is plot  # the same plot: only its data changed
    series = lab.plots.torque.series
    assert [s["label"] for s in series[5:]] == ["+τ_max", "−τ_max"]
    assert {s["stroke"] for s in series[5:]} == {"#000"} and to_hex(color("sp")) != "#000000"
    data = [np.asarray(d) for d in lab.plots.torque.data]
    assert np.all(data[5] == np.float32(tau_max)) and np.all(data[6] == -np.float32(tau_max))


def test_a_plot_without_data_has_empty_fixed_axes_not_0_to_100(lab) -> None:  # noqa: ANN001
    """Reset while paused leaves the history empty: the plots are cleared to a fixed x range of
    the plot window and a fixed y range, no curve (uPlot ranged the zeros a plot was built
    with 0–100 on both axes); with data again, the axes autoscale to it."""
    from fjmpc_lab.app.views.plots import blank

    rc, lab = lab
    _wait(lambda: lab.plots.pushes > 2)
    lab.session.set_value("paused", True)
    lab.session.reset()
    plots = (lab.plots.position, lab.plots.error, lab.plots.torque, lab.plots.tau, lab.plots.dtau)
    _wait(lambda: all(np.all(np.isnan(np.asarray(p.data[1]))) for p in plots))
    for p in plots:
        scales = p.scales
        assert scales["x"]["range"] == (0.0, lab.session.plot_window) and scales["y"]["range"] == (-1.0, 1.0)
        assert all(np.all(np.isnan(np.asarray(d))) for d in p.data[1:])
    solve = lab.plots.solve.scales["y"]
    assert solve["distr"] == 3 and solve["range"] == (1.0, 1e5)  # a fixed axis keeps its own range
    lab.session.set_value("paused", False)
    _wait(lambda: "y" not in lab.plots.position.scales)
    assert np.all(np.isfinite(np.asarray(lab.plots.position.data[1])))
    empty = blank(3, 5.0)
    assert empty["scales"]["x"]["range"] == (0.0, 5.0) and len(empty["data"]) == 3


def test_a_stopped_runs_traces_end_at_its_stop() -> None:
    """A compared run's columns on the clock's times: its values where it ran (interpolated),
    NaN after its last step instead of its last values held."""
    from fjmpc_lab.app.views.plots import _until_stop

    t = np.arange(10) * 0.01
    r = np.column_stack([t[:6], np.arange(6.0), np.zeros(6), 270.0 * np.ones(6)])  # stopped after t = 0.05
    q = _until_stop(t, r, 1, 0.01)
    assert np.array_equal(q[:6], np.arange(6.0)) and np.all(np.isnan(q[6:]))
    assert np.all(np.isnan(_until_stop(t, r, 3, 0.01)[6:]))


def test_the_eigen_view_says_whose_loop_it_shows(lab) -> None:  # noqa: ANN001
    """MPC-fast's own linearised loop by default; for motor-PD, the SP loop, and it says so."""
    from fjmpc_lab.analysis.eigen import mpc_fast_separation
    from fjmpc_lab.engine.params import PRESETS, JointParams

    rc, lab = lab
    _wait(lambda: "closed loop of **mpc-fast**" in lab.eigen.text.content)
    sep = mpc_fast_separation(JointParams(), PRESETS["mpc-fast"])
    assert f"separation ratio {sep.ratio:.2f}" in lab.eigen.text.content
    assert f"coupling **{sep.coupling:.3f}**" in lab.eigen.text.content
    rc.send_gui_value(handle_id(lab.panel.inputs["controller"]), "motor-pd")
    _wait(lambda: "motor-pd does not use the SP law" in lab.eigen.text.content)


def test_the_eigen_plot_names_the_loop_it_shows_and_rings_the_true_plant(lab) -> None:  # noqa: ANN001
    """Its title and verdict name the controller (MPC-fast's own loop by default; for motor-PD,
    the SP law, not motor-PD's), so they cannot be read against the Analysis tab's verdict on
    the SP law; the true plant's eigenvalues are open rings larger than the model's points."""
    rc, lab = lab
    # the view sets the title, then the text, in one update on another thread: wait for both
    _wait(lambda: "mpc-fast's loop" in lab.eigen.plot.title and "verdict on **mpc-fast**" in lab.eigen.text.content)
    ring = lab.eigen.plot.series[4]["points"]
    dot = lab.eigen.plot.series[1]["points"]
    assert ring["fill"] == "rgba(0,0,0,0)" and ring["size"] > dot["size"] and ring["width"] >= 2
    rc.send_gui_value(handle_id(lab.panel.inputs["controller"]), "motor-pd")
    sp = "SP law (not motor-pd's)"
    _wait(lambda: f"{sp}'s loop" in lab.eigen.plot.title and f"verdict on **{sp}**" in lab.eigen.text.content)


def test_the_page_writes_no_glyph_its_fonts_lack(lab) -> None:  # noqa: ANN001
    """No input label or hint, plot title or series label carries a combining dot (τ̇ drew as
    "ŧ" in Debian's Chromium) or an emoji (✅ drew as an empty box): dτ/dt instead."""
    rc, lab = lab
    _wait(lambda: lab.plots.pushes > 1)
    texts = []
    for h in lab.panel.inputs.values():
        texts += [h.label, h.hint or ""]
    plots = (lab.plots.position, lab.plots.error, lab.plots.torque, lab.plots.solve, lab.plots.tau, lab.plots.dtau)
    for p in (*plots, lab.eigen.plot):
        texts += [p.title] + [s["label"] for s in p.series]
    bad = [t for t in texts if any(g in t for g in ("\u0307", "\u0308", "✅", "\ufe0f"))]
    assert not bad
    assert any("dτ/dt" in t for t in texts)  # the torque rate, written out


def test_a_preset_says_what_it_changed(lab) -> None:  # noqa: ANN001
    """Applying Table I after a change lists the change it undid."""
    rc, lab = lab
    rc.send_gui_value(handle_id(lab.panel.inputs["N_P"]), 80)
    _wait(lambda: lab.session.gains.N_P == 80)
    sent = []
    lab.client.add_notification = lambda title, body, **kw: sent.append((title, body))  # what the tab is told
    rc.send_gui_value(handle_id(lab.panel.apply_preset), True)
    _wait(lambda: bool(sent))
    assert lab.session.gains.N_P == 50
    assert sent[-1][0].startswith("Preset applied") and "N_P 80 → 50" in sent[-1][1]


def test_every_plot_has_a_sentence_on_what_to_look_at(lab) -> None:  # noqa: ANN001
    """The guide names each plot in the tab, in order, with what it shows."""
    from fjmpc_lab.app.views.plots import GUIDE

    _, lab = lab
    titles = [lab.plots.position, lab.plots.error, lab.plots.torque, lab.plots.solve, lab.eigen.plot]
    assert len(GUIDE) == len(titles)
    for (name, text), plot in zip(GUIDE, titles, strict=True):
        assert name.split()[0].lower() in plot.title.lower() and len(text) > 40
        assert f"**{name}.**" in lab.plots.guide.content


def test_the_plots_show_the_window_asked_for(lab) -> None:  # noqa: ANN001
    """plot_window = 20 s spreads the time plots over 20 s of the kept history; solve times up to 100 ms fit."""
    rc, lab = lab
    rc.send_gui_value(handle_id(lab.panel.inputs["plot_window"]), 20.0)
    rc.send_gui_value(handle_id(lab.panel.inputs["max_speed"]), True)  # fill the history quickly
    _wait(lambda: lab.session.t > 21.0, timeout=60.0)
    pushes = lab.plots.pushes
    _wait(lambda: lab.plots.pushes > pushes + 2)
    t = np.asarray(lab.plots.position.data[0])
    assert 19.0 < t[-1] - t[0] <= 20.0
    assert lab.plots.solve.scales["y"]["range"][1] >= 1e5  # a 10 ms solve stays on the chart


def test_the_feasibility_map_shows_one_structure_readably(lab) -> None:  # noqa: ANN001
    """One structure at a time, at a readable size; the dropdown and Re-measure pass the gate."""
    rc, lab = lab
    tab = lab.analysis
    _wait(lambda: "p99" in tab._feas_md.content, timeout=90.0)
    first = np.array(tab._feas_img.image)
    assert first.shape[1] >= 400 and first.shape[0] >= 300  # not three maps in 341 × 121 px
    other = [o for o in tab._structure.options if o != tab._structure.value][0]
    rc.send_gui_value(handle_id(tab._structure), other)
    _wait(lambda: tab._structure.value == other)
    _wait(lambda: tab._shown.get("feasibility", (None, None))[1] == other)
    assert not np.array_equal(first, np.array(tab._feas_img.image))
    rc.send_gui_value(handle_id(tab._remeasure), True)
    _wait(lambda: "Measuring" in tab._feas_md.content)  # the click reached the tab


def test_every_input_of_a_tab_is_bound_to_the_gate(lab, lab_server: LabServer) -> None:  # noqa: ANN001
    """An input the gate does not know would silently ignore the student: there is none."""
    _, lab = lab
    inputs = set(lab.client.gui._gui_input_handle_from_uuid)
    bound = set(lab_server.gate._inputs[lab.client.client_id]) | set(lab_server.gate._uploads[lab.client.client_id])
    assert inputs and inputs <= bound


def test_the_coupling_shown_moves_when_K_moves(lab) -> None:  # noqa: ANN001
    """K from 362 to 1000 to 3000 N·m/rad: the shown coupling falls each time (the ratio showed 1.00 throughout)."""
    import re

    rc, lab = lab
    rc.send_gui_value(handle_id(lab.panel.inputs["controller"]), "sp")
    _wait(lambda: "SP loop (3) + (10) of **sp**" in lab.eigen.text.content)
    shown = []
    for K in (362.0, 1000.0, 3000.0):
        rc.send_gui_value(handle_id(lab.panel.inputs["K"]), K)
        _wait(lambda K=K: lab.session.joint.K == K and lab._analysis_version == lab.session.version)
        assert lab.mailbox.wait_idle()
        shown.append(float(re.search(r"coupling \*\*([0-9.]+)\*\*", lab.eigen.text.content).group(1)))
    assert shown[0] > shown[1] > shown[2] > 0.0


def test_the_time_plots_share_one_cursor_and_do_not_unlink_by_zoom(lab) -> None:  # noqa: ANN001
    """All four time plots sync their cursor on t, and none zooms on drag (the window is a control)."""
    _, lab = lab
    plots = (lab.plots.position, lab.plots.error, lab.plots.torque, lab.plots.solve)
    cursors = [p.cursor for p in plots]
    assert {c["sync"]["key"] for c in cursors} == {"fjmpc-t"}
    assert all(c["drag"]["setScale"] is False for c in cursors)


def test_paused_plots_scroll_back_through_the_history(lab) -> None:  # noqa: ANN001
    """Paused, plot_back = 10 s moves the plots' window to end 10 s before now."""
    rc, lab = lab
    rc.send_gui_value(handle_id(lab.panel.inputs["max_speed"]), True)
    _wait(lambda: lab.session.t > 15.0, timeout=60.0)
    rc.send_gui_value(handle_id(lab.panel.pause), True)
    _wait(lambda: lab.session.paused)
    now = lab.session.t
    rc.send_gui_value(handle_id(lab.panel.inputs["plot_back"]), 10.0)
    _wait(lambda: lab.session.plot_back == 10.0)
    pushes = lab.plots.pushes
    _wait(lambda: lab.plots.pushes > pushes + 2)
    t = np.asarray(lab.plots.position.data[0])
    assert abs(t[-1] - (now - 10.0)) < 0.05 and t[-1] - t[0] > 4.0


def test_the_eigen_view_adds_the_controller_on_the_true_plant(lab) -> None:  # noqa: ANN001
    """With the plant's K 20 % below the model's, the eigen view adds the loop of the controller
    built on the model running on that plant: the eigenvalues of python-control's ZOH of the
    true plant under the controller's linearised feedback; none while plant = model."""
    import control

    from fjmpc_lab.analysis.eigen import controller_feedback
    from fjmpc_lab.engine.plant import continuous_model

    rc, lab = lab
    _wait(lambda: "closed loop of **mpc-fast**" in lab.eigen.text.content)
    assert lab.mailbox.wait_idle()
    assert np.all(np.isnan(np.asarray(lab.eigen.plot.data[4])))  # plant = model: nothing added
    rc.send_gui_value(handle_id(lab.panel.inputs["error.K"]), -20.0)
    _wait(lambda: "on the true plant (K = 289.6" in lab.eigen.text.content)
    data = [np.asarray(d) for d in lab.eigen.plot.data]
    shown = np.sort_complex(data[0][np.isfinite(data[4])] + 1j * data[4][np.isfinite(data[4])])
    plant = lab.session.runner.plant.params
    A, E = continuous_model(plant)
    sysd = control.c2d(control.ss(A, E[:, :1], np.eye(4), 0), plant.Ts, "zoh")
    F = controller_feedback(lab.session.controller, K=plant.K)
    z = np.linalg.eigvals(np.asarray(sysd.A) + np.asarray(sysd.B) @ F[None, :])
    expected = np.sort_complex(np.log(z.astype(complex)) / plant.Ts)
    assert np.allclose(shown, expected, rtol=1e-6, atol=1e-6)


def test_showing_the_compared_runs_in_their_boxes_does_not_restart_them(lab) -> None:  # noqa: ANN001
    """Compare mode set from code (a lesson, a loaded setup) ticks its boxes on the next panel
    refresh; that tick is no student's click: it neither restarts the runs nor brings compare
    back after it was ended (it did, in a race, when the queued click ran last)."""
    rc, lab = lab
    lab.session.set_compare(("sp",))
    runs = lab.session.compare
    lab.panel.refresh()
    assert lab.panel.compare_boxes["sp"].value and lab.panel.compare_boxes["mpc-fast"].value
    _after_queued_jobs(rc, lab, 4.0)
    assert lab.session.compare is runs
    lab.session.set_compare(())
    lab.panel.refresh()  # the boxes untick: no click either
    assert not lab.panel.compare_boxes["sp"].value
    _after_queued_jobs(rc, lab, 6.0)
    assert lab.session.compare is None


def _after_queued_jobs(rc, lab, plot_back: float) -> None:  # noqa: ANN001
    """Return once every job the tab had queued so far has run: viser calls a box's callback
    on its event loop, so a click queued by a tick from code reaches the tab's mailbox before a
    value this client sends after it; the mailbox runs jobs in order of arrival, so once that
    value applies (and the mailbox is idle) the queued click has run too."""
    rc.send_gui_value(handle_id(lab.panel.inputs["plot_back"]), plot_back)
    _wait(lambda: lab.session.plot_back == plot_back, timeout=60.0)
    assert lab.mailbox.wait_idle(60.0)


def test_the_compare_tab_overlays_the_runs_and_shows_each_split_on_demand(lab) -> None:  # noqa: ANN001
    """Compare mode builds the Compare tab's plots with one curve per run (registry colours), q_d
    and ±τ_max beside them (drawn once a command nears them); the components view
    swaps the command plot for each run's slow and fast parts; compare off removes them."""
    rc, lab = lab
    lab.session.set_compare(("sp",))
    _wait(lambda: lab.plots.cmp_q is not None and lab.plots.pushes > 3)
    labels = [s["label"] for s in lab.plots.cmp_cmd.series[1:]]
    assert labels == ["mpc-fast", "sp", "+τ_max", "−τ_max"]
    q_d, q_fast, q_sp = (np.asarray(d) for d in lab.plots.cmp_q.data[1:])
    assert np.all(np.isfinite(q_fast)) and np.all(np.isfinite(q_sp)) and len(q_d) == len(q_sp) > 1
    _wait(lambda: "| 0." in lab.plots.ranking.content and "sp" in lab.plots.ranking.content)
    rc.send_gui_value(handle_id(lab.panel.inputs["torque_view"]), "components")
    _wait(lambda: lab.plots.cmp_cmd is not None and "slow" in lab.plots.cmp_cmd.series[1]["label"])
    labels = [s["label"] for s in lab.plots.cmp_cmd.series[1:]]
    assert labels == ["mpc-fast slow", "mpc-fast fast", "sp slow", "sp fast"]
    lab.session.set_compare(())
    pushes = lab.plots.pushes
    try:
        _wait(lambda: lab.plots.cmp_q is None and "Tick controllers" in lab.plots.ranking.content)
    except AssertionError:  # (seen once in CI: say what the lab was doing)
        state = (
            f"closed={lab.closed} failed={lab.failed!r} t={lab.session.t:.3f} paused={lab.session.paused} "
            f"plot pushes {pushes} -> {lab.plots.pushes}, compared={lab.plots._compared}, "
            f"session compare={lab.session.compare is not None}"
        )
        raise AssertionError("compare plots kept: " + state) from None


def test_limit_lines_far_from_the_torque_draw_nothing_and_keep_the_axis() -> None:
    """``limit_lines``: ±τ_max at every point when wanted; else NaN but one point, the first
    finite value of the torque beside them (never all NaN: that empties a uPlot)."""
    from fjmpc_lab.app.views.plots import limit_lines

    near = np.array([np.nan, 2.5, -1.0], dtype=np.float32)
    up, down = limit_lines(100.0, 3, True, near)
    assert np.all(up == 100.0) and np.all(down == -100.0)
    up, down = limit_lines(100.0, 3, False, near)
    for line in (up, down):
        assert np.isnan(line[0]) and line[1] == 2.5 and np.isnan(line[2])
