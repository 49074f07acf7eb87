"""The eigenvalue separation of the running controller's loop, live: s-plane points and verdict.

The closed-loop eigenvalues of the linearised SP-controlled joint are drawn beside those
of the ideal slow and fast subsystems (``fjmpc_lab.analysis.eigen.sp_separation``); the
text gives the coupling (how far the closed loop is from the ideal separation, a measure
that moves smoothly with K, γ_rf and ω_n), ε, the verdict with its thresholds and the
analysis' warning when the two time scales are no longer separated. A controller that
declares its own analysis (``Controller.separation``: MPC-fast, MPC-slow) shows its own loop,
another user of the SP law the SP loop with its gains; the controllers without the SP law
(motor-PD, MPC-full) the SP controller's, with its gains, and say so. The plot's title and
the verdict name the loop shown (``loop_name``), so that they cannot be read against the
Analysis tab's verdict on the SP law.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import viser
import viser.uplot as U

from fjmpc_lab.app.infra.viser_adapter import push
from fjmpc_lab.app.views.plots import PADDING, compact_axes
from fjmpc_lab.engine.controllers import make_controller
from fjmpc_lab.engine.controllers.registry import SP_LAW_USERS
from fjmpc_lab.engine.params import Gains, JointParams

#: the controllers that run the SP law (each class's ``uses_sp_law``), read at each use
SP_USERS = SP_LAW_USERS


def eigen_series(sep: Any, true_plant: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """uPlot data (Re sorted, Im of closed loop / slow / fast / on the true plant, NaN
    elsewhere) of a Separation and the eigenvalues on the true plant (none if None)."""
    on_plant = np.asarray([] if true_plant is None else true_plant, dtype=complex)
    groups = [np.asarray(sep.closed_loop), np.asarray(sep.slow), np.asarray(sep.fast), on_plant]
    re = np.concatenate([g.real for g in groups])
    order = np.argsort(re, kind="stable")
    out = [re[order]]
    start = 0
    for g in groups:
        y = np.full(len(re), np.nan)
        y[start : start + len(g)] = g.imag
        out.append(y[order])
        start += len(g)
    return tuple(out)


def plane_scales(data: tuple[np.ndarray, ...]) -> dict[str, U.Scale]:
    """Fixed x (Re) and y (Im) ranges around the points: NaN gaps would spoil auto-ranging."""
    re = data[0]
    im = np.concatenate([d[np.isfinite(d)] for d in data[1:]])
    lo = float(min(re.min(), 0.0))
    x_lo, x_hi = 1.1 * lo - 1.0, max(0.05 * abs(lo), float(re.max()) * 1.1 + 1.0)
    y = max(1.0, 1.2 * float(np.abs(im).max()) if len(im) else 1.0)
    return {"x": U.Scale(time=False, auto=False, range=(x_lo, x_hi)), "y": U.Scale(auto=False, range=(-y, y))}


def _points(label: str, color: str, size: float) -> U.Series:
    return U.Series(label=label, stroke=color, width=0, points=U.Series_Points(show=True, size=size, fill=color))


def _rings(label: str, color: str, size: float) -> U.Series:
    """Open rings, drawn over the filled points: the true plant's eigenvalues sit on the model's."""
    ring = U.Series_Points(show=True, size=size, width=2.0, stroke=color, fill="rgba(0,0,0,0)")
    return U.Series(label=label, stroke=color, width=0, points=ring)


def loop_name(controller: str, own: bool, uses_sp: bool) -> str:
    """Whose loop the plot shows: the controller's own, or the SP law's (of another controller)."""
    if own or uses_sp:
        return controller
    return f"SP law (not {controller}'s)"


def title(loop: str) -> str:
    return f"Eigenvalues of {loop}'s loop vs ideal slow and fast [1/s]"


class EigenView:
    """s-plane plot and verdict text in the current GUI container of ``client``."""

    def __init__(self, client: viser.ClientHandle, height: int = 230) -> None:
        gui = client.gui
        empty = (np.array([-1.0, 0.0]),) + (np.full(2, np.nan),) * 4  # fixed axes until the first points
        self._title = title("the controller")
        self.plot = gui.add_uplot(
            padding=PADDING,
            data=empty,
            title=self._title,
            height=height,
            series=(
                U.Series(label="Re"),
                _points("closed loop", "#000", 9),
                _points("ideal slow", "#1f77b4", 12),
                _points("ideal fast", "#ff7f0e", 12),
                _rings("on the true plant", "#d62728", 16),
            ),
            scales=plane_scales(empty),
            axes=compact_axes("Re λ [1/s]", "Im λ [1/s]"),
        )
        self.text = gui.add_markdown("*eigenvalues appear here*")
        self.available = True

    @staticmethod
    def _on_plant(controller: str, joint: JointParams, gains: Gains, plant: JointParams) -> tuple[np.ndarray, str]:
        """Eigenvalues [1/s] of ``controller`` built on ``joint`` running on ``plant``, and a line on them."""
        from fjmpc_lab.analysis.eigen import discrete_closed_loop

        model, true = dataclasses.replace(joint, mgl=0.0), dataclasses.replace(plant, mgl=0.0)  # linear at rest
        z = np.linalg.eigvals(discrete_closed_loop(make_controller(controller, model, gains), true))
        s = np.log(z.astype(complex)) / joint.Ts
        worst = s[np.argmax(s.real)]
        state = "<span style='color:#c00'>**unstable**</span>" if worst.real > 0 else "stable"
        line = (
            f"<span style='color:#d62728'>○</span> on the true plant (K = {plant.K:g}, B = {plant.B:g}, "
            f"M = {plant.M:g}, d_θ = {plant.d_theta:g}), built on the model: {state}, rightmost "
            f"{worst.real:.2f} ± {abs(worst.imag):.2f}j 1/s (friction's Coulomb part, sensors and delay "
            "not in this linear picture)"
        )
        return s, line

    def update(
        self, controller: str, joint: JointParams, gains: Gains, sp_gains: Gains, plant: JointParams | None = None
    ) -> None:
        """Recompute for the current parameters (≈1-5 ms; called off the 1 kHz loop).

        A controller with its own analysis (MPC-fast, MPC-slow) shows its own loop (the controller
        linearised with its bounds inactive), the other SP-law users the SP loop with their gains, and a controller
        without the SP law the SP controller's loop with its gains; the text says which.
        With a true ``plant`` apart from the model ``joint`` (the Hardware folder), the
        eigenvalues of the controller built on the model, running on that plant, are added.
        """
        try:
            from fjmpc_lab.analysis import eigen
        except ImportError:
            if self.available:
                self.available = False
                self.text.content = "*eigen analysis not installed (fjmpc_lab.analysis.eigen)*"
            return
        try:
            own = eigen.declared_separation(controller)
            uses = controller in SP_USERS
            loop = loop_name(controller, own is not None, uses)
            if own is not None:
                sep = own(joint, gains)
                shown = f"the closed loop of **{controller}** (linearised, its bounds inactive)"
            elif uses:
                sep = eigen.sp_separation(joint, gains)
                shown = f"the SP loop (3) + (10) of **{controller}**, with its gains"
            else:
                sep = eigen.sp_separation(joint, sp_gains)
                shown = f"*{controller} does not use the SP law:* the SP controller's loop, with the SP gains"
        except Exception as exc:  # the analysis must never take the session down
            self.text.content = f"**eigen analysis failed:** {type(exc).__name__}: {exc}"
            return
        on_plant, plant_line = None, ""
        if plant is not None and plant != joint:
            try:
                on_plant, plant_line = self._on_plant(controller, joint, gains, plant)
            except Exception as exc:  # e.g. a controller that cannot be linearised
                plant_line = f"on the true plant: not computed ({type(exc).__name__}: {exc})"[:200]
        data = eigen_series(sep, on_plant)
        if title(loop) != self._title:
            self._title = title(loop)
            push(self.plot, data=data, scales=plane_scales(data), title=self._title)
        else:
            push(self.plot, data=data, scales=plane_scales(data))
        lines = [
            f"Shown: {shown}, beside its ideal slow and fast subsystems.",
            f"coupling **{sep.coupling:.3f}** (0 = the ideal separation; falls as K rises) · ε = {sep.epsilon:.3g}",
            f"verdict on **{loop}**: separation ratio {sep.ratio:.2f} (separated at ≥ {eigen.RATIO_MIN:g}, every ζ ≥ "
            f"{eigen.ZETA_MIN:g}) · " + ("**separated**" if sep.separated else "**NOT separated**"),
        ]
        if sep.warning:
            lines.append(f"<span style='color:#c00'>⚠ {sep.warning}</span>")  # ⚠ without U+FE0F: a text glyph
        if plant_line:
            lines.append(plant_line)
        self.text.content = "\n\n".join(lines)
