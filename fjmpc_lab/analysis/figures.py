"""Matplotlib drawings of the reproduced results (Agg backend, no display needed).

Each ``plot_*`` takes computed results and returns a Figure; ``reproduce`` saves them.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from fjmpc_lab.analysis.feasibility import FeasibilityMap  # noqa: E402
from fjmpc_lab.analysis.validity import ValidityMap  # noqa: E402
from fjmpc_lab.engine.controllers import MPCFast  # noqa: E402
from fjmpc_lab.engine.controllers.registry import color  # noqa: E402
from fjmpc_lab.runs.trajectory import Trajectory  # noqa: E402

W_COLORS = ("tab:green", "tab:blue", "tab:red", "tab:purple", "tab:brown")


def _limits(ax: plt.Axes, tau_max: float) -> None:
    for s in (-1, 1):
        ax.axhline(s * tau_max, color="k", lw=0.8, ls=":")


def plot_table2(rows: list[dict]) -> Figure:
    """Bars of position and velocity RMSE: ours (chirp, simulated) beside the paper's hardware."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    names = [r["controller"] for r in rows]
    x = np.arange(len(names))
    for ax, key, unit in ((axes[0], "pos", "rad"), (axes[1], "vel", "rad/s")):
        ours = [r[f"{key}_rmse"] for r in rows]
        paper = [r[f"paper_{key}_rmse"] for r in rows]
        ax.bar(x - 0.2, ours, 0.4, label="simulation (ours)", color=[color(n) for n in names])
        ax.bar(x + 0.2, paper, 0.4, label="paper (hardware)", color="none", edgecolor="k", hatch="//")
        for i, r in enumerate(rows):
            if r["stop"] != "-":
                ax.annotate("stop", (x[i] - 0.2, ours[i]), ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, names)
        ax.set_ylabel(f"{key}. RMSE [{unit}]")
        ax.legend(fontsize=8)
    fig.suptitle("Table II: chirp 0 → 4 Hz, 20 s")
    return fig


def plot_fig4(fm: FeasibilityMap) -> Figure:
    """Per structure: p99 QP time of the default solver, and each solver's feasible border;
    below, where a solver counts them (qpOASES), its most working-set iterations per QP: a
    measure of the model-size effect that the load of a shared machine does not move."""
    n = len(fm.structures)
    counted = [
        v
        for v in range(len(fm.solvers))
        if fm.iterations_max is not None and np.any(np.isfinite(fm.iterations_max[:, v]))
    ]
    rows = 2 if counted else 1
    fig, axes = plt.subplots(rows, n, figsize=(4.6 * n, 4.2 * rows), constrained_layout=True, squeeze=False)
    ok = fm.feasible()
    d = fm.solvers.index("daqp") if "daqp" in fm.solvers else 0
    xs, ys = np.arange(len(fm.N_C)), np.arange(len(fm.N_P))
    for s, ax in enumerate(axes[0]):
        img = np.log10(fm.p99[s, d] * 1e6)
        im = ax.imshow(img, origin="lower", cmap="viridis", aspect="auto", vmin=0.5, vmax=4.0)
        for a in ys:
            for b in xs:
                v = fm.p99[s, d, a, b]
                if np.isfinite(v):
                    ax.text(b, a, f"{v * 1e6:.0f}", ha="center", va="center", fontsize=6, color="w")
        nv = len(fm.solvers)
        for v, solver in enumerate(fm.solvers):
            # border: largest feasible N_C index per N_P (step line between cells), offset per solver
            top = np.array([np.max(np.flatnonzero(ok[s, v, a]), initial=-1) for a in ys], float)
            off = (v - (nv - 1) / 2) * 0.07
            label = solver.replace("qpsolvers:", "qps:") + ("" if np.any(top >= 0) else " (never)")
            ax.step(top + 0.5 + off, ys + off, where="mid", color=plt.cm.tab10(v), lw=1.4, label=label)
        if 50 in fm.N_P and 5 in fm.N_C:
            ax.plot(fm.N_C.index(5), fm.N_P.index(50), "x", color="m", ms=10, mew=2, label="paper N_P=50, N_C=5")
        ax.set_xticks(xs, fm.N_C)
        ax.set_yticks(ys, fm.N_P)
        ax.set_xlabel("N_C")
        ax.set_ylabel("N_P")
        ax.set_title(f"{fm.structures[s]}: p99 QP [µs], {fm.solvers[d]}")
    axes[0][-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.colorbar(im, ax=axes[0].tolist(), label="log10 p99 [µs]", shrink=0.8, location="bottom")
    if counted:
        v = counted[0]
        assert fm.iterations_max is not None
        its = fm.iterations_max[:, v]
        most = float(np.fmax(1.0, np.nanmax(its)))
        for s, ax in enumerate(axes[1]):
            im2 = ax.imshow(its[s], origin="lower", cmap="magma", aspect="auto", vmin=0.0, vmax=most)
            for a in ys:
                for b in xs:
                    if np.isfinite(its[s, a, b]):
                        ax.text(b, a, f"{its[s, a, b]:.0f}", ha="center", va="center", fontsize=6, color="c")
            ax.set_xticks(xs, fm.N_C)
            ax.set_yticks(ys, fm.N_P)
            ax.set_xlabel("N_C")
            ax.set_ylabel("N_P")
            ax.set_title(f"{fm.structures[s]}: most iterations per QP, {fm.solvers[v]}")
        fig.colorbar(
            im2, ax=axes[1].tolist(), label="working-set iterations (max per cell)", shrink=0.8, location="bottom"
        )
    limit = f"p99 ≤ {fm.margin * fm.Ts * 1e3:g} ms of the {fm.Ts * 1e3:g} ms period"
    fig.suptitle(f"Fig. 4: real-time feasibility (border: {limit})")
    return fig


def plot_fig5(vm: ValidityMap, mark: tuple[float, float] | None = (362.0, 2.0)) -> Figure:
    """Validity boundary per ω_n on one map, with eigen overlays; then the error per ω_n."""
    nw = len(vm.omega_n)
    fig, axes = plt.subplots(1, nw + 1, figsize=(4.2 * (nw + 1), 4.0), constrained_layout=True)
    KK, GG = np.meshgrid(vm.K, vm.gamma_rf)
    ax = axes[0]
    for w in range(nw):
        c = W_COLORS[w % len(W_COLORS)]
        err = np.minimum(vm.mean_abs_error[w], 10.0)
        ax.contour(KK, GG, err, levels=[vm.threshold], colors=[c], linewidths=2.0)
        ax.contour(KK, GG, vm.stable[w].astype(float), levels=[0.5], colors=[c], linestyles="--", linewidths=1.0)
        ax.contour(KK, GG, vm.separated[w].astype(float), levels=[0.5], colors=[c], linestyles=":", linewidths=1.0)
        ax.plot([], [], color=c, lw=2, label=f"ω_n = {vm.omega_n[w]:g} rad/s")
    ax.plot([], [], "k-", lw=2, label=f"mean |e| = {vm.threshold:g} rad (sim.)")
    ax.plot([], [], "k--", lw=1, label="linear stability")
    ax.plot([], [], "k:", lw=1, label="eigen separation")
    ax.set_title("SP invalid to the left of each line")
    for a in axes:
        a.set_xscale("log")
        a.set_xlabel("K [N·m/rad]")
        a.set_ylabel("γ_rf = B·B_d⁻¹")
        if mark is not None:
            a.plot(*mark, "k*", ms=10)
    ax.legend(fontsize=7, loc="upper right")
    for w in range(nw):
        a = axes[w + 1]
        err = np.log10(np.clip(vm.mean_abs_error[w], 1e-3, 1e2))
        im = a.pcolormesh(KK, GG, err, cmap="magma_r", vmin=-3, vmax=1, shading="auto")
        a.contour(KK, GG, np.minimum(vm.mean_abs_error[w], 10.0), levels=[vm.threshold], colors="c", linewidths=1.5)
        a.set_title(f"ω_n = {vm.omega_n[w]:g} rad/s: log10 mean |e| [rad]")
    fig.colorbar(im, ax=axes[1:].tolist(), shrink=0.8)
    fig.suptitle(f"Fig. 5: validity of SP ({vm.reference}, {vm.duration:g} s, ±100 N·m, 1 kHz); ★ paper joint")
    return fig


def plot_fig6(runs: dict[str, Trajectory]) -> Figure:
    """Step responses: link/motor position, link/motor velocity, commanded torque."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    axes[0].plot(first.t, first.q_d, "k--", lw=1, label="q_d")
    for name, tr in runs.items():
        c = color(name)
        axes[0].plot(tr.t, tr.q, color=c, label=f"{name} q")
        axes[0].plot(tr.t, tr.theta, color=c, lw=0.8, ls=":", label=f"{name} θ")
        axes[1].plot(tr.t, tr.dq, color=c, label=name)
        axes[1].plot(tr.t, tr.dtheta, color=c, lw=0.8, ls=":")
        axes[2].plot(tr.t, tr.tau_m_cmd, color=c, label=name)
    _limits(axes[2], first.joint.tau_max)
    axes[0].set_ylabel("position [rad]")
    axes[1].set_ylabel("velocity [rad/s] (θ̇ dotted)")
    axes[2].set_ylabel("τ_m,cmd [N·m]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=6, ncol=4)
    axes[2].set_ylim(-1.7 * first.joint.tau_max, 1.7 * first.joint.tau_max)
    fig.suptitle("Fig. 6: step 0 → 0.26 rad (θ dotted)")
    return fig


def plot_fig7(runs: dict[str, Trajectory]) -> Figure:
    """Septic 0 → 0.26 rad: link position of all five, MPC-fast's torque split below."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    axes[0].plot(first.t, first.q_d, "k--", lw=1, label="q_d")
    for name, tr in runs.items():
        axes[0].plot(tr.t, tr.q, color=color(name), label=name)
        axes[1].plot(tr.t, tr.q - tr.q_d, color=color(name), label=name)
    fast = runs[MPCFast.name]
    axes[2].plot(fast.t, fast.tau_m_slow, color="tab:green", label="τ_m,slow")
    axes[2].plot(fast.t, fast.tau_m_fast, color="tab:orange", label="τ_m,fast")
    axes[2].plot(fast.t, fast.tau_m, color="k", lw=1.2, label="τ_m (total)")
    axes[0].set_ylabel("q [rad]")
    axes[1].set_ylabel("q − q_d [rad]")
    axes[2].set_ylabel("MPC-fast torque [N·m]")
    axes[2].set_xlabel("t [s]")
    for a in axes:
        a.legend(fontsize=7, ncol=3)
    fig.suptitle("Fig. 7: septic trajectory 0 → 0.26 rad and MPC-fast's torque components")
    return fig


def plot_fig8(runs: dict[str, Trajectory]) -> Figure:
    """Chirp: link velocities (left) and commanded motor torques (right), one row per controller."""
    n = len(runs)
    fig, axes = plt.subplots(n, 2, figsize=(12, 1.8 * n + 1), sharex=True, constrained_layout=True)
    for i, (name, tr) in enumerate(runs.items()):
        c = color(name)
        axes[i, 0].plot(tr.t, tr.dq_d, "k", lw=0.6, label="q̇_d")
        axes[i, 0].plot(tr.t, tr.dq, color=c, lw=0.8, label=f"{name} q̇")
        axes[i, 1].plot(tr.t, tr.tau_m_cmd, color=c, lw=0.6, label=f"{name} τ_m,cmd")
        _limits(axes[i, 1], tr.joint.tau_max)
        axes[i, 1].set_ylim(-1.6 * tr.joint.tau_max, 1.6 * tr.joint.tau_max)
        if tr.stop is not None:
            for a in axes[i]:
                a.axvline(tr.stop.t, color="r", lw=1)
            axes[i, 0].set_title(f"{name}: safety stop at {tr.stop.t:.2f} s", fontsize=8, color="r")
        axes[i, 0].set_ylabel("[rad/s]")
        axes[i, 1].set_ylabel("[N·m]")
        axes[i, 0].legend(fontsize=6, loc="upper left")
        axes[i, 1].legend(fontsize=6, loc="upper left")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle("Fig. 8: chirp 0 → 4 Hz: velocities (left), commanded motor torques (right)")
    return fig


def plot_fig9(runs: dict[str, Trajectory]) -> Figure:
    """Pendulum impact while holding q = 0: position, velocity, torque (τ_ext shaded)."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    first = next(iter(runs.values()))
    for name, tr in runs.items():
        c = color(name)
        axes[0].plot(tr.t, tr.q, color=c, label=name)
        axes[1].plot(tr.t, tr.dq, color=c, label=name)
        axes[2].plot(tr.t, tr.tau_m_cmd, color=c, label=name)
    axes[2].fill_between(first.t, 0, first.tau_ext, color="k", alpha=0.15, label="τ_ext")
    _limits(axes[2], first.joint.tau_max)
    axes[0].set_ylabel("q [rad]")
    axes[1].set_ylabel("q̇ [rad/s]")
    axes[2].set_ylabel("τ_m,cmd [N·m]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=3)
    axes[2].legend(fontsize=7, ncol=3)
    fig.suptitle("Fig. 9: pendulum impact on the link (hold q_d = 0)")
    return fig
