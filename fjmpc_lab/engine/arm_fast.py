"""``FastArm``: the arm of ``engine/arm.py`` with the same methods and numbers, compiled.

``Arm.step`` calls Pinocchio's ABA 40 times a period (10 RK4 sub-steps) through numpy and
costs ~0.6-0.9 ms for three joints; the lab's 1 kHz loop has ~20 µs for everything. Here the
arm's equations are generated once from the same Pinocchio model, symbolically, with CasADi:

1. forward kinematics of the model's tree: each joint's frame R_i, p_i from its parent's,
   its placement and its rotation about its axis by q_i (revolute joints, any axis);
2. the recursive Newton-Euler algorithm on those frames: C(q, q̇)q̇ + g(q) is its torque at
   q̈ = 0, column j of M(q) its torque at q̇ = 0, q̈ = e_j without gravity; q̈ = M⁻¹(τ + τ_ext −
   Cq̇ − g) by an LDLᵀ of M, and CasADi's common-subexpression pass shares what the passes
   have in common (~300 operations for arm-3, where a Lagrangian differentiated by CasADi
   needed ~1200); the energy is the links' T + V of their centres' velocities;
3. the motors and springs as in ``Arm.derivative``: B θ̈ = τ_m − τ − D_θ θ̇, τ = K(θ − q).

CasADi writes ẋ as C; a few lines of C here add ``Arm.step``'s RK4, in the same order of
floating-point operations, for one run or many (``step_many``), compiled with the system's C
compiler into a shared library cached by the hash of its source (``FJMPC_LAB_CACHE``, else
~/.cache/fjmpc-lab) and called through ctypes. Without a C compiler (or if compiling fails)
the same CasADi functions run in CasADi's virtual machine: the same numbers, slower
(``FastArm.compiled`` says which). The results agree with ``Arm`` to rounding (~1e-13,
tests/test_arm_fast.py).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from fjmpc_lab.engine.arm import Arm, ArmParams
from fjmpc_lab.errors import FjmpcLabError, ParameterError

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
_LIBS: dict[str, Any] = {}  # compiled libraries of this process, by source hash (one load per arm model)
_BUILT: dict[tuple[Any, ...], tuple[dict[str, Any], Any]] = {}  # an arm's functions and library, by its URDF


def _casadi() -> Any:
    try:
        import casadi
    except ImportError:
        raise FjmpcLabError("the fast arm needs CasADi: pip install casadi (a dependency of fjmpc-lab)") from None
    return casadi


def _axis(joint: Any) -> np.ndarray:
    """A revolute joint's unit axis in its own frame (ParameterError for any other joint)."""
    name = joint.shortname()
    if name in _AXES:
        return np.array(_AXES[name])
    if name == "JointModelRevoluteUnaligned":
        a = np.asarray(joint.extract().axis, dtype=float)
        return a / np.linalg.norm(a)
    raise ParameterError("urdf", "an arm of revolute joints", name)


def _rotation(ca: Any, axis: np.ndarray, q: Any) -> Any:
    """R(q) about the unit ``axis``: Rodrigues, I + sin q [a]× + (1 − cos q)[a]×² (exact zeros for x, y, z)."""
    c, s = ca.cos(q), ca.sin(q)
    a = [float(v) for v in axis]
    if a == [1.0, 0.0, 0.0]:
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if a == [0.0, 1.0, 0.0]:
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if a == [0.0, 0.0, 1.0]:
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    x, y, z = a
    W = ca.DM([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return ca.DM.eye(3) + s * W + (1 - c) * (W @ W)


def _kinematics(ca: Any, model: Any, q: Any) -> tuple[list[Any], list[Any], list[Any]]:
    """Each joint's frame in the world: rotation R_i (after its own rotation by q_i), origin p_i, axis z_i."""
    R: list[Any] = [ca.DM.eye(3)] * model.njoints
    p: list[Any] = [ca.DM.zeros(3)] * model.njoints
    z: list[Any] = [ca.DM.zeros(3)] * model.njoints
    for i in range(1, model.njoints):
        j = model.joints[i]
        if j.nq != 1 or j.nv != 1:
            raise ParameterError("urdf", "an arm of revolute joints (one coordinate each)", j.shortname())
        parent, place, axis = model.parents[i], model.jointPlacements[i], _axis(j)
        R_before = R[parent] @ ca.DM(place.rotation)
        p[i] = p[parent] + R[parent] @ ca.DM(place.translation)
        R[i] = R_before @ _rotation(ca, axis, q[j.idx_q])
        z[i] = R_before @ ca.DM(axis)
    return R, p, z


def _rnea(ca: Any, model: Any, q: Any, dq: Any, ddq: Any, gravity: np.ndarray) -> Any:
    """Recursive Newton-Euler: the joint torques of the motion (q, q̇, q̈) under ``gravity`` [m/s²].

    World-frame 3-vectors: the forward pass carries each link's ω, α and its origin's
    acceleration (the base accelerating at −g stands for gravity); the backward pass sums each
    subtree's force and moment about the joint, whose projection on the axis is τ_i."""
    R, p, z = _kinematics(ca, model, q)
    N, n = model.njoints, model.nv
    w = [ca.DM.zeros(3)] * N
    al = [ca.DM.zeros(3)] * N
    a = [-ca.DM(gravity)] * N
    F: list[Any] = [None] * N
    Nm: list[Any] = [None] * N
    r: list[Any] = [None] * N
    for i in range(1, N):
        k, par = model.joints[i].idx_q, model.parents[i]
        d = p[i] - p[par]
        a[i] = a[par] + ca.cross(al[par], d) + ca.cross(w[par], ca.cross(w[par], d))
        w[i] = w[par] + z[i] * dq[k]
        al[i] = al[par] + z[i] * ddq[k] + ca.cross(w[par], z[i] * dq[k])
        inertia = model.inertias[i]
        r[i] = R[i] @ ca.DM(np.asarray(inertia.lever))  # joint origin → centre of mass, world frame
        a_c = a[i] + ca.cross(al[i], r[i]) + ca.cross(w[i], ca.cross(w[i], r[i]))
        F[i] = float(inertia.mass) * a_c
        I_w = R[i] @ ca.DM(np.asarray(inertia.inertia)) @ R[i].T  # about the centre of mass
        Nm[i] = I_w @ al[i] + ca.cross(w[i], I_w @ w[i])
    f = [ca.DM.zeros(3)] * N
    m = [ca.DM.zeros(3)] * N
    tau: list[Any] = [0] * n
    for i in range(N - 1, 0, -1):
        f[i] = f[i] + F[i]
        m[i] = m[i] + Nm[i] + ca.cross(r[i], F[i])
        tau[model.joints[i].idx_q] = ca.dot(z[i], m[i])
        par = model.parents[i]
        if par > 0:
            f[par] = f[par] + f[i]
            m[par] = m[par] + m[i] + ca.cross(p[i] - p[par], f[i])
    return ca.vertcat(*tau)


def _ldl_solve(ca: Any, M: Any, b: Any, n: int) -> Any:
    """M⁻¹b for the symmetric positive definite M by LDLᵀ (fewer operations than a general solve)."""
    L: list[list[Any]] = [[None] * n for _ in range(n)]
    D: list[Any] = [None] * n
    for j in range(n):
        D[j] = M[j, j] - sum((L[j][k] * L[j][k] * D[k] for k in range(j)), ca.SX(0))
        for i in range(j + 1, n):
            L[i][j] = (M[i, j] - sum((L[i][k] * L[j][k] * D[k] for k in range(j)), ca.SX(0))) / D[j]
    y: list[Any] = [None] * n
    for i in range(n):
        y[i] = b[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))
    x: list[Any] = [None] * n
    for i in range(n - 1, -1, -1):
        x[i] = y[i] / D[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), ca.SX(0))
    return ca.vertcat(*x)


def _energy_links(ca: Any, model: Any, q: Any, dq: Any) -> Any:
    """The links' kinetic and potential energy [J]: Σ ½m|ċ|² + ½ωᵀIω − m gᵀc."""
    R, p, z = _kinematics(ca, model, q)
    w: list[Any] = [ca.DM.zeros(3)] * model.njoints
    g = ca.DM(np.asarray(model.gravity.linear, dtype=float))
    E = 0
    for i in range(1, model.njoints):
        w[i] = w[model.parents[i]] + z[i] * dq[model.joints[i].idx_q]
        inertia = model.inertias[i]
        c = p[i] + R[i] @ ca.DM(np.asarray(inertia.lever))
        v = ca.jtimes(c, q, dq)
        wb = R[i].T @ w[i]
        m = float(inertia.mass)
        E = E + 0.5 * m * ca.dot(v, v) + 0.5 * ca.dot(wb, ca.DM(np.asarray(inertia.inertia)) @ wb) - m * ca.dot(g, c)
    return E


def arm_functions(arm: Arm) -> dict[str, Any]:
    """CasADi functions of ``arm``'s model: xdot(x, τ_m, τ_ext), M(q), bias(q, q̇), g(q), energy(x)."""
    ca = _casadi()
    model, n = arm.model, arm.n
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    zero, gravity = ca.DM.zeros(n), np.asarray(model.gravity.linear, dtype=float)
    bias = _rnea(ca, model, q, dq, zero, gravity)
    grav = _rnea(ca, model, q, zero, zero, gravity)
    # M's column j: the torques of q̈ = e_j at rest without gravity; averaged with its transpose (symmetric)
    cols = [_rnea(ca, model, q, zero, ca.DM.eye(n)[:, j], np.zeros(3)) for j in range(n)]
    M = ca.horzcat(*cols)
    M = 0.5 * (M + M.T)
    armature = np.asarray(model.armature, dtype=float)
    if np.any(armature):  # (Pinocchio's CRBA and ABA add the rotors' inertia to M's diagonal)
        M = M + ca.diag(ca.DM(armature))
    th, dth = ca.SX.sym("th", n), ca.SX.sym("dth", n)
    tau_m, tau_ext = ca.SX.sym("tau_m", n), ca.SX.sym("tau_ext", n)
    # the drive's values are inputs, not constants: one library per URDF, whatever K, B, D_θ a
    # session's sliders or a sweep's grid give (p = [K; B; D_θ], 3n)
    drive = ca.SX.sym("p", 3 * n)
    Kd, Bd, Dd = drive[:n], drive[n : 2 * n], drive[2 * n :]
    tau = Kd * (th - q)
    ddq = _ldl_solve(ca, M, tau + tau_ext - bias, n)
    ddth = (tau_m - tau - Dd * dth) / Bd
    x = ca.vertcat(q, dq, th, dth)
    xdot = ca.cse(ca.vertcat(dq, ddq, dth, ddth))  # (the RNEA passes share their kinematics)
    energy = _energy_links(ca, model, q, dq) + 0.5 * ca.dot(dth, Bd * dth) + 0.5 * ca.dot(th - q, Kd * (th - q))
    # the controllers' rigid-body terms (``arm_control/rigid.py``'s, Pinocchio's there)
    a, da, ddq_in, tau_in = (ca.SX.sym(s, n) for s in ("a", "da", "ddq", "tau"))
    inverse = _rnea(ca, model, q, dq, a, gravity)  # M(q)a + C(q, q̇)q̇ + g(q)
    rate = ca.jtimes(inverse, ca.vertcat(q, dq, a), ca.vertcat(dq, ddq_in, da))  # its d/dt along (q̇, q̈, ȧ)
    forward = _ldl_solve(ca, M, tau_in - bias, n)
    return {
        "xdot": ca.Function("fj_xdot", [x, tau_m, tau_ext, drive], [xdot]),
        "M": ca.Function("fj_M", [q], [ca.cse(M)]),
        "bias": ca.Function("fj_bias", [q, dq], [ca.cse(bias)]),
        "g": ca.Function("fj_g", [q], [ca.cse(grav)]),
        "energy": ca.Function("fj_energy", [x, drive], [energy]),
        "rnea": ca.Function("fj_rnea", [q, dq, a], [ca.cse(inverse)]),
        "rnea_rate": ca.Function("fj_rnea_rate", [q, dq, ddq_in, a, da], [ca.cse(rate)]),
        "forward": ca.Function("fj_forward", [q, dq, tau_in], [ca.cse(forward)]),
        "gravity_jacobian": ca.Function("fj_gravity_jacobian", [q], [ca.cse(ca.jacobian(grav, q))]),
    }


# the RK4 period of ``Arm.step`` in C, one run or many, around CasADi's fj_xdot
_RK4_C = r"""
#define FJ_NX {nx}
#define FJ_NU {nu}
static void fj_f(const double* x, const double* u, const double* e, const double* p, double* out) {{
  const casadi_real* arg[{sz_arg}]; casadi_real* res[{sz_res}]; casadi_int iw[{sz_iw}]; casadi_real w[{sz_w}];
  arg[0] = x; arg[1] = u; arg[2] = e; arg[3] = p; res[0] = out;
  fj_xdot(arg, res, iw, w, 0);
}}
/* runs periods at once: run r from x0[r], its u[r], e[r] and drive values p[r * p_stride] (3n) */
CASADI_SYMBOL_EXPORT void fj_step_many(int runs, const double* x0, const double* u, const double* e,
                                       const double* p, int p_stride, double h, int substeps, double* out) {{
  double k1[FJ_NX], k2[FJ_NX], k3[FJ_NX], k4[FJ_NX], xs[FJ_NX];
  for (int r = 0; r < runs; ++r) {{
    const double* ur = u + r * FJ_NU; const double* er = e + r * FJ_NU; double* x = out + r * FJ_NX;
    const double* pr = p + r * p_stride;
    for (int i = 0; i < FJ_NX; ++i) x[i] = x0[r * FJ_NX + i];
    for (int s = 0; s < substeps; ++s) {{
      fj_f(x, ur, er, pr, k1);
      for (int i = 0; i < FJ_NX; ++i) xs[i] = x[i] + 0.5 * h * k1[i];
      fj_f(xs, ur, er, pr, k2);
      for (int i = 0; i < FJ_NX; ++i) xs[i] = x[i] + 0.5 * h * k2[i];
      fj_f(xs, ur, er, pr, k3);
      for (int i = 0; i < FJ_NX; ++i) xs[i] = x[i] + h * k3[i];
      fj_f(xs, ur, er, pr, k4);
      for (int i = 0; i < FJ_NX; ++i) x[i] = x[i] + (h / 6.0) * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);
    }}
  }}
}}
"""


# MPC-fast's whole period in C while no QP bound is active (``arm_control.mpc_fast``, ``runs.arm_run``):
# the same operations, in the same order, as ``ArmMPCFast.compute`` on ``FastRigidBody`` and the
# runner's clip and log row, so a run's numbers are the Python path's; it returns at the first
# period whose unconstrained minimiser leaves a bound, for the Python path and its QP backend
_MPC_FAST_C = r"""
#include <time.h>
static double fj_now(void) {{
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}}
/* MPC-fast's law for the measurement (q, dq, tau, dtau) and the reference row r0 = [q_d; dq_d; ddq_d] (3n),
   ddqd1 the next row's ddq_d (the reference's jerk over one step); c = [w2, c2, gamma, K_T, Ts, corrected,
   B_d (n), tau_max (n)], G each joint's unconstrained gain (n_c rows of 2). Writes slow (8), each joint's
   z = (z0, z1), U*_0 (fast) and inside (1: U* within its bounds), the check's time; returns all inside. */
static int fj_mpc_fast_law(const double* q, const double* dq, const double* tau, const double* dtau,
                           const double* r0, const double* ddqd1, const double* c, const double* G, int n_c,
                           double* slow, double* fast, double* z0, double* z1, double* inside, double* seconds) {{
  const int n = FJ_NU;
  double a[FJ_NU], ts[FJ_NU], ddq[FJ_NU], da[FJ_NU], rate[FJ_NU];
  const double w2 = c[0], c2 = c[1], gamma = c[2], K_T = c[3], Ts = c[4];
  const double* B_d = c + 6; const double* tmax = c + 6 + n;
  const double* qd = r0; const double* dqd = r0 + n; const double* ddqd = r0 + 2 * n;
  for (int i = 0; i < n; ++i) {{
    a[i] = ddqd[i] - w2 * (q[i] - qd[i]) - c2 * (dq[i] - dqd[i]);  /* (10)'s a_d */
    rate[i] = 0.0;
  }}
  fjw_rnea(q, dq, a, ts);  /* tau_slow = M(q)a_d + C qdot + g */
  for (int i = 0; i < n; ++i) slow[i] = gamma * (ts[i] + B_d[i] * a[i]) - K_T * ts[i];  /* (8) */
  if (c[5] != 0.0) {{  /* corrected: tau_slow's rate along the measured motion */
    fjw_forward(q, dq, tau, ddq);
    for (int i = 0; i < n; ++i) da[i] = (ddqd1[i] - ddqd[i]) / Ts - w2 * (dq[i] - dqd[i]) - c2 * (ddq[i] - ddqd[i]);
    fjw_rnea_rate(q, dq, ddq, a, da, rate);
  }}
  const double t0 = fj_now();
  int all = 1;
  for (int i = 0; i < n; ++i) {{  /* each joint's U* = G_i z_i, inside its bounds or not */
    z0[i] = tau[i] - ts[i]; z1[i] = dtau[i] - rate[i];
    const double lo = -tmax[i] - slow[i], hi = tmax[i] - slow[i];
    const double* g = G + 2 * n_c * i;
    int in = 1;
    for (int j = 0; j < n_c; ++j) {{
      const double U = g[2 * j] * z0[i] + g[2 * j + 1] * z1[i];
      if (!(lo <= U && U <= hi)) in = 0;
      if (j == 0) fast[i] = U;
    }}
    inside[i] = in;
    all = all && in;
  }}
  *seconds = fj_now() - t0;
  return all;
}}
/* the law for a measurement y (6n: rows q, dq, theta, dtheta, tau, dtau) and reference rows r (2 x 3n):
   out = [slow (n), fast (n), z0 (n), z1 (n), inside (n), seconds] */
CASADI_SYMBOL_EXPORT int fj_mpc_fast_compute(const double* y, const double* r, const double* c, const double* G,
                                             int n_c, double* out) {{
  const int n = FJ_NU;
  return fj_mpc_fast_law(y, y + n, y + 4 * n, y + 5 * n, r, r + 5 * n, c, G, n_c, out, out + n, out + 2 * n,
                         out + 3 * n, out + 4 * n, out + 5 * n);
}}
/* periods of MPC-fast from x (advanced in place); ref: the reference rows (3n each) from this period's;
   log: the runner's rows (log_stride apart); c, G as fj_mpc_fast_law's; p = [K; B; D_theta].
   Returns the periods done: it stops before a period with a joint's U* outside its bounds. */
CASADI_SYMBOL_EXPORT int fj_mpc_fast_run(int steps, double* x, const double* ref, double* log, int log_stride,
                                         const double* c, const double* G, int n_c, const double* p, double h,
                                         int substeps) {{
  const int n = FJ_NU;
  double tau[FJ_NU], dtau[FJ_NU], slow[FJ_NU], fast[FJ_NU], z0[FJ_NU], z1[FJ_NU], inside[FJ_NU];
  double e[FJ_NU], xn[FJ_NX], seconds;
  const double* tmax = c + 6 + n;
  for (int i = 0; i < n; ++i) e[i] = 0.0;
  for (int s = 0; s < steps; ++s) {{
    const double* q = x; const double* dq = x + n; const double* th = x + 2 * n; const double* dth = x + 3 * n;
    const double* r0 = ref + s * 3 * n;
    for (int i = 0; i < n; ++i) {{
      tau[i] = (th[i] - q[i]) * p[i]; dtau[i] = (dth[i] - dq[i]) * p[i];  /* the exact sensors */
    }}
    if (!fj_mpc_fast_law(q, dq, tau, dtau, r0, r0 + 5 * n, c, G, n_c, slow, fast, z0, z1, inside, &seconds))
      return s;
    double* row = log + (long long)s * log_stride;
    for (int i = 0; i < 4 * n; ++i) row[i] = x[i];
    for (int i = 0; i < n; ++i) {{
      const double total = slow[i] + fast[i];
      double v = total < -tmax[i] ? -tmax[i] : total;  /* the drive's clip */
      v = v > tmax[i] ? tmax[i] : v;
      row[4 * n + i] = total; row[5 * n + i] = v; row[6 * n + i] = slow[i]; row[7 * n + i] = fast[i];
    }}
    row[8 * n] = seconds; row[8 * n + 1] = 0.0;
    fj_step_many(1, x, row + 5 * n, e, p, 0, h, substeps, xn);
    for (int i = 0; i < 4 * n; ++i) x[i] = xn[i];
  }}
  return steps;
}}
"""


_WRAP_C = r"""
CASADI_SYMBOL_EXPORT void fjw_{name}({params}) {{
  const casadi_real* arg[{sz_arg}]; casadi_real* res[{sz_res}]; casadi_int iw[{sz_iw}]; casadi_real w[{sz_w}];
  {assign}
  {fname}(arg, res, iw, w, 0);
}}
"""


def _sizes(f: Any) -> dict[str, int]:
    return {f"sz_{k}": max(1, int(getattr(f, f"sz_{k}")())) for k in ("arg", "res", "iw", "w")}


def _source(functions: dict[str, Any], n: int) -> str:
    """C of every function, a plain wrapper ``fjw_NAME(in…, out)`` of each, and the RK4 period."""
    ca = _casadi()
    cg = ca.CodeGenerator("fjarm.c", {"with_header": False, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions.values():
        cg.add(f)
    text = cg.dump()
    for name, f in functions.items():
        k = f.n_in()
        params = ", ".join([f"const double* a{i}" for i in range(k)] + ["double* r0"])
        assign = " ".join([f"arg[{i}] = a{i};" for i in range(k)] + ["res[0] = r0;"])
        text += _WRAP_C.format(name=name, params=params, assign=assign, fname=f.name(), **_sizes(f))
    text += _RK4_C.format(nx=4 * n, nu=n, **_sizes(functions["xdot"]))
    return text + _MPC_FAST_C.format()


def _cache_dir() -> Path:
    root = os.environ.get("FJMPC_LAB_CACHE") or str(Path.home() / ".cache" / "fjmpc-lab")
    path = Path(root) / "arm"
    try:
        path.mkdir(parents=True, exist_ok=True)
        if os.access(path, os.W_OK):
            return path
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"fjmpc-lab-arm-{os.getuid() if hasattr(os, 'getuid') else 0}"


def _compile(source: str) -> Any | None:
    """The library of ``source`` (compiled once, then from the cache), or None without a working compiler."""
    key = hashlib.sha256(source.encode()).hexdigest()[:20]
    if key in _LIBS:
        return _LIBS[key]
    cache = _cache_dir()
    lib_path = cache / f"fjarm_{key}.so"
    if not lib_path.is_file():
        cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if cc is None:
            return None
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:  # then an atomic rename: processes may race
            src, out = Path(tmp) / "fjarm.c", Path(tmp) / "fjarm.so"
            src.write_text(source)
            # -ffp-contract=off: no fused multiply-adds, so the sums round as Arm's numpy does
            cmd = [cc, "-O2", "-ffp-contract=off", "-fPIC", "-shared", str(src), "-o", str(out), "-lm"]
            try:
                done = subprocess.run(cmd, capture_output=True, timeout=300, check=False)
            except (OSError, subprocess.TimeoutExpired):
                return None
            if done.returncode != 0 or not out.is_file():
                return None
            os.replace(out, lib_path)
    try:
        lib = ctypes.CDLL(str(lib_path))
    except OSError:
        return None
    fn = lib.fj_step_many
    fn.argtypes = [ctypes.c_int, *([ctypes.c_void_p] * 4), ctypes.c_int, ctypes.c_double, ctypes.c_int, ctypes.c_void_p]
    fn.restype = None
    run = lib.fj_mpc_fast_run
    p, i = ctypes.c_void_p, ctypes.c_int
    run.argtypes = [i, p, p, p, i, p, p, i, p, ctypes.c_double, i]
    run.restype = ctypes.c_int
    law = lib.fj_mpc_fast_compute
    law.argtypes = [p, p, p, p, i, p]
    law.restype = ctypes.c_int
    _LIBS[key] = lib
    return lib


class _Caller:
    """One generated function called with numpy arrays: compiled (its ``fjw_`` wrapper through
    ctypes, inputs copied into buffers of its own) or, without a library, in CasADi's VM."""

    def __init__(self, f: Any, lib: Any, name: str) -> None:
        self.f = f
        self.ins = [np.zeros(f.numel_in(i)) for i in range(f.n_in())]
        self.out = np.zeros(f.numel_out(0))
        self.fn = None
        if lib is not None:
            self.fn = getattr(lib, f"fjw_{name}")
            self.fn.argtypes = [ctypes.c_void_p] * (len(self.ins) + 1)
            self.fn.restype = None
            self.ptrs = [a.ctypes.data for a in (*self.ins, self.out)]

    def __call__(self, *args: Any) -> np.ndarray:
        if self.fn is None:
            return np.array(self.f(*(np.asarray(a, dtype=float) for a in args)), dtype=float).ravel(order="F")
        for buf, a in zip(self.ins, args, strict=True):
            buf[:] = a
        self.fn(*self.ptrs)
        return self.out.copy()


class MPCFastLaw:
    """MPC-fast's law on the arm in one C call (``fj_mpc_fast_compute``): for a measurement y (6, n)
    and reference rows r (≥ 2, ≥ 3, n; q⃛_d is not read), [τ_m,slow (n), U*_0 (n), z_0 (n),
    z_1 (n), inside (n), the check's time [s]] as ``ArmMPCFast.compute`` computes them, in its
    order of operations (``law``, ``G`` as ``FastArm.mpc_fast_periods``'). Its own buffers: one per
    controller, not shared between threads."""

    def __init__(self, lib: Any, n: int, law: np.ndarray, G: np.ndarray) -> None:
        self.n = n
        self._law, self._G = np.array(law, dtype=float), np.ascontiguousarray(G, dtype=float)
        self._y, self._r, self.out = np.zeros((6, n)), np.zeros((2, 3, n)), np.zeros(5 * n + 1)
        self._fn = lib.fj_mpc_fast_compute
        self._args = (
            self._y.ctypes.data,
            self._r.ctypes.data,
            self._law.ctypes.data,
            self._G.ctypes.data,
            self._G.shape[1],
            self.out.ctypes.data,
        )

    def __call__(self, y: np.ndarray, r: np.ndarray) -> list[float]:
        self._y[:] = y
        self._r[:] = r[:2, :3]
        self._fn(*self._args)
        return self.out.tolist()  # type: ignore[no-any-return]


class FastRigidBody:
    """``arm_control.rigid.RigidBody``'s methods on ``FastArm``'s compiled model (same numbers to rounding).

    Each instance has its own buffers (a controller's own: not shared between threads)."""

    def __init__(self, arm: FastArm) -> None:
        self.n = arm.n
        self.model = arm.model
        self.lib = arm._lib  # (the library whose functions these are: None in CasADi's VM)
        self._call = {k: _Caller(arm._f[k], arm._lib, k) for k in ("rnea", "rnea_rate", "forward", "gravity_jacobian")}

    def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Inverse dynamics M(q)q̈ + C(q, q̇)q̇ + g(q) [N·m]."""
        return self._call["rnea"](q, dq, ddq)

    def rnea_rate(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, a: np.ndarray, da: np.ndarray) -> np.ndarray:
        """d/dt of ``rnea(q, q̇, a)`` along a motion with acceleration q̈ while a changes at ȧ [N·m/s]."""
        return self._call["rnea_rate"](q, dq, ddq, a, da)

    def forward(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The links' acceleration q̈ = M(q)⁻¹(τ − C q̇ − g) under the joint torques τ [rad/s²]."""
        return self._call["forward"](q, dq, tau)

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """∂g/∂q [N·m/rad], n × n."""
        return self._call["gravity_jacobian"](q).reshape(self.n, self.n, order="F")  # (CasADi: column-major)

    def mpc_fast_law(self, law: np.ndarray, G: np.ndarray) -> MPCFastLaw | None:
        """MPC-fast's law with these constants in one C call (``MPCFastLaw``), None in CasADi's VM."""
        if self.lib is None:
            return None
        return MPCFastLaw(self.lib, self.n, law, G)


class FastArm:
    """``Arm`` with the same methods, attributes and numbers, its period compiled (module docstring).

    Args:
        params: the arm (as for ``Arm``).
        compile: use the C compiler (False: CasADi's virtual machine only).

    Attributes:
        compiled: the period runs as compiled C (else in CasADi's virtual machine).
    """

    def __init__(self, params: ArmParams, *, compile: bool = True) -> None:
        ref = Arm(params)  # reads and checks the URDF and the per-joint values
        self.params, self.model, self.n = params, ref.model, ref.n
        self.K, self.B, self.d_theta, self.tau_max = ref.K, ref.B, ref.d_theta, ref.tau_max
        n = self.n
        # (a lab builds one arm per session: the functions and the library once per URDF text)
        key = (Path(params.urdf).read_bytes(), compile)
        if key not in _BUILT:
            f = arm_functions(ref)
            _BUILT[key] = (f, _compile(_source(f, n)) if compile else None)
        self._f, self._lib = _BUILT[key]
        self._call = {name: _Caller(f, self._lib, name) for name, f in self._f.items()}
        self.compiled = self._lib is not None
        self._h = params.Ts / params.substeps
        self._x, self._u, self._e, self._out = np.zeros(4 * n), np.zeros(n), np.zeros(n), np.zeros(4 * n)
        self._p = np.concatenate((self.K, self.B, self.d_theta))  # the generated functions' drive input
        self._ptr = [a.ctypes.data for a in (self._x, self._u, self._e, self._p, self._out)]
        self._zeros = np.zeros(n)
        if not self.compiled:
            self._period = self._period_function()

    def _period_function(self) -> Any:
        ca, f, n = _casadi(), self._f["xdot"], self.n
        x, u, e = ca.MX.sym("x", 4 * n), ca.MX.sym("u", n), ca.MX.sym("e", n)
        p = ca.DM(self._p)
        h, xs = self._h, x
        for _ in range(self.params.substeps):
            k1 = f(xs, u, e, p)
            k2 = f(xs + 0.5 * h * k1, u, e, p)
            k3 = f(xs + 0.5 * h * k2, u, e, p)
            k4 = f(xs + h * k3, u, e, p)
            xs = xs + (h / 6.0) * (((k1 + 2.0 * k2) + 2.0 * k3) + k4)
        return ca.Function("fj_period", [x, u, e], [xs])

    # ---- the rigid-body terms (as Arm's) -------------------------------------------------

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) [kg·m²], n × n, symmetric."""
        return self._call["M"](q).reshape(self.n, self.n)  # (symmetric: the column-major order does not matter)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) [N·m]."""
        return self._call["g"](q)

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) [N·m]."""
        return self._call["bias"](q, dq)

    def rigid_body(self) -> FastRigidBody:
        """The controllers' rigid-body terms of this arm, compiled (``arm_control.rigid.RigidBody``'s methods)."""
        return FastRigidBody(self)

    # ---- the flexible arm ----------------------------------------------------------------

    def derivative(self, x: np.ndarray, tau_m: np.ndarray, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """ẋ for x = (q, q̇, θ, θ̇) and the held τ_m, τ_ext [N·m]."""
        return self._call["xdot"](x, tau_m, self._zeros if tau_ext is None else tau_ext, self._p)

    def step(self, x: np.ndarray, tau_m: np.ndarray, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """The state one period Ts later, τ_m and τ_ext held (RK4 in ``substeps``, as ``Arm.step``)."""
        if self._lib is None:
            e = np.zeros(self.n) if tau_ext is None else np.asarray(tau_ext, float)
            return np.array(self._period(np.asarray(x, float), np.asarray(tau_m, float), e), dtype=float).ravel()
        self._x[:] = x
        self._u[:] = tau_m
        if tau_ext is None:
            self._e.fill(0.0)
        else:
            self._e[:] = tau_ext
        px, pu, pe, pp, po = self._ptr
        self._lib.fj_step_many(1, px, pu, pe, pp, 0, self._h, self.params.substeps, po)
        return self._out.copy()

    def step_many(self, x: np.ndarray, tau_m: np.ndarray, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """``step`` of many runs at once: x (runs, 4n), τ_m and τ_ext (runs, n) → (runs, 4n)."""
        x = np.ascontiguousarray(x, dtype=float)
        u = np.ascontiguousarray(np.broadcast_to(tau_m, (len(x), self.n)), dtype=float)
        e = np.zeros_like(u) if tau_ext is None else np.ascontiguousarray(np.broadcast_to(tau_ext, u.shape), float)
        if x.ndim != 2 or x.shape[1] != 4 * self.n:
            raise ParameterError("x", f"an array (runs, {4 * self.n})", f"shape {x.shape}")
        if self._lib is None:
            return np.stack([self.step(xi, ui, ei) for xi, ui, ei in zip(x, u, e, strict=True)])
        out = np.empty_like(x)
        p = self._p  # (one arm: its drive values for every run, stride 0)
        self._lib.fj_step_many(
            len(x),
            x.ctypes.data,
            u.ctypes.data,
            e.ctypes.data,
            p.ctypes.data,
            0,
            self._h,
            self.params.substeps,
            out.ctypes.data,
        )
        return out

    def mpc_fast_periods(
        self, steps: int, x: np.ndarray, ref: np.ndarray, log: np.ndarray, law: np.ndarray, G: np.ndarray
    ) -> int:
        """Up to ``steps`` periods of the loop under MPC-fast in one C call (``ArmRunner``'s flat path).

        Each period as ``ArmMPCFast.compute`` on ``rigid_body()``, the drive's clip, the log row and
        ``step``, in their order of operations; it stops before the first period whose
        unconstrained minimiser U* = G_i z_i leaves joint i's bounds (that period's QP is the
        Python path's). x (4n,) is advanced in place; ref (≥ steps + 1, 3, n) holds the reference
        rows from this period's on; log (≥ steps, 8n + 2) gets ``arm_schema.ARM_LOG``'s rows; law =
        [ω_n², 2ζω_n, γ_rf, K_T, Ts, corrected (1/0), B_d (n), τ_max (n)]; G (n, N_C, 2) each joint's
        gain −H⁻¹F_z. All float64 and C-contiguous (checked). Returns the periods done (0 without
        a compiled library)."""
        n = self.n
        if self._lib is None:
            return 0
        arrays = {"x": (x, (4 * n,)), "law": (law, (6 + 2 * n,))}
        for name, (a, shape) in arrays.items():
            if a.dtype != np.float64 or not a.flags.c_contiguous or a.shape != shape:
                raise ParameterError(name, f"a C-contiguous float64 array of shape {shape}", f"shape {a.shape}")
        if log.ndim != 2 or log.shape[1] != 8 * n + 2:
            raise ParameterError("log", f"rows of {8 * n + 2} columns (arm_schema.ARM_LOG)", f"shape {log.shape}")
        if not (isinstance(steps, int) and 0 <= steps <= len(log) and steps + 1 <= len(ref)):
            limit = min(len(log), len(ref) - 1)
            raise ParameterError("steps", f"an integer in [0, {limit}] (the log's and the reference's rows)", steps)
        for name, a in (("ref", ref), ("log", log), ("G", G)):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ParameterError(name, "a C-contiguous float64 array", a.dtype)
        if ref.shape[1:] != (3, n) or G.shape[0] != n or G.ndim != 3 or G.shape[2] != 2:
            raise ParameterError("G", f"(n={n}, N_C, 2) with ref (rows, 3, {n})", f"{G.shape}, {ref.shape}")
        done: int = self._lib.fj_mpc_fast_run(
            steps,
            x.ctypes.data,
            ref.ctypes.data,
            log.ctypes.data,
            log.shape[1],
            law.ctypes.data,
            G.ctypes.data,
            G.shape[1],
            self._p.ctypes.data,
            self._h,
            self.params.substeps,
        )
        return done

    def energy(self, x: np.ndarray) -> float:
        """Total energy [J]: links' kinetic and potential (gravity), motors' kinetic, springs'."""
        return float(self._call["energy"](x, self._p)[0])

    def clip(self, tau_m_cmd: np.ndarray) -> np.ndarray:
        """The drive's torque: each joint's command clipped to its ±τ_max [N·m]."""
        return np.clip(tau_m_cmd, -self.tau_max, self.tau_max)


def step_arms(arms: list[FastArm], x: np.ndarray, tau_m: np.ndarray, tau_ext: np.ndarray | None = None) -> np.ndarray:
    """One period of many arms at once (a lab's sessions): run i is ``arms[i].step(x[i], τ_m[i], τ_ext[i])``.

    Arms of one URDF, Ts and sub-step count share their library and go through one C call, each
    with its own K, B, D_θ; others (or arms without a compiler) are stepped one by one.
    x (runs, 4n), τ_m and τ_ext (runs, n) → (runs, 4n)."""
    if not arms:
        return np.zeros((0, 0))
    x = np.ascontiguousarray(x, dtype=float)
    u = np.ascontiguousarray(tau_m, dtype=float)
    first = arms[0]
    n = first.n
    same = all(
        a._lib is not None and a._lib is first._lib and a._h == first._h and a.params.substeps == first.params.substeps
        for a in arms
    )
    if x.shape != (len(arms), 4 * n) or u.shape != (len(arms), n) or not same:
        e_rows = [None] * len(arms) if tau_ext is None else list(tau_ext)
        return np.stack([a.step(xi, ui, ei) for a, xi, ui, ei in zip(arms, x, u, e_rows, strict=True)])
    e = np.zeros_like(u) if tau_ext is None else np.ascontiguousarray(tau_ext, dtype=float)
    p = np.ascontiguousarray(np.stack([a._p for a in arms]))
    out = np.empty_like(x)
    first._lib.fj_step_many(
        len(arms),
        x.ctypes.data,
        u.ctypes.data,
        e.ctypes.data,
        p.ctypes.data,
        3 * n,
        first._h,
        first.params.substeps,
        out.ctypes.data,
    )
    return out


__all__ = ["FastArm", "FastRigidBody", "MPCFastLaw", "arm_functions", "step_arms"]
