"""One browser tab's lab: its session, control panel, scene, plots and analysis.

``ClientLab.tick`` is called by the scheduler thread after the session's steps: it sends
UI frames at ``FRAME_HZ`` (36 Hz): scene poses every frame, plots on 2 of 3 (24 Hz),
the status line on 1 of 6,
(never per 1 ms step), raises the safety-stop notification, and hands parameter changes
to the analysis worker (eigenvalues, Analysis tab), throttled and off the loop.
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from typing import Any

import viser

from fjmpc_lab.app.eigen_view import EigenView
from fjmpc_lab.app.panels import ControlPanel
from fjmpc_lab.app.plots import LivePlots
from fjmpc_lab.app.scene import JointScene, pendulum_angle
from fjmpc_lab.app.session import COL, LabSession

FRAME_HZ = 36.0  # UI frames per second: scene poses every frame (margin above 30 Hz)
PLOT_SKIP = 3  # plots skip every 3rd frame: 24 Hz
STATUS_EVERY = 6  # status line every 6th frame: 5 Hz
ANALYSIS_HZ = 5.0  # at most this many eigen/analysis refreshes per second while sliders move

log = logging.getLogger("fjmpc_lab.app")


class ClientLab:
    """The lab of one client (browser tab).

    Parameters
    ----------
    client : viser.ClientHandle
        The tab; everything here lives in its own ``client.gui`` / ``client.scene``.
    analysis_pool : Executor
        Where eigenvalue and Analysis-tab refreshes run (not the loop thread).
    phase : float
        Offset of this lab's UI updates in [0, 1) of a period, to spread the work of many
        sessions over time.
    """

    def __init__(self, client: viser.ClientHandle, analysis_pool: concurrent.futures.Executor,
                 *, phase: float = 0.0) -> None:  # fmt: skip
        self.client = client
        self.session = LabSession()
        self.pool = analysis_pool
        self.phase = phase
        self.failed: str | None = None
        self.closed = False  # set on disconnect: no more frames for this tab
        self._stop_notified = False
        self._analysis_version = -1
        self._analysis_busy = threading.Lock()
        self._next: dict[str, float] = {}
        self._frame = 0
        self._shown_misses = 0
        self._rtf_mark = (time.perf_counter(), self.session.t)
        self.rtf = 0.0
        self.scene_pushes = 0
        gui = client.gui
        gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
        gui.set_panel_label("fjmpc-lab: flexible joint, MPC at two time scales")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab"):
            self.status = gui.add_markdown("starting…")
            self.panel = ControlPanel(client, self.session, on_change=self._changed)
        self.analysis: Any = None
        with tabs.add_tab("Analysis"):
            try:
                from fjmpc_lab.app.analysis_tab import AnalysisTab

                self.analysis = AnalysisTab(client)
            except Exception as exc:  # missing or broken: the lab runs without it
                log.warning("Analysis tab unavailable: %s", exc)
                gui.add_markdown(f"*Analysis tab unavailable: {type(exc).__name__}: {exc}*")
        self.plots_panel = gui.add_panel()
        with self.plots_panel.add_tab("Live plots"):
            self.plots = LivePlots(client)
            self.eigen = EigenView(client)
        self.plots_panel.dock_right()
        self.plots_panel.set_width(440)
        try:  # controls docked left, plots right, the joint in between
            gui.main_panel.dock_left()
            gui.main_panel.set_width(380)
        except Exception:  # older viser: the control panel floats
            pass
        self.scene = JointScene(client)

    # ---- called from callbacks -----------------------------------------------------------

    def _changed(self) -> None:
        """A parameter may have changed (``session.version`` tells the next tick)."""

    # ---- called by the scheduler thread --------------------------------------------------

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
        if s.stop_event is not None and not self._stop_notified:
            self._stop_notified = True
            stop = s.stop_event
            self.client.add_notification(
                "Safety stop", f"at t = {stop.t:.3f} s: {stop.reason}. Change parameters and press Reset.",
                color="orange", auto_close_seconds=None,
            )  # fmt: skip
        elif s.stop_event is None:
            self._stop_notified = False
        if self._due("frame", FRAME_HZ, now):
            f = self._frame = self._frame + 1
            plot = f % PLOT_SKIP != PLOT_SKIP - 1  # 2 of 3 frames: 24 Hz
            with self.client.atomic():  # one wake-up of the server's event loop per frame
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
        phi = pendulum_angle(row[COL["t"]], t_rel, phi0)
        self.scene.update(row[COL["q"]], row[COL["theta"]], row[COL["q_d"]], phi, X, row[COL["tau_m"]], tau_max)
        self.scene_pushes += 1

    def _update_status(self, now: float) -> None:
        s = self.session
        t0, sim0 = self._rtf_mark
        if now - t0 >= 1.0:
            rate = (s.t - sim0) / (now - t0)
            self.rtf = rate / s.speed if s.running and not s.max_speed else rate
            self._rtf_mark = (now, s.t)
        if self.failed:
            state = f"<span style='color:#c00'>**error:** {self.failed}</span>"
        elif s.stop_event is not None:
            state = f"<span style='color:#c60'>**safety stop** at {s.stop_event.t:.3f} s: {s.stop_event.reason}</span>"
        elif s.paused:
            state = "**paused**"
        else:
            state = "running " + ("flat out" if s.max_speed else f"at {s.speed:g}×")
        if s.deadline_misses != self._shown_misses:
            self._shown_misses = s.deadline_misses
            # (a text below the plot: changing a uPlot's title freezes its data in the browser)
            self.plots.misses.content = f"missed 1 ms deadlines: **{s.deadline_misses}** since reset"
        shown = "× real time" if s.max_speed else "of the set speed"
        self.status.content = (
            f"**t = {s.t:8.3f} s** · {s.controller_name} · {state}  \n"
            f"rate {self.rtf:.2f} {shown} · QP deadline misses: **{s.deadline_misses}** of {s.steps_total} steps"
        )

    def _refresh_analysis(self) -> None:
        if not self._analysis_busy.acquire(blocking=False):
            return  # one refresh at a time per lab; the next tick picks up newer values
        s = self.session
        with s.lock:
            version = s.version
            args = (s.controller_name, s.joint, s.gains, s.gains_by_controller["sp"])

        def job() -> None:
            if self.closed:
                self._analysis_busy.release()
                return
            try:
                self.eigen.update(*args)
                if self.analysis is not None:
                    self.analysis.update(args[1], args[2])
                self._analysis_version = version
            except Exception:
                log.exception("analysis refresh failed")
                self._analysis_version = version
            finally:
                self._analysis_busy.release()

        self.pool.submit(job)
