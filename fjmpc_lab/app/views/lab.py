"""One browser tab's lab: its session, control panel, scene, plots and analysis.

``ClientLab.tick`` is called by the scheduler (on viser's event loop) after the session's
steps: it sends UI frames at ``FRAME_HZ`` (36 Hz): scene poses every frame, plots on 2 of 3
(24 Hz), the status line on 1 of 6 (never per 1 ms step), raises the safety-stop
notification, and hands parameter changes to the tab's work queue (eigenvalues, Analysis
tab), throttled and off the loop.

Building a lab takes a while (hundreds of GUI elements); ``cancelled`` is polled between
its parts so a tab closed meanwhile stops the build (``BuildCancelled``) and leaves
nothing behind.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import viser

from fjmpc_lab.app.infra.classroom import Classroom
from fjmpc_lab.app.infra.maps import AnalysisMaps
from fjmpc_lab.app.infra.viser_adapter import congested, frame
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.app.views.analysis_tab import AnalysisTab
from fjmpc_lab.app.views.arm_panel import ArmPanel
from fjmpc_lab.app.views.eigen_view import EigenView
from fjmpc_lab.app.views.lessons_tab import LessonsTab
from fjmpc_lab.app.views.panels import ControlPanel
from fjmpc_lab.app.views.plots import LivePlots
from fjmpc_lab.app.views.scene import JointScene, pendulum_angle
from fjmpc_lab.engine.controllers import SingularPerturbation
from fjmpc_lab.session.lab_session import COL, LabSession

FRAME_HZ = 36.0  # UI frames per second: scene poses every frame (margin above 30 Hz)
PLOT_SKIP = 3  # plots skip every 3rd frame: 24 Hz
STATUS_EVERY = 6  # status line every 6th frame: 5 Hz
ANALYSIS_HZ = 5.0  # at most this many eigen/analysis refreshes per second while sliders move

log = logging.getLogger("fjmpc_lab.app")


class BuildCancelled(Exception):
    """The tab closed while its lab was being built."""


class ClientLab:
    """The lab of one client (browser tab).

    Args:
        client: the tab; everything here lives in its own ``client.gui`` / ``client.scene``.
        maps: the server's analysis maps (cache and worker processes).
        mailbox: the tab's work queue (parameter changes, buttons, analysis refreshes).
        phase: offset of this lab's UI updates in [0, 1) of a period, to spread the work
            of many sessions over time.
        cancelled: polled during the build; True aborts it with ``BuildCancelled``.
        classroom: the server's class (lecturer code, followers); the server adds the lab
            to it once built.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        *,
        maps: AnalysisMaps,
        mailbox: Mailbox,
        phase: float = 0.0,
        cancelled: Callable[[], bool] = lambda: False,
        classroom: Classroom | None = None,
    ) -> None:
        def checkpoint() -> None:
            if cancelled():
                raise BuildCancelled

        checkpoint()
        self.client = client
        self.session = LabSession()
        self.mailbox = mailbox
        self.phase = phase
        self.failed: str | None = None
        self.closed = False  # set on disconnect: no more frames for this tab
        self._stop_notice: Any = None  # the open safety-stop notification, removed on Reset
        self._analysis_version = -1
        self._next: dict[str, float] = {}
        self._frame = 0
        self._shown_misses = 0
        self._rtf_mark = (time.perf_counter(), self.session.t, self.session.runner)
        self.rtf: float | None = None  # simulated s per wall s over the last second; None right after a reset
        self.scene_pushes = 0
        self.frames_dropped = 0  #: frames skipped: the tab's socket was behind (viser_adapter.congested)
        gui = client.gui
        gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
        gui.set_panel_label("fjmpc-lab: flexible joint, MPC at two time scales")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab"):
            self.status = gui.add_markdown("starting…")
            self.arm = ArmPanel(client, self.session, mailbox)  # the Robot choice
            self.panel = ControlPanel(client, self.session, mailbox, on_change=self._changed)
        checkpoint()
        with tabs.add_tab("Analysis"):
            self.analysis = AnalysisTab(client, maps, request=self._request_analysis_tab, session=self.session)
        checkpoint()
        with tabs.add_tab("Lessons"):
            self.lessons = LessonsTab(
                client,
                self.session,
                mailbox,
                on_change=self.panel.refresh,
                refuse=self.panel.refuse,
                classroom=classroom,
            )
            self.panel.report_files = self.lessons.report_files  # the progress goes with the lab report
        checkpoint()
        self.plots_panel = gui.add_panel()
        tracking = self.plots_panel.add_tab("Tracking, torque")
        sensor = self.plots_panel.add_tab("Sensor τ")
        timing = self.plots_panel.add_tab("Solve time, eigenvalues")
        compare = self.plots_panel.add_tab("Compare")
        with tracking:
            self.plots = LivePlots(
                client, timing_tab=timing, sensor_tab=sensor, compare_tab=compare, tracking_tab=tracking
            )
        with timing:
            self.eigen = EigenView(client)
        self.plots_panel.dock_right()
        self.plots_panel.set_width(440)
        try:  # controls docked left, plots right, the joint in between
            gui.main_panel.dock_left()
            gui.main_panel.set_width(380)
        except Exception:  # older viser: the control panel floats
            pass
        checkpoint()
        self.scene = JointScene(client)
        self.arm.attach(self.panel, self.scene, self.plots_panel)
        # the status line comes with the controls, not a frame later: it says what runs
        self._update_status(time.perf_counter())

    def _request_analysis_tab(self) -> None:
        self.mailbox.put("analysis-tab", self.analysis.refresh)

    def close(self) -> None:
        """The tab is gone: no more frames, no queued work, no map waiters."""
        self.closed = True
        self.mailbox.close()
        self.analysis.close()
        self.arm.close()

    # ---- called from callbacks -----------------------------------------------------------

    def _changed(self) -> None:
        """A parameter may have changed (``session.version`` tells the next tick)."""

    # ---- called by the scheduler's tick -----------------------------------------------------

    def _due(self, key: str, hz: float, now: float) -> bool:
        """True once per period of ``hz``, on this lab's phase (missed slots are dropped)."""
        nxt = self._next.get(key)
        period = 1.0 / hz
        if nxt is None:
            self._next[key] = now + self.phase * period
            return False
        if now < nxt:
            return False
        nxt += period
        self._next[key] = nxt if nxt > now else now + period
        return True

    def tick(self, now: float) -> None:
        """Send what is due: plots, scene, status, analysis refresh, stop notification."""
        s = self.session
        if self.closed:
            return
        if s.stop_event is not None and self._stop_notice is None:
            stop = s.stop_event
            self._stop_notice = self.client.add_notification(
                "Safety stop",
                f"at t = {stop.t:.3f} s: {stop.reason}. Change parameters and press Reset.",
                color="orange",
                auto_close_seconds=None,
            )
        elif s.stop_event is None and self._stop_notice is not None:  # Reset: the notice goes with the stop
            self._stop_notice.remove()
            self._stop_notice = None
        due = self._due("frame", FRAME_HZ, now)
        if due and congested(self.client):
            self.frames_dropped += 1  # a slow tab's socket is behind: the next frame replaces this one
        elif due:
            f = self._frame = self._frame + 1
            plot = f % PLOT_SKIP != PLOT_SKIP - 1  # 2 of 3 frames: 24 Hz
            with frame(self.client):  # one window of messages, one wake-up of the sender
                if self.arm.active():  # the Robot is an arm: its scene and plots, the joint's wait
                    if self._due("arm-eigen", 1.0, now):
                        self.arm.request_eigen()
                    self.arm.update_scene()
                    if plot:
                        self.arm.update_plots()
                    if f % STATUS_EVERY == 0:
                        self.status.content = self.arm.status()
                    return
                self._update_scene()
                if plot:
                    self.plots.update(s)
                if f % STATUS_EVERY == 0:
                    self._update_status(now)
        if s.version != self._analysis_version and self._due("analysis", ANALYSIS_HZ, now):
            self._refresh_analysis()

    def _update_scene(self) -> None:
        s = self.session
        with s.lock:
            row = s.history.newest()
            if row is None:
                return
            row = row.copy()
            t_rel, phi0, X = s.pendulum_release_t, s.release_angle, s.exaggeration
            tau_max = s.joint.tau_max
            wall = s.q_wall if s.wall_on else None
            cmp = s.compare
            ghosts = (
                {}
                if cmp is None
                else {n: float(r[1]) for n, ring in cmp.rings.items() if (r := ring.newest()) is not None}
            )
        phi = pendulum_angle(row[COL["t"]], t_rel, phi0)
        self.scene.update(row[COL["q"]], row[COL["theta"]], row[COL["q_d"]], phi, X, row[COL["tau_m"]], tau_max)
        self.scene.update_compare(ghosts, row[COL["q"]])
        self.scene.set_wall(wall)
        self.scene_pushes += 1

    def _update_status(self, now: float) -> None:
        s = self.session
        t0, sim0, runner = self._rtf_mark
        if runner is not s.runner or s.t < sim0 or not s.running:  # reset, or nothing to measure
            self._rtf_mark, self.rtf = (now, s.t, s.runner), None
        elif now - t0 >= 1.0:
            self.rtf = (s.t - sim0) / (now - t0)
            self._rtf_mark = (now, s.t, s.runner)
        if self.failed:
            state = f"<span style='color:#c00'>**error:** {self.failed}</span>"
        elif s.stop_event is not None:
            state = f"<span style='color:#c60'>**safety stop** at {s.stop_event.t:.3f} s: {s.stop_event.reason}</span>"
        elif s.paused:
            state = "**paused**"
        else:
            state = "running " + ("flat out" if s.flat_out else f"at {s.speed:g}×")
            if s.held_back and not s.flat_out and self.rtf is not None and self.rtf < 0.95 * s.speed:
                state += (
                    " · <span style='color:#c60'>**falling behind**: this setup's steps cost more than its "
                    "share of the server (a slower solver or longer horizons)</span>"
                )
        if s.deadline_misses != self._shown_misses:
            self._shown_misses = s.deadline_misses
            # (a text below the plot: changing a uPlot's title freezes its data in the browser)
            self.plots.misses.content = f"missed 1 ms deadlines: **{s.deadline_misses}** since reset"
        rate = "–" if self.rtf is None else f"{self.rtf:.2f}× real time"
        self.status.content = (
            f"**t = {s.t:8.3f} s** · {s.controller_name} · {state}  \n"
            f"simulating at {rate} · QP deadline misses: **{s.deadline_misses}** of {s.steps_total} steps since reset"
        )

    def _refresh_analysis(self) -> None:
        s = self.session
        with s.lock:
            version = s.version
            args = (s.controller_name, s.joint, s.gains, s.gains_by_controller[SingularPerturbation.name])
            plant = s.runner.plant.params

        def job() -> None:
            if self.closed:
                return
            self._analysis_version = version  # set first: a failing refresh is not retried every tick
            self.eigen.update(*args, plant=plant)
            self.analysis.update(args[1], args[2])

        self.mailbox.put("analysis", job)
