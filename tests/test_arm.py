"""The n-joint arm's plant against independent references: the 2-link closed form of M(q),
scipy's DOP853, conservation of energy, and the single joint as its n = 1 case."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjmpc_lab.engine.arm import ROBOTS, Arm, ArmParams, robot
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.plant import Plant
from fjmpc_lab.errors import ParameterError

G = 9.81  # Pinocchio's default |g| [m/s²]


def _rods(name: str) -> list[tuple[float, float, float]]:
    """(mass [kg], length [m], inertia about the COM and the joint axis [kg·m²]) of each link, read
    from the URDF itself, so the closed form below shares no code with Pinocchio's parser."""
    root = ET.parse(ROBOTS[name].urdf).getroot()
    joints = root.findall("joint")
    out = []
    for i, link in enumerate(root.findall("link")[1:]):
        inertial = link.find("inertial")
        m = float(inertial.find("mass").get("value"))
        lc = -float(inertial.find("origin").get("xyz").split()[2])
        nxt = joints[i + 1] if i + 1 < len(joints) else None
        length = -float(nxt.find("origin").get("xyz").split()[2]) if nxt is not None else 2 * lc
        out.append((m, length, float(inertial.find("inertia").get("iyy"))))
    return out


def _two_link_M(q2: float) -> np.ndarray:
    """M(q) of a planar 2-link arm of rods (COMs at half length): the textbook closed form."""
    (m1, l1, I1), (m2, l2, I2) = _rods("arm-2")
    c1, c2 = l1 / 2, l2 / 2
    m11 = I1 + I2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * math.cos(q2))
    m12 = I2 + m2 * (c2**2 + l1 * c2 * math.cos(q2))
    return np.array([[m11, m12], [m12, I2 + m2 * c2**2]])


def _two_link_g(q: np.ndarray) -> np.ndarray:
    """g(q) of the hanging 2-link arm: the gradient of V = −g (m1 c1 cos q1 + m2 (l1 cos q1 + c2 cos(q1 + q2)))."""
    (m1, l1, _), (m2, l2, _) = _rods("arm-2")
    c1, c2 = l1 / 2, l2 / 2
    s1, s12 = math.sin(q[0]), math.sin(q[0] + q[1])
    return G * np.array([m1 * c1 * s1 + m2 * (l1 * s1 + c2 * s12), m2 * c2 * s12])


def test_pinocchio_s_mass_matrix_and_gravity_are_the_two_link_closed_form() -> None:
    arm = Arm(robot("arm-2"))
    rng = np.random.default_rng(1)
    for q in rng.uniform(-math.pi, math.pi, size=(20, 2)):
        M = arm.mass_matrix(q)
        assert np.allclose(M, M.T, rtol=0, atol=0) and np.all(np.linalg.eigvalsh(M) > 0)
        assert np.allclose(M, _two_link_M(q[1]), rtol=1e-12, atol=1e-12)
        assert np.allclose(arm.gravity(q), _two_link_g(q), rtol=1e-12, atol=1e-12)


def test_coriolis_is_the_christoffel_form_of_the_closed_form() -> None:
    """C(q, q̇)q̇ of the 2-link arm: h = −m2 l1 c2 sin q2, C q̇ = (h(2 q̇1 q̇2 + q̇2²), −h q̇1²)."""
    arm = Arm(robot("arm-2"))
    (_, l1, _), (m2, l2, _) = _rods("arm-2")
    rng = np.random.default_rng(2)
    for q, dq in zip(rng.uniform(-3, 3, (10, 2)), rng.uniform(-4, 4, (10, 2)), strict=True):
        h = -m2 * l1 * (l2 / 2) * math.sin(q[1])
        Cdq = np.array([h * (2 * dq[0] * dq[1] + dq[1] ** 2), -h * dq[0] ** 2])
        assert np.allclose(arm.bias(q, dq), Cdq + _two_link_g(q), rtol=1e-12, atol=1e-12)


def _x0(n: int) -> np.ndarray:
    """A swinging start: links away from rest, springs deflected, motors moving [rad, rad/s]."""
    q = np.linspace(0.4, -0.3, n)
    return np.concatenate((q, np.linspace(0.5, -0.5, n), q + 0.02, np.linspace(-1.0, 1.0, n)))


@pytest.mark.parametrize("name", ["arm-2", "arm-3"])
def test_rk4_over_periods_follows_dop853(name: str) -> None:
    """1 s of the arm with a held, per-period changing τ_m: RK4 (4 sub-steps a period) against
    DOP853 at rtol 1e-12 on each period, from the same state."""
    arm = Arm(robot(name))
    n, Ts = arm.n, arm.params.Ts
    x = y = _x0(n)
    for k in range(1000):
        tau_m = 5.0 * np.sin(2 * math.pi * (k * Ts) * np.arange(1, n + 1)) + arm.gravity(x[:n])
        x = arm.step(x, tau_m)
        sol = solve_ivp(
            lambda _t, s, u=tau_m: arm.derivative(s, u), (0.0, Ts), y, method="DOP853", rtol=1e-12, atol=1e-12
        )
        y = sol.y[:, -1]
    assert np.max(np.abs(x - y)) < 1e-7, np.max(np.abs(x - y))  # RK4's h⁴ error at h = 0.1 ms
    assert np.max(np.abs(x[:n] - _x0(n)[:n])) > 0.1  # it moved: the comparison is not of a rest state


@pytest.mark.parametrize("name", ["arm-2", "arm-3"])
def test_energy_is_conserved_without_friction_or_control(name: str) -> None:
    """τ_m = 0, no friction: links, motors, springs and gravity keep their total over 10 s to 1e-8."""
    arm = Arm(robot(name))
    x = _x0(arm.n)
    e0 = arm.energy(x)
    drift = 0.0
    for _ in range(10_000):
        x = arm.step(x, np.zeros(arm.n))
        drift = max(drift, abs(arm.energy(x) - e0) / abs(e0))
    assert drift <= 1e-8, drift
    assert np.max(np.abs(x[arm.n : 2 * arm.n])) > 0.1  # still swinging: energy moved between its parts


def test_the_one_link_arm_is_the_single_joint_with_gravity() -> None:
    """arm-1 is eqs. (1)-(2) for n = 1: M = the rod's inertia about the joint, mgl = m g l/2.
    Stepped from the same state with the same τ_m, it equals the lab's Plant with that mgl."""
    ((m, length, I_c),) = _rods("arm-1")
    arm = Arm(robot("arm-1"))
    M = I_c + m * (length / 2) ** 2
    assert arm.mass_matrix(np.zeros(1))[0, 0] == pytest.approx(M, rel=1e-14)
    joint = JointParams(M=M, B=0.598, K=362.0, mgl=m * G * length / 2)
    plant = Plant(joint, substeps=arm.params.substeps)
    x, y = np.array([0.3, 0.0, 0.31, 0.0]), (0.3, 0.0, 0.31, 0.0)
    for k in range(2000):
        u = 20.0 * math.sin(k * 1e-3 * 7.0)
        x = arm.step(x, np.array([u]))
        y = plant.step(y, u)
    assert np.max(np.abs(x - np.array(y))) < 1e-10


def test_bad_arm_values_and_files_are_refused_in_one_line(tmp_path) -> None:  # noqa: ANN001
    with pytest.raises(ParameterError, match="robot.*arm-2"):
        robot("arm-9")
    good = robot("arm-2")
    for kwargs, name in (
        ({"B": (0.598,)}, "'B' must be 2 values, one per joint"),
        ({"B": (0.598, -1.0)}, r"B\[1\]"),
        ({"tau_max": (100.0, float("nan"))}, r"tau_max\[1\]"),
        ({"d_theta": (0.0, -0.1)}, r"d_theta\[1\]"),
    ):
        with pytest.raises(ParameterError, match=name) as err:
            ArmParams(good.urdf, **{"K": good.K, "B": good.B, "tau_max": good.tau_max, **kwargs})
        assert "\n" not in str(err.value)
    with pytest.raises(ParameterError, match="urdf.*existing"):
        Arm(ArmParams(tmp_path / "none.urdf", good.K, good.B, good.tau_max))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ParameterError, match="urdf") as err:
        Arm(ArmParams(broken, good.K, good.B, good.tau_max))
    assert "\n" not in str(err.value)
    with pytest.raises(ParameterError, match="urdf.*3 revolute"):
        Arm(ArmParams(good.urdf, (362.0,) * 3, (0.5,) * 3, (100.0,) * 3))
