"""Live uPlot charts of one session: a sliding window of the history, decimated.

Four time plots over the session's last ``plot_window`` seconds (5 s by default, up to the
30 s kept), ``POINTS`` points each: link position
q against q_d; tracking error q_d − q; the motor torque split into τ_m,slow and τ_m,fast
with the applied total τ_m, the command τ_m,cmd and ±τ_max (the paper's Fig. 7 bottom), or
the two components alone (``torque_view``); every time plot autoscales to its data, and the
±τ_max lines are drawn only once the torque comes near them (``LIMITS_FROM``: at a fixed
±100 N·m scale MPC-fast's ≈3 N·m lay flat on zero);
the QP solve time per step against the 1 ms deadline (bucket maxima, so no slow step is
hidden by decimation). A fifth plot, the s-plane of the running controller's loop, is drawn
by ``EigenView``.

uPlot, as viser ships it, draws nothing at all when one series of an autoscaled plot has no
finite value, and ranges flat data (the zeros a plot is built with) 0–100 on both axes: a
plot without data is therefore sent as ``blank`` (a fixed, labelled range), a series is never
all NaN (a compared run that stopped before the window is left out of the plot), and a series
may end in NaN (a stopped run's traces end at its stop).
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
import viser
import viser.uplot as U

from fjmpc_lab.app.infra.viser_adapter import push
from fjmpc_lab.session.lab_session import COL, LabSession

POINTS = 200  # points per series after decimation
IDLE_EVERY = 4  #: the stiffness plot without τ_ext in its window: sent at one update in this many
#: the ±τ_max lines are drawn once the window's peak |τ_m| or |τ_m,cmd| reaches this share of
#: τ_max, and taken away below ``LIMITS_HIDE`` (apart, so a peak near the threshold does not
#: rebuild the plot back and forth); below it the axis fits the torque alone
LIMITS_FROM, LIMITS_HIDE = 0.5, 0.4
LIMIT_COLOR = "#000"  #: ±τ_max: black dashed (red is SP's colour in every figure)

_X = {"x": U.Scale(time=False, auto=True)}
# one cursor across the time plots (the same t on each); no drag-to-zoom: a zoomed plot left
# the others' time axis and trailed them once the data moved on (the window is set instead)
_CURSOR = U.Cursor(
    sync=U.Cursor_Sync(key="fjmpc-t", scales=("x", None)), drag=U.Cursor_Drag(x=False, y=False, setScale=False)
)

#: the cursor of a plot whose x is not time: not synced with the time plots
_FREE_CURSOR = U.Cursor(drag=U.Cursor_Drag(x=False, y=False, setScale=False))

#: what to look at in each plot, in the order they appear (shown in a collapsible folder)
GUIDE = (
    (
        "Link position",
        "q follows q_d. A lag or overshoot here is the slow (link) time scale's response; "
        "ringing around q_d is the fast joint vibration that reached the link.",
    ),
    ("Tracking error", "q_d − q in mrad: the paper's RMSE figures (Table II) are the root mean square of this."),
    (
        "Motor torque",
        "The command split as in Fig. 7: τ_m,slow moves the link, τ_m,fast damps the spring's "
        "vibration. The axis fits the data; the dashed black ±τ_max lines appear once |τ_m| passes "
        "half of τ_max (SP on the chirp); 'components' in View shows the split alone.",
    ),
    (
        "QP solve time",
        "Each step's QP against the 1 ms period (log scale). Points above the red line are "
        "missed deadlines: at 1 kHz on hardware the command would be late.",
    ),
    (
        "Eigenvalues",
        "The running controller's closed loop (black; its name is in the plot's title) beside the "
        "ideal slow and fast subsystems: the two time scales exist while black sits near blue "
        "(slow) and orange (fast), far apart. Red rings: the same controller on the true plant.",
    ),
)


def _series(label: str, stroke: str, width: float = 1.5, dash: tuple[float, ...] | None = None) -> U.Series:
    s = U.Series(label=label, stroke=stroke, width=width)
    if dash:
        s["dash"] = dash
    return s


#: [top, right, bottom, left] px around a plot: 10 on top so the top tick label is never cut
#: (viser's default top padding is 0, which halved "0.4" on the chirp)
PADDING = (10, 24, 0, 0)
_TICKS = U.Axis_Ticks(size=4)  # short tick marks: uPlot's 10 px took a third of the x axis' height


def compact_axes(x_label: str, y_label: str, **y: Any) -> tuple[U.Axis, U.Axis]:
    """x and y axes that leave the plot area most of a short plot, with enough tick labels.

    The x axis takes 24 px for its values and 16 for its label, against uPlot's 50 + 30 (the
    plot area gains 40 px); y ticks are 16 px apart at least (uPlot's default 30 left only
    "0" labelled on a 140 px plot). ``y`` adds or overrides y-axis options (e.g. ``splits``).
    """
    x_axis = U.Axis(label=x_label, size=24, labelSize=16, gap=3, ticks=_TICKS)
    options: Any = {"space": 16} | y  # (checked by uPlot's own keys; mypy cannot see into the union)
    return x_axis, U.Axis(label=y_label, size=50, labelSize=20, gap=3, ticks=_TICKS, **options)


def _axes(y_label: str, **y: Any) -> tuple[U.Axis, U.Axis]:
    return compact_axes("t [s]", y_label, **y)


def _limit_series() -> tuple[U.Series, U.Series]:
    out = (_series("+τ_max", LIMIT_COLOR, 1.0, (8, 4)), _series("−τ_max", LIMIT_COLOR, 1.0, (8, 4)))
    for s in out:
        s["points"] = U.Series_Points(show=False)  # (a lone finite value draws nothing: ``limit_lines``)
    return out


def limit_lines(tau_max: float, n: int, wanted: bool, near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The +τ_max and −τ_max series of ``n`` points [N·m]: the lines if ``wanted``, else no line.

    "No line" is NaN but for one point, at the first, that takes the value of ``near`` (a torque
    series of the plot) there: uPlot draws nothing for a lone point, and the axis keeps fitting
    the torque (an all-NaN series empties the whole plot; rebuilding the plot without the two
    series, the other way, left it 74 px wide for seconds after each rebuild in Chromium)."""
    if wanted:
        lim = np.full(n, tau_max, dtype=np.float32)
        return lim, -lim
    hidden = np.full(n, np.nan, dtype=np.float32)
    finite = np.flatnonzero(np.isfinite(near))
    if len(finite):
        hidden[finite[0]] = near[finite[0]]
    return hidden, hidden.copy()


def limits_wanted(shown: bool, peak: float, tau_max: float) -> bool:
    """Whether the ±τ_max lines belong on a torque plot whose window peaks at ``peak`` [N·m]
    (``shown``: they are drawn now; the two thresholds keep a peak near one from toggling)."""
    return peak >= (LIMITS_HIDE if shown else LIMITS_FROM) * tau_max


def blank(n_series: int, window: float, y: U.Scale | None = None) -> dict[str, Any]:
    """Props of a plot without data: x over [0, ``window``] s and y fixed (``y``, else −1 to 1); no curve.

    (Zeros, what a plot is built with, are ranged 0–100 on both axes by uPlot, and an
    all-NaN series on an autoscaled axis leaves the plot empty, axes and all.)"""
    x = np.array([0.0, max(window, 1e-3)])
    nan = np.full(2, np.nan)
    y = U.Scale(auto=False, range=(-1.0, 1.0)) if y is None or y.get("auto", True) else y
    scales = {"x": U.Scale(time=False, auto=False, range=(0.0, float(x[1]))), "y": y}
    return {"data": (x,) + (nan,) * (n_series - 1), "scales": scales}


def _peak(*arrays: np.ndarray) -> float:
    finite = [np.abs(a[np.isfinite(a)]) for a in arrays]
    return max((float(f.max()) for f in finite if len(f)), default=0.0)


def _until_stop(t: np.ndarray, r: np.ndarray, col: int, dt: float) -> np.ndarray:
    """Column ``col`` of a compared run's rows ``r`` on the clock's times ``t``, NaN outside the
    run's own times (a stopped run's trace ends at its stop instead of holding its last value)."""
    y = np.interp(t, r[:, 0], r[:, col])
    y[(t > r[-1, 0] + 0.5 * dt) | (t < r[0, 0] - 0.5 * dt)] = np.nan
    return y.astype(np.float32)


def asked_stiffness(session: LabSession) -> float | None:
    """The link stiffness the running controller's law asks for, J·ω_n² [N·m/rad] (None: none)."""
    ctrl = session.controller
    J = type(ctrl).impedance_inertia(ctrl.joint, ctrl.gains)
    return None if J is None else round(J * ctrl.gains.omega_n**2, 6)


def ranking_table(rows: list[dict[str, Any]]) -> str:
    """The compared runs ranked by position RMSE so far, as a markdown table (paper's metrics)."""
    from matplotlib.colors import to_hex

    from fjmpc_lab.engine.controllers.registry import color

    def key(r: dict[str, Any]) -> float:
        v = r["pos_rmse"]
        return v if v == v else float("inf")

    lines = ["| run | pos RMSE | vel RMSE | peak τ_m,cmd | saturated | QP med / max |", "|---|---|---|---|---|---|"]
    for r in sorted(rows, key=key):
        name = f"<span style='color:{to_hex(color(r['controller']))}'>■</span>&nbsp;{r['controller']}"
        if r["safety_stop_reason"]:  # frozen there, while the others go on
            name += f"<br><span style='color:#c60'>**stopped at {r['safety_stop_t']:.2f} s**</span>"
        qp = (
            "–"
            if r["qp_solve_median_s"] != r["qp_solve_median_s"]
            else f"{r['qp_solve_median_s'] * 1e6:.1f} / {r['qp_solve_max_s'] * 1e6:.0f}"
        )
        lines.append(
            f"| {name} | {r['pos_rmse']:.4f} | {r['vel_rmse']:.3f} | {r['max_abs_tau_m_cmd']:.1f} | "
            f"{100 * r['saturated_fraction']:.1f} % | {qp} |"
        )
    lines.append(
        "\n<small>Ranked by position RMSE so far: [rad], [rad/s], [N·m], share of steps at ±τ_max, QP "
        "solve time [µs]; the paper's metrics (Table II).</small>"
    )
    return "\n".join(lines)


NO_COMPARE = "*Tick controllers under Compare (lockstep) to run them side by side.*"


class LivePlots:
    """The four time plots, built in the current GUI container of ``client``."""

    def __init__(
        self,
        client: viser.ClientHandle,
        timing_tab: Any = None,
        sensor_tab: Any = None,
        compare_tab: Any = None,
        tracking_tab: Any = None,
        height: int = 140,
    ) -> None:
        """The position, error and torque plots go into ``tracking_tab``, the solve-time plot
        into ``timing_tab``, the joint-torque sensor's two plots into ``sensor_tab``, the compare
        mode's ranking and plots into ``compare_tab`` (tab handles; the current container if
        None): on a 1280×720 projector a tab of three plots fits without scrolling.

        A plot whose curves change (the torque view, the compared runs) is built again with
        just those series, in its place: hiding a series by NaN data leaves uPlot's autoscaled
        axis with no range at all, and changing a built plot's series freezes its data."""
        gui = client.gui
        self._gui, self._height = gui, height
        self._tabs = {"tracking": tracking_tab, "compare": compare_tab, "sensor": sensor_tab}
        self._auto: dict[int, tuple[Any, dict[str, U.Scale]]] = {}  # id -> (blank plot, its scales for data)
        with gui.add_folder("What the plots show", expand_by_default=False):
            self.guide = gui.add_markdown("\n\n".join(f"**{title}.** {text}" for title, text in GUIDE))
        z = np.zeros(2)
        t = _series("t [s]", "#000")
        self.position = self._plot(
            title="Link position q vs desired q_d [rad]",
            series=(t, _series("q_d", "#2ca02c", dash=(6, 4)), _series("q", "#1f77b4")),
            axes=_axes("rad"),
        )
        self.error = self._plot(
            title="Tracking error q_d − q [mrad]", series=(t, _series("q_d − q", "#d62728")), axes=_axes("mrad")
        )
        self._t_series = t
        self._torque_view = "limits"
        self._limits_on = False  # ±τ_max drawn on the torque plot now (``limits_wanted``)
        self.torque = self._torque_plot("limits")
        with timing_tab if timing_tab is not None else contextlib.nullcontext():
            self._add_solve_plot(gui, t, z, height)
        with sensor_tab if sensor_tab is not None else contextlib.nullcontext():
            self._add_sensor_plots(gui, t, z, height)
        with compare_tab if compare_tab is not None else contextlib.nullcontext():
            self._add_compare_plots(gui, t, z, height)
        self.pushes = 0  # plot updates sent (for the benchmark's plot rate)
        self._lines: tuple = ((),)  # (n, τ_max, deadline) and the constant lines for them (``_const``)

    def _plot(
        self,
        scales: dict[str, U.Scale] = _X,
        order: float | None = None,
        data: tuple | None = None,
        cursor: U.Cursor = _CURSOR,
        **kw: Any,
    ) -> Any:
        """A time plot in the current container: with ``data`` and ``scales`` if given (a plot
        rebuilt for new curves: a change of scales just after it is built left the chart 0 px
        wide for seconds in Chromium), else ``blank`` until its first data (``_send``)."""
        if data is not None:
            return self._gui.add_uplot(
                padding=PADDING, height=self._height, cursor=cursor, order=order, data=data, scales=scales, **kw
            )
        empty = blank(len(kw["series"]), 5.0, scales.get("y"))
        plot = self._gui.add_uplot(padding=PADDING, height=self._height, cursor=cursor, order=order, **empty, **kw)
        self._auto[id(plot)] = (plot, scales)
        return plot

    def _send(self, plot: Any, data: tuple) -> None:
        """``data`` to ``plot``, with its autoscaled axes again if it was blank."""
        was_blank = self._auto.pop(id(plot), None)
        if was_blank is not None:
            push(plot, data=data, scales=was_blank[1])
        else:
            push(plot, data=data)

    def _blank(self, plot: Any, window: float) -> None:
        """Clear ``plot`` to its fixed empty axes over ``window`` [s] (once; again after new data)."""
        if plot is None or id(plot) in self._auto:
            return
        scales = dict(plot.scales) if plot.scales else dict(_X)
        self._auto[id(plot)] = (plot, scales)
        push(plot, **blank(len(plot.series), window, scales.get("y")))

    def _rebuilt(self, tab: str, old: Any, make: Any) -> Any:
        """``make()`` in the tab ``tab`` at the place of the plot ``old`` (None: at the end)."""
        order = None if old is None else old.order
        with self._tabs[tab] if self._tabs[tab] is not None else contextlib.nullcontext():
            new = make(order)
        if old is not None:
            self._auto.pop(id(old), None)
            old.remove()
        return new

    def _torque_plot(self, view: str, old: Any = None, data: tuple | None = None) -> Any:
        """The torque plot: τ_m,slow, τ_m,fast, τ_m, τ_m,cmd and ±τ_max (drawn when near,
        ``limit_lines``); or ('components') the split alone. Its axis fits the data it has."""
        series: tuple[U.Series, ...] = (self._t_series, _series("τ_m,slow", "#1f77b4"), _series("τ_m,fast", "#ff7f0e"))
        title = "Motor torque components τ_m,slow and τ_m,fast [N·m]"
        if view != "components":
            title = "Motor torque τ_m [N·m]: slow, fast, total, command, ±τ_max"
            series += (_series("τ_m", "#000", 2.0), _series("τ_m,cmd", "#9467bd", 1.0, (3, 3)))
            series += _limit_series()

        def make(order: float | None) -> Any:
            return self._plot(title=title, axes=_axes("N·m"), series=series, order=order, data=data)

        return self._rebuilt("tracking", old, make) if old is not None else make(None)

    def _add_solve_plot(self, gui: Any, t: U.Series, z: np.ndarray, height: int) -> None:
        # log axis to 100 ms (a slow solve stays on the chart), no tick label at its top edge (it was cut off)
        self.solve = self._plot(
            title="QP solve time per step [µs] vs the 1 ms deadline",
            scales={"x": U.Scale(time=False, auto=True), "y": U.Scale(distr=3, auto=False, range=(1.0, 1e5))},
            series=(t, _series("solve (max per point)", "#8c564b"), _series("deadline Ts", "#d62728", 1.0, (8, 4))),
            axes=_axes("µs", splits=(1.0, 10.0, 100.0, 1e3, 1e4)),
        )
        self.misses = gui.add_markdown("missed 1 ms deadlines: **0** since reset")

    def _add_sensor_plots(self, gui: Any, t: U.Series, z: np.ndarray, height: int) -> None:
        # what the controller measured beside the truth (the Hardware folder's sensor effects)
        self.tau = self._plot(
            title="Joint torque τ: true and as measured [N·m]",
            axes=_axes("N·m"),
            series=(t, _series("τ true", "#000", 2.0), _series("τ measured", "#ff7f0e", 1.0)),
        )
        # dτ/dt, not τ̇: the page's fonts have no τ with a combining dot (Chromium drew "ŧ")
        self.dtau = self._plot(
            title="Torque rate dτ/dt: true and as the controller had it [N·m/s]",
            axes=_axes("N·m/s"),
            series=(t, _series("dτ/dt true", "#000", 2.0), _series("dτ/dt measured", "#ff7f0e", 1.0)),
        )
        self._stiffness_line: float | None = None  # the K the stiffness plot draws now
        self._stiffness_skips = 0  # updates not sent since the last (no τ_ext: ``IDLE_EVERY``)
        self.stiffness = self._stiffness_plot(None)

    def _stiffness_plot(self, K: float | None, old: Any = None, data: tuple | None = None) -> Any:
        """τ_ext against q − q_d as points, with the line of the stiffness K the law asks for
        (None: a controller without one, no line). Built again when K changes."""
        points = _series("τ_ext", "#1f77b4", 0.0)
        points["points"] = {"show": True, "size": 4.0, "space": 0.0}
        series: tuple[U.Series, ...] = (_series("q − q_d [rad]", "#000"), points)
        title = "External torque τ_ext against q − q_d [N·m]: the stiffness the link shows"
        if K is not None:
            series += (_series(f"K asked = {K:.0f} N·m/rad", "#000", 1.0, (6, 4)),)
        else:
            title += " (this controller asks for none)"

        def make(order: float | None) -> Any:
            return self._plot(
                title=title, axes=compact_axes("q − q_d [rad]", "N·m"), series=series, order=order, data=data
            )

        return self._rebuilt("sensor", old, make) if old is not None else make(None)

    def _update_stiffness(self, K: float | None, dq: np.ndarray, ext: np.ndarray) -> None:
        """The window's (q − q_d, τ_ext) sorted by q − q_d (uPlot's x must ascend) with the origin
        among them (the K line runs through it: a link at rest under a push shows its slope).
        With no external torque in the window there is no stiffness to read: it is sent at one
        update in ``IDLE_EVERY`` (100 tabs' frames lost 11 % of their rate to it otherwise)."""
        if K == self._stiffness_line and not ext.any() and self._stiffness_skips < IDLE_EVERY - 1:
            self._stiffness_skips += 1
            return
        self._stiffness_skips = 0
        order = np.argsort(dq, kind="stable")
        at = int(np.searchsorted(dq[order], 0.0))
        x = np.insert(dq[order], at, 0.0).astype(np.float32)
        y = np.insert(ext[order], at, np.nan).astype(np.float32)
        data: tuple = (x, y) if K is None else (x, y, (K * x).astype(np.float32))
        if K != self._stiffness_line:
            self._stiffness_line = K
            self.stiffness = self._stiffness_plot(K, self.stiffness, data)
        else:
            self._send(self.stiffness, data)

    def _add_compare_plots(self, gui: Any, t: U.Series, z: np.ndarray, height: int) -> None:
        self.ranking = gui.add_markdown(NO_COMPARE)
        self.cmp_q = self.cmp_err = self.cmp_cmd = None  # built for the runs compared (``_show_runs``)
        self._compared: tuple[str, ...] = ()
        self._compared_view = "limits"
        self._compared_limits = False  # ±τ_max drawn on the compared commands now

    def _show_runs(self, names: tuple[str, ...], data: dict[str, tuple] | None = None) -> None:
        """Build the compare plots for the runs ``names``, each in its figures' colour (() removes
        them), with ±τ_max on the command plot (drawn when near); each with its ``data`` (by
        attribute name) if given."""
        from matplotlib.colors import to_hex

        from fjmpc_lab.engine.controllers.registry import color

        runs = tuple(_series(n, to_hex(color(n))) for n in names)
        t = self._t_series
        if self._torque_view == "components":  # each run's split, autoscaled: slow solid, fast dashed
            split = tuple(
                x
                for n in names
                for x in (_series(f"{n} slow", to_hex(color(n))), _series(f"{n} fast", to_hex(color(n)), 1.0, (3, 3)))
            )
            torque = ("Motor torque split of each run: τ_m,slow (solid), τ_m,fast (dashed) [N·m]", (t, *split))
        else:
            # short titles: one that wraps makes the panel scroll, narrowing every plot (Chromium
            # then narrowed this one to 74 px, its title a word per line, for seconds at a time)
            torque = ("Commanded torque τ_m,cmd of each run vs ±τ_max [N·m]", (t, *runs, *_limit_series()))
        specs = (
            (
                "cmp_q",
                "Link position q of each run, and q_d [rad]",
                "rad",
                (t, _series("q_d", "#2ca02c", 1.5, (6, 4)), *runs),
            ),
            ("cmp_err", "Tracking error q_d − q of each run [mrad]", "mrad", (t, *runs)),
            ("cmp_cmd", torque[0], "N·m", torque[1]),
        )
        for attr, title, unit, series in specs:
            old = getattr(self, attr)
            if not names:
                if old is not None:
                    self._auto.pop(id(old), None)
                    old.remove()
                setattr(self, attr, None)
                continue

            first = (data or {}).get(attr)

            def make(
                order: float | None, title: str = title, unit: str = unit, series: Any = series, first: Any = first
            ) -> Any:
                return self._plot(title=title, axes=_axes(unit), series=series, order=order, data=first)

            setattr(self, attr, self._rebuilt("compare", old, make))
        self._compared = names
        self._compared_view = self._torque_view

    def _update_compare(self, session: LabSession, n_win: int, stride: int, skip: int) -> None:
        """The compare plots and ranking from each run's ring (the same window as the others)."""
        cmp = session.compare
        if cmp is None:
            if self._compared:  # compare mode ended: the plots go
                self._show_runs(())
                self.ranking.content = NO_COMPARE
            return
        with session.lock:
            cols = {
                n: ring.window(min(n_win, len(ring) - skip), stride, 0, skip=skip)[0] if len(ring) > skip + 1 else None
                for n, ring in cmp.rings.items()
            }
            rows = cmp.rows()
            tau_max = session.joint.tau_max
        kept = [r for r in cols.values() if r is not None and len(r) >= 2]
        if not kept:
            return
        main = max(kept, key=lambda r: r[-1, 0])  # the clock's times: a run still going (a stopped one ends)
        t = main[:, 0].astype(np.float64)
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        # a run that stopped before this window has no point in it: left out (an all-NaN series
        # empties an autoscaled uPlot); the ranking still lists it, stopped
        runs = {n: r for n, r in cols.items() if r is not None and len(r) and r[-1, 0] >= t[0]}
        shown = tuple(n for n in cmp.names if n in runs)
        qs, errs, cmds, split = [], [], [], []
        for name in shown:
            r = runs[name]
            q = _until_stop(t, r, 1, dt)  # on the clock's times, ending at the run's stop
            split += [_until_stop(t, r, c, dt) for c in (4, 5)]
            qs.append(q)
            errs.append(1e3 * (main[:, 2].astype(np.float32) - q))
            cmds.append(_until_stop(t, r, 3, dt))
        limits = limits_wanted(self._compared_limits, _peak(*cmds), tau_max) and self._torque_view != "components"
        tt = t.astype(np.float32)
        self._compared_limits = limits
        lines = limit_lines(tau_max, len(t), limits, cmds[0] if cmds else np.zeros(len(t), np.float32))
        data = {
            "cmp_q": (tt, main[:, 2].astype(np.float32), *qs),
            "cmp_err": (tt, *errs),
            "cmp_cmd": (tt, *split) if self._torque_view == "components" else (tt, *cmds, *lines),
        }
        if (shown, self._torque_view) != (self._compared, self._compared_view):
            self._show_runs(shown, data)  # built with their data: nothing more to send
        else:
            for attr, d in data.items():
                self._send(getattr(self, attr), d)
        self.ranking.content = ranking_table(rows)

    def _const(self, n: int, tau_max: float, deadline_us: float) -> tuple[np.ndarray, ...]:
        """The +τ_max, −τ_max and deadline lines of ``n`` points, made again only when one changes."""
        key = (n, tau_max, deadline_us)
        if self._lines[0] != key:
            lines = (
                np.full(n, tau_max, dtype=np.float32),
                np.full(n, -tau_max, dtype=np.float32),
                np.full(n, deadline_us, dtype=np.float32),
            )
            self._lines = (key, *lines)
        return self._lines[1:]

    def update(self, session: LabSession) -> bool:
        """Send the newest window of ``session``'s history; False if there is nothing new."""
        with session.lock:
            hist = session.history
            Ts = session.joint.Ts
            tau_max = session.joint.tau_max
            skip = min(len(hist) - 2, int(round(session.plot_back / Ts)))  # scrolled back this far
            n_win = min(len(hist) - max(skip, 0), int(round(session.plot_window / Ts)))
            if n_win < 2:  # nothing to draw (a reset): empty axes, not the last run's traces
                for plot in (self.position, self.error, self.torque, self.solve, self.tau, self.dtau, self.stiffness):
                    self._blank(plot, session.plot_window)
                return False
            stride = max(1, n_win // POINTS)
            n_win -= n_win % stride
            rows, solve = hist.window(n_win, stride, COL["qp_solve_s"], skip=max(skip, 0))
            K_true = session.runner.plant.params.K
            K_asked = asked_stiffness(session)
        solve = solve.reshape(-1, stride).max(axis=1)
        # each series one contiguous float32 row (half the bytes of float64 on the wire, plenty
        # for a plot; a column of the rows would be copied once more to be sent)
        c = np.ascontiguousarray(rows.T, dtype=np.float32)
        t = c[COL["t"]]
        q, qd = c[COL["q"]], c[COL["q_d"]]
        lim, neg_lim, deadline = self._const(len(t), tau_max, Ts * 1e6)
        view_changed = session.torque_view != self._torque_view
        self._torque_view = session.torque_view
        tau_m, tau_cmd = c[COL["tau_m"]], c[COL["tau_m_cmd"]]
        self._limits_on = limits_wanted(self._limits_on, _peak(tau_m, tau_cmd), tau_max)
        split: tuple = (t, c[COL["tau_m_slow"]], c[COL["tau_m_fast"]])
        if self._torque_view == "components":
            torque = split
        else:
            lines = (lim, neg_lim) if self._limits_on else limit_lines(tau_max, len(t), False, tau_cmd)
            torque = (*split, tau_m, tau_cmd, *lines)
        if view_changed:  # the plot of this view, once per change, built with its data
            self.torque = self._torque_plot(self._torque_view, self.torque, torque)
        else:
            self._send(self.torque, torque)
        solve_us = (solve * 1e6).astype(np.float32)
        solve_us[solve_us <= 0.0] = np.nan  # controllers without a QP (fixed axis: NaN is safe there)
        self._send(self.position, (t, qd, q))
        self._send(self.error, (t, 1e3 * (qd - q)))
        self._send(self.solve, (t, solve_us, deadline))
        self._update_compare(session, n_win, stride, max(skip, 0))
        self._send(self.tau, (t, c[COL["tau"]], c[COL["tau_meas"]]))
        dtau = K_true * (c[COL["dtheta"]] - c[COL["dq"]])
        self._send(self.dtau, (t, dtau, c[COL["dtau_meas"]]))
        self._update_stiffness(K_asked, q - qd, c[COL["tau_ext"]])
        self.pushes += 1
        return True
