"""Where singular perturbation is valid (paper Fig. 5): a map over K × γ_rf for several ω_n.

Each grid point is the SP-controlled joint (``SingularPerturbation``: torque loop (3) under
the link-side PD (10)) stepped at Ts with the exact ZOH plant and the drive of
``fjmpc_lab.engine.drive`` (commands clipped to ±τ_max, as in ``simulate.Runner``). All grid
points are stepped together as numpy arrays, one Python loop over time only.

Criterion (paper Sec. IV-A): SP is *invalid* where the mean absolute link position error
over five seconds exceeds 0.26 rad.

Reference (decision, README "Model notes"): a step of the link target from 0 to 0.26 rad at
t = 0 (the step of the paper's Fig. 6; ``references.Step(0.26, 0, 5)``), from rest. With that
reference the threshold has a plain meaning: a joint that never moves has a mean error of
exactly 0.26 rad, so "invalid" means the controlled joint ends up on average farther from the
target than if it had stayed where it was (sustained oscillation, limit cycle in
saturation or divergence). With the septic 0 → 0.26 rad of Fig. 7 (t0 = 0.5 s, T = 1 s)
a joint that never moves would score only about 0.21 rad, below the threshold, so the
criterion would lose that meaning; the step is also the demanding case, the one in which
the paper's hardware showed SP's oscillation and saturation (Fig. 6). The safety envelope
is off (the map runs the full five seconds); a point whose state leaves |x| < 1e6 is frozen
there and counted as invalid, like ``Runner``'s divergence stop.

The eigen-separation boundary (``eigen.separated_batch``, the ideal-vs-closed-loop
criterion) and the linear stability boundary are evaluated on the same grid for the overlay.
Gravity is not supported here (mgl must be 0: the exact ZOH needs the linear joint).

Each point is the SP controller (``SingularPerturbation``) on its true plant, all stepped by
``runs.kernel.Kernel`` with the controller's array law (``SPArrays``) and ``PlantBatch``
without τ_ext (its 5-column ZOH [A_d | B_d,τm], the products summed left to right): the
kernel of batches and the lab's sessions, and the same bits as the map's own loop before.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fjmpc_lab.analysis.eigen import closed_loop_poles_batch, separated_batch
from fjmpc_lab.engine.controllers.singular_perturbation import SingularPerturbation, SPArrays
from fjmpc_lab.engine.params import Gains, JointParams
from fjmpc_lab.engine.plant import PlantBatch
from fjmpc_lab.engine.references import Step
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.kernel import Kernel, ideal_measurement

THRESHOLD = 0.26  #: mean absolute link error above which SP is invalid [rad]
DURATION = 5.0  #: window of the criterion [s]
REFERENCE = Step(amplitude=0.26, t0=0.0, duration=DURATION)  #: the map's reference
DIVERGED = 1e6  #: |x| beyond this freezes a point (counted invalid)

#: default grid: K log-spaced [N·m/rad], γ_rf linear, ω_n [rad/s] (the paper's 15 in the middle)
K_GRID = np.geomspace(50.0, 5000.0, 40)
GAMMA_GRID = np.linspace(1.0, 8.0, 40)
OMEGA_GRID = (10.0, 15.0, 20.0)


@dataclass(frozen=True)
class BatchResult:
    """Per grid point: mean |q − q_d| [rad], final q [rad], max |τ_m,cmd| [N·m], diverged."""

    mean_abs_error: np.ndarray
    q_final: np.ndarray
    max_abs_tau_cmd: np.ndarray
    diverged: np.ndarray


def simulate_sp_batch(
    K: np.ndarray,
    gamma_rf: np.ndarray,
    omega_n: np.ndarray,
    *,
    joint: JointParams | None = None,
    zeta: float = 1.0,
    zeta_f: float = 1.0,
    reference: Step = REFERENCE,
    duration: float = DURATION,
    progress: Callable[[float], None] | None = None,
) -> BatchResult:
    """Run the SP-controlled joint for every (K, γ_rf, ω_n) of the broadcast arrays at once.

    Equals ``simulate("sp", reference, joint=replace(joint, K=K), gains=Gains(omega_n,
    zeta, gamma_rf, zeta_f), duration=duration, safety=SafetyEnvelope(enabled=False))``
    point by point (up to rounding). ``progress(fraction)`` is called every ~5 % of the run.
    """
    j = joint or JointParams()
    if j.mgl:
        raise ParameterError("mgl", "0 for the batch SP map (exact ZOH needs the linear joint)", j.mgl)
    Kb, gb, wb = np.broadcast_arrays(np.asarray(K, float), np.asarray(gamma_rf, float), np.asarray(omega_n, float))
    shape = Kb.shape
    Kf, gf, wf = Kb.ravel(), gb.ravel(), wb.ravel()
    n = Kf.size
    # each point an SP controller on its own exact-ZOH plant, all stepped by the kernel of the
    # batches and the lab's sessions (law, drive, plant); gains out of their specs' ranges are refused
    points = [
        SingularPerturbation(dataclasses.replace(j, K=k), Gains(omega_n=w, zeta=zeta, gamma_rf=g, zeta_f=zeta_f))
        for k, g, w in zip(Kf.tolist(), gf.tolist(), wf.tolist(), strict=True)
    ]
    plant = PlantBatch([c.joint for c in points], [0.0] * n, tau_ext=False)
    kernel = Kernel(SPArrays(points), plant, np.full(n, j.tau_max), np.inf, np.inf)
    steps = round(duration / j.Ts)
    t = np.arange(steps) * j.Ts
    R = reference.evaluate(t)
    x = np.zeros((4, n))  # q, q̇, θ, θ̇ of every point, from rest
    err_sum = np.zeros(n)
    max_cmd = np.zeros(n)
    alive = np.ones(n, bool)
    every = max(1, steps // 20)
    with np.errstate(all="ignore"):  # a diverging point overflows before it is frozen
        for k in range(steps):
            err_sum += np.abs(x[0] - R[k, 0])
            out, _, x, _ = kernel.step(x, ideal_measurement(x, plant.K), R[k : k + 1], k, alive, None)
            np.maximum(max_cmd, np.abs(out[0]), out=max_cmd)
            if k % 64 == 63:
                bad = ~(np.abs(x[0]) + np.abs(x[1]) + np.abs(x[2]) < DIVERGED)
                if bad.any():
                    alive &= ~bad
                    x[:, bad] = np.nan_to_num(x[:, bad], nan=DIVERGED, posinf=DIVERGED, neginf=-DIVERGED)
            if progress is not None and k % every == 0:
                progress(k / steps)
    if progress is not None:
        progress(1.0)
    err = err_sum / steps
    err[~alive] = np.inf
    return BatchResult(
        mean_abs_error=err.reshape(shape),
        q_final=x[0].reshape(shape),
        max_abs_tau_cmd=max_cmd.reshape(shape),
        diverged=(~alive).reshape(shape),
    )


@dataclass(frozen=True)
class ValidityMap:
    """SP validity over K × γ_rf for each ω_n; arrays have shape (len(omega_n), len(gamma_rf), len(K)).

    Attributes:
        K: stiffness axis [N·m/rad]; gamma_rf: shaping axis; omega_n: outer-loop frequencies [rad/s].
        mean_abs_error: mean |q − q_d| over ``duration`` [rad] (inf if diverged).
        invalid: mean_abs_error > threshold (the paper's criterion).
        separated: the eigen-separation criterion of ``eigen.sp_separation``.
        stable: linearised closed loop stable (all eigenvalues in the left half-plane).
        ratio: eigen separation ratio min|λ_fast| / max|λ_slow|.
    """

    K: np.ndarray
    gamma_rf: np.ndarray
    omega_n: np.ndarray
    mean_abs_error: np.ndarray
    invalid: np.ndarray
    separated: np.ndarray
    stable: np.ndarray
    ratio: np.ndarray
    threshold: float = THRESHOLD
    duration: float = DURATION
    reference: str = "step 0 → 0.26 rad at t = 0"

    def valid_fraction(self) -> np.ndarray:
        """Share of the K × γ_rf map that is valid, per ω_n."""
        return 1.0 - self.invalid.mean(axis=(1, 2))


def validity_map(
    K: np.ndarray = K_GRID,
    gamma_rf: np.ndarray = GAMMA_GRID,
    omega_n: tuple[float, ...] | np.ndarray = OMEGA_GRID,
    *,
    joint: JointParams | None = None,
    zeta: float = 1.0,
    zeta_f: float = 1.0,
    duration: float = DURATION,
    threshold: float = THRESHOLD,
    progress: Callable[[float], None] | None = None,
) -> ValidityMap:
    """Simulate the whole grid in one batch and evaluate the eigen criteria on it."""
    K = np.asarray(K, float)
    gamma_rf = np.asarray(gamma_rf, float)
    omega_n = np.asarray(omega_n, float)
    Wg, Gg, Kg = np.meshgrid(omega_n, gamma_rf, K, indexing="ij")
    res = simulate_sp_batch(Kg, Gg, Wg, joint=joint, zeta=zeta, zeta_f=zeta_f, duration=duration, progress=progress)
    poles = closed_loop_poles_batch(Kg, Gg, Wg, joint=joint, zeta=zeta, zeta_f=zeta_f)
    wn = np.abs(poles)
    ratio = np.min(wn[..., 2:], axis=-1) / np.max(wn[..., :2], axis=-1)
    return ValidityMap(
        K=K,
        gamma_rf=gamma_rf,
        omega_n=omega_n,
        mean_abs_error=res.mean_abs_error,
        invalid=res.mean_abs_error > threshold,
        separated=separated_batch(poles),
        stable=np.max(poles.real, axis=-1) < 0.0,
        ratio=ratio,
        threshold=threshold,
        duration=duration,
    )


__all__ = [
    "DURATION",
    "GAMMA_GRID",
    "K_GRID",
    "OMEGA_GRID",
    "REFERENCE",
    "THRESHOLD",
    "BatchResult",
    "ValidityMap",
    "simulate_sp_batch",
    "validity_map",
]
