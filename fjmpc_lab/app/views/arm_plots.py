"""Live plots of one joint of the arm (the joint chosen under *Plot joint*), in a plots tab of its own.

Five time plots over the last ``plot_window`` seconds of the arm's log, decimated to
``POINTS`` points as the joint's: q_i against q_d,i; the tracking error q_d,i − q_i; the
motor torque split τ_m,slow, τ_m,fast with the total τ_m and the command; the joint torque
τ_i with the external torque τ_ext,i of a pendulum strike (J(q)ᵀn·F̄ on joint i); its rate
τ̇_i. The titles name no joint (a changed uPlot title freezes its data in the browser): the
line above the plots says which joint they show. Below them, the eigenvalues of the arm
linearised at its present configuration under the running controller, against the ideal
slow and fast subsystems (``analysis.arm_eigen``; ``eigen_text``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
import viser.uplot as U

from fjmpc_lab.app.infra.viser_adapter import push
from fjmpc_lab.app.views.plots import PADDING, POINTS, blank, compact_axes
from fjmpc_lab.session.arm_session import ArmSession, col

WINDOW_S = 5.0  # seconds of history shown [s]
_X = {"x": U.Scale(time=False, auto=True)}
_CURSOR = U.Cursor(
    sync=U.Cursor_Sync(key="fjmpc-arm-t", scales=("x", None)), drag=U.Cursor_Drag(x=False, y=False, setScale=False)
)


def _series(label: str, stroke: str, width: float = 1.5, dash: tuple[float, ...] | None = None) -> U.Series:
    s = U.Series(label=label, stroke=stroke, width=width)
    if dash:
        s["dash"] = dash
    return s


#: (attribute, title, unit, series labels and strokes after t)
PLOTS = (
    ("position", "Link position q vs desired q_d [rad]", "rad", (("q_d", "#2ca02c", (6, 4)), ("q", "#1f77b4", None))),
    ("error", "Tracking error q_d − q [mrad]", "mrad", (("q_d − q", "#d62728", None),)),
    (
        "torque",
        "Motor torque τ_m [N·m]: slow, fast, total, command",
        "N·m",
        (
            ("τ_m,slow", "#1f77b4", None),
            ("τ_m,fast", "#ff7f0e", None),
            ("τ_m", "#000", None),
            ("τ_m,cmd", "#9467bd", (3, 3)),
        ),
    ),
    (
        "tau",
        "Joint torque τ = K(θ − q) and external τ_ext [N·m]",
        "N·m",
        (("τ", "#000", None), ("τ_ext", "#d62728", None)),
    ),
    ("dtau", "Torque rate dτ/dt [N·m/s]", "N·m/s", (("dτ/dt", "#8c564b", None),)),
)


class ArmPlots:
    """The arm's per-joint plots, built in the current GUI container of ``client``."""

    def __init__(self, client: viser.ClientHandle, height: int = 130) -> None:
        gui = client.gui
        self.which = gui.add_markdown("**Joint –**")
        gui.add_markdown(
            "<small>Choose the joint under *Arm → Plot joint*; the eigenvalues are below the plots (again: "
            "*Eigenvalues where the arm is now*). The "
            "other plot tabs, the Analysis tab, compare mode, lessons, the lab report and the wall "
            "are the single joint's: **not on the arm yet**. *Arm → Release pendulum* strikes the last link, "
            "*Arm → Push at the tip* pushes it: their torque on this joint is τ_ext (red) beside τ.</small>"
        )
        t = _series("t [s]", "#000")
        self.plots: dict[str, Any] = {}
        self._blank: set[str] = set()
        for attr, title, unit, series in PLOTS:
            ss = (t, *(_series(lab, stroke, 2.0 if lab in ("τ_m", "τ") else 1.5, dash) for lab, stroke, dash in series))
            x_axis, y_axis = compact_axes("t [s]", unit)
            self.plots[attr] = gui.add_uplot(
                title=title,
                series=ss,
                axes=(x_axis, y_axis),
                padding=PADDING,
                height=height,
                cursor=_CURSOR,
                **blank(len(ss), WINDOW_S),
            )
            self._blank.add(attr)
        self.eigen = gui.add_markdown("*Eigenvalues of the linearised arm: computing…*")
        self.pushes = 0
        self._shown: tuple[int, str] = (0, "")  # (joint, its name) written in ``which``

    def update(self, arm: ArmSession) -> bool:
        """Send the newest window of the plotted joint; False if there is nothing to draw."""
        with arm.lock:
            hist, j = arm.history, arm.plot_joint
            n_win = min(len(hist), int(round(WINDOW_S / arm.Ts)))
            if n_win < 2:
                return False
            stride = max(1, n_win // POINTS)
            n_win -= n_win % stride
            rows, _solve = hist.window(n_win, stride, 0)
            name = arm.segments[j - 1].name
        if self._shown != (j, name):
            self._shown = (j, name)
            self.which.content = f"**Joint {j} ({name})** of {arm.name}"
        c = np.ascontiguousarray(rows.T, dtype=np.float32)
        t = c[0]

        def column(key: str) -> np.ndarray:
            return c[col(key, j)]

        q, qd = column("q"), column("q_d")
        data = {
            "position": (t, qd, q),
            "error": (t, 1e3 * (qd - q)),
            "torque": (t, column("tau_m_slow"), column("tau_m_fast"), column("tau_m"), column("tau_m_cmd")),
            "tau": (t, column("tau"), column("tau_ext")),
            "dtau": (t, column("dtau")),
        }
        for attr, d in data.items():
            plot = self.plots[attr]
            if attr in self._blank:  # its first data: the autoscaled axes back
                self._blank.discard(attr)
                push(plot, data=d, scales=dict(_X))
            else:
                push(plot, data=d)
        self.pushes += 1
        return True


def _roots(z: np.ndarray) -> str:
    """Eigenvalues [1/s] as text, one of each conjugate pair (the upper half-plane), by magnitude."""
    z = np.asarray(z)
    keep = sorted((v for v in z if v.imag >= -1e-9), key=abs)
    return ", ".join(f"{v.real:.1f}{v.imag:+.1f}j" if abs(v.imag) > 1e-9 else f"{v.real:.1f}" for v in keep)


def eigen_text(arm: Any, controller: str, gains: Any, q0: np.ndarray) -> str:
    """The separation of ``controller`` on ``arm`` linearised at ``q0`` [rad], as the tab's markdown."""
    from fjmpc_lab.analysis.arm_eigen import separation_of

    where = ", ".join(f"{v:.2f}" for v in q0)
    f = separation_of(controller)
    if f is None:
        return (
            f"**Eigenvalues at q = ({where}) rad**: {controller} has no two time scales of the SP law "
            "to compare (SP, MPC-fast and MPC-slow have)."
        )
    s = f(arm, gains, q0)
    verdict = "**separated**" if s.separated else f"<span style='color:#c60'>**{s.warning or 'not separated'}**</span>"
    return (
        f"**Eigenvalues at q = ({where}) rad** [1/s], {controller} on the arm linearised there: "
        f"closed loop slow {_roots(s.closed_loop_slow)}; fast {_roots(s.closed_loop_fast)}. "
        f"Ideal slow {_roots(s.slow)}; ideal fast {_roots(s.fast)}. "
        f"min|fast| / max|slow| = {s.ratio:.2f}: {verdict}."
    )
