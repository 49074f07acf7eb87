"""The arm in the lab: its URDF drawing, its payload, its session, and a tab that chooses arm-3.

References are independent of the code under test: Pinocchio's forward kinematics and its
inertia algebra for the drawing and the payload, ``runs.arm_run.ArmRunner`` (the CLI's loop)
for the lab's arm loop.
"""

from __future__ import annotations

import threading
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from _util import pick, wait

from fjmpc_lab.engine.arm import Arm, robot
from fjmpc_lab.engine.arm_urdf import chain, frames, tip
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.session.arm_session import ArmSession, build_arm, col, columns
from fjmpc_lab.session.lab_session import LabSession

pin = pytest.importorskip("pinocchio")
pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")
_wait = partial(wait, timeout=60.0)  # a loaded 2-core machine: generous deadlines


@pytest.mark.parametrize("name", ["arm-2", "arm-3"])
def test_the_drawn_chain_is_pinocchios_kinematics(name: str) -> None:
    """Every joint's frame and the tip, read from the URDF with xml.etree, are where Pinocchio puts them."""
    arm = Arm(robot(name))
    segs = chain(robot(name).urdf)
    assert len(segs) == arm.n
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, arm.n)
        pin.forwardKinematics(arm.model, arm.data, q)
        for (R, p), placement in zip(frames(segs, q), list(arm.data.oMi)[1:], strict=True):
            np.testing.assert_allclose(R, placement.rotation, atol=1e-12)
            np.testing.assert_allclose(p, placement.translation, atol=1e-12)
        last = arm.data.oMi[arm.n]
        np.testing.assert_allclose(tip(segs, q), last.act(segs[-1].tip), atol=1e-12)
    reach = np.linalg.norm(tip(segs, np.zeros(arm.n)))
    assert reach == pytest.approx(sum(s.length for s in segs))  # hanging straight: the links' lengths


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    return pin.Quaternion(wxyz[0], wxyz[1], wxyz[2], wxyz[3]).toRotationMatrix()


def test_the_drawn_arm_is_pinocchios_at_q_theta_and_q_d() -> None:
    """Each link (at q), motor (at θ_vis = q + X(θ − q)) and ghost (at q_d) of the scene's frame,
    and the tip block, where Pinocchio's forward kinematics put those frames."""
    from fjmpc_lab.app.views.arm_scene import arm_poses

    arm = Arm(robot("arm-3"))
    segs = chain(robot("arm-3").urdf)
    rng = np.random.default_rng(11)
    X = 10.0
    for _ in range(4):
        q, theta, q_d = rng.uniform(-1.5, 1.5, 3), rng.uniform(-1.5, 1.5, 3), rng.uniform(-1.5, 1.5, 3)
        quat, pos = arm_poses(segs, q, theta, q_d, X)
        assert quat.shape == (13, 4) and pos.shape == (13, 3)
        at_q = _placements(arm, q)
        at_qd = _placements(arm, q_d)
        for i, s in enumerate(segs):
            np.testing.assert_allclose(_rotation(quat[4 * i]), at_q[i].rotation, atol=1e-12)
            np.testing.assert_allclose(pos[4 * i], at_q[i].act(s.centre), atol=1e-12)
            np.testing.assert_allclose(_rotation(quat[4 * i + 3]), at_qd[i].rotation, atol=1e-12)
            np.testing.assert_allclose(pos[4 * i + 3], at_qd[i].act(s.centre), atol=1e-12)
            q_motor = q.copy()
            q_motor[i] = q[i] + X * (theta[i] - q[i])  # the motor turns its joint's frame, not the parents'
            np.testing.assert_allclose(_rotation(quat[4 * i + 1]), _placements(arm, q_motor)[i].rotation, atol=1e-12)
            np.testing.assert_allclose(pos[4 * i + 2], at_q[i].translation, atol=1e-12)  # the hub at the joint
        np.testing.assert_allclose(pos[-1], at_q[-1].act(segs[-1].tip), atol=1e-12)


def _placements(arm: Arm, q: np.ndarray) -> list:
    pin.forwardKinematics(arm.model, arm.data, q)
    return [pin.SE3(m) for m in list(arm.data.oMi)[1:]]


def test_a_payload_is_a_point_mass_at_the_tip(tmp_path) -> None:  # noqa: ANN001
    """The payload URDF's M(q) and g(q) are Pinocchio's with a point-mass inertia added at the tip."""
    params = robot("arm-3")
    loaded = build_arm(params, 1.5, tmp_path / "p.urdf")
    ref = Arm(params)
    j = ref.model.njoints - 1
    ref.model.inertias[j] = ref.model.inertias[j] + pin.Inertia(1.5, chain(params.urdf)[-1].tip, np.zeros((3, 3)))
    ref.data = ref.model.createData()
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, 3)
        np.testing.assert_allclose(loaded.mass_matrix(q), ref.mass_matrix(q), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(loaded.gravity(q), ref.gravity(q), rtol=1e-10, atol=1e-10)
    assert not np.allclose(Arm(params).mass_matrix(q), ref.mass_matrix(q))  # (the payload does show)


def test_the_lab_arm_loop_in_c_is_its_python_loop_with_bounds_active(monkeypatch: pytest.MonkeyPatch) -> None:
    """MPC-fast's periods in C (``FastArm.mpc_fast_periods``) and the periods whose QP has a bound
    active in Python give the log of the Python loop alone, bit for bit, in any chunking."""
    from fjmpc_lab.session import arm_session as mod

    can = mod.can_run_flat

    def run(flat: bool) -> ArmSession:
        monkeypatch.setattr(mod, "can_run_flat", can if flat else (lambda ctl, arm: False))
        s = ArmSession("arm-3", "mpc-fast", "step")
        s.set_value("tau_max.2", 8.0)  # the elbow's drive saturates on the step: its QP's bounds are active
        s.set_value("amplitude.3", 0.5)
        for chunk in (17, 300, 83, 600):
            s.step(chunk)
        return s

    python = run(False)
    compiled = run(True)
    assert python.flat_periods == 0 and 0 < compiled.flat_periods < 1000  # both paths ran
    np.testing.assert_array_equal(compiled.history.last()[:, :-1], python.history.last()[:, :-1])  # (not QP times)
    np.testing.assert_array_equal(compiled.x, python.x)


def test_the_lab_arm_loop_is_the_cli_runners() -> None:
    """1200 steps of MPC-fast on arm-3's septic (from 0.5 s) in the lab's loop are ArmRunner's, to rounding."""
    from fjmpc_lab.engine.arm_reference import make_arm_reference
    from fjmpc_lab.runs.arm_run import ArmRunner

    s = ArmSession("arm-3", "mpc-fast", "septic")
    for chunk in (17, 200, 83, 200, 700):  # any chunking of the scheduler's
        s.step(chunk)
    runner = ArmRunner("arm-3", "mpc-fast", reference=make_arm_reference("septic", 3, amplitude=s.amplitudes))
    runner.step(1200)
    log = s.history.last()
    from fjmpc_lab.engine.arm_schema import ARM_LOG, blocks

    b = blocks(ARM_LOG, 3)
    ref_rows = runner.rows()
    for name in ("q", "theta", "tau_m", "tau_m_cmd", "tau_m_slow", "tau_m_fast"):
        mine = log[:, [col(name, i) for i in (1, 2, 3)]]
        np.testing.assert_allclose(mine, ref_rows[:, b[name]], rtol=1e-9, atol=1e-12, err_msg=name)
    assert np.ptp(log[:, col("q", 2)]) > 0.05  # the elbow moved along its septic


def _zero(name, arm, gains):  # noqa: ANN001, ANN202 (a stand-in controller: no torque)
    from fjmpc_lab.engine.arm_control.base import ArmOutput

    class Zero:
        preview = 0

        def compute(self, y, r):  # noqa: ANN001, ANN202
            z = np.zeros(arm.n)
            return ArmOutput(z, z, z, 0.0, 0)

    return Zero()


def test_bad_values_are_refused_in_one_line_and_change_nothing() -> None:
    s = ArmSession("arm-2", "motor-pd", factory=_zero, controllers=("motor-pd",))
    cases = {
        ("K.2", 5.0): ("K.2", "[10, 3000]"),
        ("K.3", 100.0): ("K.3", "[1, 2]"),  # arm-2 has two joints
        ("B.1", float("nan")): ("B.1", "[0.05, 5]"),
        ("tau_max.1", "100"): ("tau_max.1", "[1, 400]"),
        ("payload", -1.0): ("payload", "[0, 5]"),
        ("payload", True): ("payload", "[0, 5]"),
        ("payload", 0.05): ("payload", "steps of 0.1"),  # (each payload is a plant compiled anew)
        ("amplitude.2", 9.0): ("amplitude.2", "[-1.5, 1.5]"),
        ("controller", "mpc-full"): ("controller", "motor-pd"),
        ("plot_joint", 3): ("plot_joint", "[1, 2]"),
        ("K.0", 100.0): ("K.0", "[1, 2]"),
        ("gain", 1.0): ("gain", "K.i"),
    }
    before = (s.params, s.payload, list(s.amplitudes), s.version)
    for (name, value), (named, allowed) in cases.items():
        with pytest.raises(ParameterError) as err:
            s.set_value(name, value)
        text = str(err.value)
        assert "\n" not in text and f"'{named}'" in text and allowed in text, text
    assert (s.params, s.payload, list(s.amplitudes), s.version) == before
    s.set_value("K.2", 500.0)
    assert s.params.K == (362.0, 500.0) and s.arm.K[1] == 500.0
    s.close()


def test_the_robot_switch_steps_the_arm_then_the_joint_again() -> None:
    """An arm replaces the joint in the scheduler's calls, in the tab's share; back to joint, the joint steps."""
    s = LabSession()
    s.run_steps(50, None)
    k_joint = s.clock()
    s.set_robot("arm-2", controller="motor-pd", factory=_zero, controllers=("motor-pd",))
    arm = s.arm
    assert arm is not None and s.robot == "arm-2" and s.batch_key() is None
    arm._wall0 -= 0.2  # 0.2 s of wall time due
    assert s.due_steps(None, 100) == 100  # the share asked of the arm
    assert s.run_steps(100, None) == 100 and arm.k == 100 and s.clock() == k_joint
    assert len(arm.history) == 100 and arm.history.last().shape[1] == len(columns(2))
    with pytest.raises(ParameterError, match="'robot'.*not on the arm yet"):
        s.set_compare(("sp",))
    with pytest.raises(ParameterError, match="'robot'.*not on the arm yet"):
        s.start_script(1.0, None, lambda done: None)
    with pytest.raises(ParameterError, match="'robot' must be one of joint, arm-2, arm-3"):
        s.set_robot("arm-9")
    s.set_robot("joint")
    assert s.arm is None and arm.closed and arm.due_steps(None, 10) == 0
    s._wall0 -= 0.05
    assert s.run_steps(20, None) > 0 and s.clock() > k_joint


def test_a_tab_chooses_arm_3_runs_refuses_a_bad_joint_value_and_is_freed(lab_server) -> None:  # noqa: ANN001
    """Over the real websocket: arm-3 runs in the scheduler, the plotted joint's rows advance, the
    scene and plots are sent; a bad K of joint 2 is refused in one line; the closed tab leaves nothing."""
    from fjmpc_lab.devtools.rawclient import RawClient

    warm = RawClient(lab_server.port)  # the server's first tab starts its shared workers and map process
    _wait(lambda: lab_server.labs)
    first = next(iter(lab_server.labs.values()))
    _wait(lambda: "p99" in first.analysis._feas_md.content, timeout=300.0, step=0.1)
    warm.close()
    _wait(lambda: not lab_server.labs)
    threads = {t.name for t in threading.enumerate()}
    before = set(lab_server.labs)
    rc = RawClient(lab_server.port)
    _wait(lambda: set(lab_server.labs) - before)
    (cid,) = set(lab_server.labs) - before
    lab = lab_server.labs[cid]
    pick(rc, lab.arm.robot, "arm-3")
    _wait(lambda: lab.arm.active() and lab.arm.folder.visible)
    arm = lab.session.arm
    assert arm is not None and arm.n == 3 and lab.arm.folder.visible
    assert not any(f.visible for f in lab.panel.folders)  # the joint's folders are hidden
    _wait(lambda: arm.k > 700)  # (the septic starts at 0.5 s)
    rows = arm.history.last()
    assert np.all(np.diff(rows[:, 0]) > 0) and np.ptp(rows[:, col("q_d", 2)]) > 0  # joint 2 follows its septic
    view = lab.arm._view
    assert view is not None
    _wait(lambda: view[2].pushes > 2 and view[1].pushes > 2)  # plots and scene frames sent
    assert "Joint 2" in view[2].which.content
    # the eigenvalues of the arm linearised where it is, off the loop on the tab's worker
    _wait(lambda: "min|fast| / max|slow|" in view[2].eigen.content)
    # a bad per-joint value: refused by the gate in one line, the session unchanged and still running
    n = len(lab.panel.refused)
    pick(rc, lab.arm.inputs["K.2"], 1e6)
    _wait(lambda: len(lab.panel.refused) > n)
    text = lab.panel.refused[-1]
    assert "'K.2'" in text and "[10, 3000]" in text and "\n" not in text
    assert arm.params.K[1] == 362.0
    k = arm.k
    _wait(lambda: arm.k > k + 50)
    # a good one goes through
    pick(rc, lab.arm.inputs["tau_max.3"], 15.0)
    pick(rc, lab.arm.inputs["payload"], 0.5)
    _wait(lambda: arm.params.tau_max[2] == 15.0 and arm.payload == 0.5)
    # a push on the tip: the wrist receives it from the next period on; a bad one is refused
    pick(rc, lab.arm.inputs["push"], 3.0)
    _wait(lambda: (row := arm.newest()) is not None and row[col("tau_ext", 3)] == pytest.approx(3.0, rel=1e-12))
    n = len(lab.panel.refused)
    pick(rc, lab.arm.inputs["push"], 1e6)
    _wait(lambda: len(lab.panel.refused) > n)
    assert "'push'" in lab.panel.refused[-1] and arm.push == 3.0
    rc.close()
    _wait(lambda: cid not in lab_server.labs and lab not in lab_server.scheduler.labs())
    _wait(lambda: arm.closed and lab.session.arm is None and cid not in lab_server.gate._inputs)
    assert not Path(arm._tmp.name).exists()  # the payload URDFs' folder went with it
    try:
        _wait(lambda: {t.name for t in threading.enumerate()} <= threads, timeout=60.0)
    except AssertionError:
        raise AssertionError(f"threads left: {sorted({t.name for t in threading.enumerate()} - threads)}") from None


def test_the_labs_strike_is_the_same_in_its_c_loop_and_in_python_and_is_the_runners(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The pendulum released in the lab's arm loop: its pulse's periods (in Python, with τ_ext) and
    the rest (MPC-fast in C) give the log of the Python loop alone; τ_ext is ArmRunner's for the
    same strike, and only in the pulse's periods."""
    from fjmpc_lab.engine.arm_strike import ArmStrike
    from fjmpc_lab.runs.arm_run import ArmRunner
    from fjmpc_lab.session import arm_session as mod

    can = mod.can_run_flat

    def run(flat: bool) -> ArmSession:
        monkeypatch.setattr(mod, "can_run_flat", can if flat else (lambda ctl, arm: False))
        s = ArmSession("arm-3", "mpc-fast", "hold")
        s.step(150)
        t_impact = s.release_pendulum()
        assert s.pendulum_release_t == pytest.approx(0.15) and t_impact == pytest.approx(0.15 + s.pendulum.swing_time)
        for chunk in (17, 300, 83, 400):
            s.step(chunk)
        return s

    python, compiled = run(False), run(True)
    assert python.flat_periods == 0 and compiled.flat_periods > 900
    np.testing.assert_array_equal(compiled.history.last()[:, :-1], python.history.last()[:, :-1])
    log = compiled.history.last()
    ext = log[:, [col("tau_ext", i) for i in (1, 2, 3)]]
    on = np.nonzero(ext.any(axis=1))[0]
    t_impact = compiled.strike.strike.t_impact
    assert on[0] == int(t_impact / 1e-3) and len(on) == 11  # 10 ms of contact over 11 periods
    assert (ext[on, 2] > 0).all() and compiled.strike.P > 0
    assert np.abs(log[:, col("q", 3)]).max() > 0.02  # the wrist was struck
    # ArmRunner (the CLI's loop) with the same strike, hanging at rest: the same τ_ext, to rounding
    from fjmpc_lab.engine.arm_reference import make_arm_reference

    runner = ArmRunner("arm-3", "mpc-fast", disturbance=ArmStrike(compiled.pendulum).released_at(0.15))
    runner.reference = make_arm_reference("hold", 3, amplitude=compiled.amplitudes)
    runner.reset()
    runner.step(len(log))
    np.testing.assert_allclose(ext, runner.trajectory().joint("tau_ext"), rtol=1e-9, atol=1e-9)
    # reset: the pendulum hangs aside again, nothing strikes
    compiled.reset()
    assert compiled.strike is None and compiled.pendulum_release_t is None


def test_the_drawn_pendulum_hangs_aside_then_swings_into_the_last_links_far_end() -> None:
    from fjmpc_lab.app.views.arm_scene import BOB, ArmScene
    from fjmpc_lab.engine.arm_urdf import tip as tip_of

    class _Handle:
        def __init__(self) -> None:
            self.props: dict = {}

        def remove(self) -> None:
            pass

    class _Scene:
        def __getattr__(self, name: str):  # noqa: ANN204 (add_box, add_label, add_batched_meshes_simple …)
            return lambda *a, **k: _Handle()

    class _Camera:
        position = look_at = None

    class _Client:
        scene, camera = _Scene(), _Camera()

    segs = chain(robot("arm-3").urdf)
    import fjmpc_lab.app.views.arm_scene as scene_mod

    pushed: list[dict] = []
    orig = scene_mod.push
    scene_mod.push = lambda handle, **props: pushed.append(props)
    try:
        sc = ArmScene(_Client(), segs)
        q = np.array([0.1, -0.2, 0.15])
        quat, pos = sc.poses(q, q, q, 10.0)
        t_release = 1.0
        # held aside at φ₀ = 0.6 on the +x side, its pivot above the tip
        _, held, pivot, phi = sc.pendulum(quat[-1], pos[-1], 0.5, None, 0.6)
        assert phi == pytest.approx(0.6) and held[1][0] > pos[-1][0] + 0.2
        # let go: at the swing time the bob is at the bottom, beside the tip (touching the link's side)
        from fjmpc_lab.engine.disturbances import PendulumImpact

        T = PendulumImpact().swing_time
        _, at, pivot2, phi = sc.pendulum(quat[-1], pos[-1], t_release + T, t_release, 0.6)
        assert phi == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(pivot2, pivot)  # the pivot stays where it was let go from
        tip_world = tip_of(segs, q) + scene_mod.MOUNT
        np.testing.assert_allclose(pos[-1], tip_world, atol=1e-12)
        gap = at[1] - tip_world
        assert abs(gap[2]) < 1e-9 and gap[0] == pytest.approx(0.5 * BOB + segs[-1].radius, rel=1e-9)
        sc.update(q, q, q, 10.0, 0.0, (t_release + T, t_release, 0.6))
        assert pushed[-1]["batched_positions"].shape == (4 * 3 + 3, 3)  # links' parts, the block, rod and bob
    finally:
        scene_mod.push = orig


def test_the_labs_strike_with_the_pendulum_a_body_and_a_bad_form_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    from fjmpc_lab.engine.arm_strike import CAUGHT, ArmCollision
    from fjmpc_lab.session import arm_session as mod
    from fjmpc_lab.session.arm_session import pendulum_phi

    can = mod.can_run_flat

    def run(flat: bool) -> ArmSession:
        monkeypatch.setattr(mod, "can_run_flat", can if flat else (lambda ctl, arm: False))
        s = ArmSession("arm-3", "mpc-fast", "hold")
        s.set_value("strike_form", "collision")
        s.step(100)
        s.release_pendulum()
        s.step(200)
        assert pendulum_phi(s) is not None and 0.0 < pendulum_phi(s) < s.pendulum.release_angle  # swinging
        for chunk in (300, 83, 400):
            s.step(chunk)
        return s

    python, compiled = run(False), run(True)
    assert isinstance(compiled.strike, ArmCollision) and compiled.strike.phase == CAUGHT
    assert pendulum_phi(compiled) is None and compiled.flat_periods > 500
    np.testing.assert_array_equal(compiled.history.last()[:, :-1], python.history.last()[:, :-1])
    ext = compiled.history.last()[:, col("tau_ext", 3)]
    assert ext.max() > 1.0 and 5 <= np.count_nonzero(ext) <= 30
    with pytest.raises(ParameterError) as info:
        compiled.set_value("strike_form", "hammer")
    assert info.value.name == "strike_form" and compiled.strike_form == "collision"


def test_the_labs_push_is_the_runners_in_its_c_loop_and_in_python_one_thing_at_a_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """*Push at the tip* from t = 0.15 s: the last joint receives τ_push every period from then on
    (its lever is r at every q), the log is the Python loop's in the C loop's periods around it, and
    τ_ext is ArmRunner's for the same push; 0 ends it; the pendulum and the push wait for each other."""
    from fjmpc_lab.engine.arm_push import ArmPush, PushOnArm
    from fjmpc_lab.engine.environment import Push
    from fjmpc_lab.runs.arm_run import ArmRunner
    from fjmpc_lab.session import arm_session as mod

    can = mod.can_run_flat

    def run(flat: bool) -> ArmSession:
        monkeypatch.setattr(mod, "can_run_flat", can if flat else (lambda ctl, arm: False))
        s = ArmSession("arm-3", "mpc-fast", "hold")
        s.step(150)
        s.set_value("push", 2.0)
        for chunk in (17, 300, 83):
            s.step(chunk)
        s.set_value("push", 0.0)
        s.step(250)
        return s

    python, compiled = run(False), run(True)
    assert python.flat_periods == 0 and compiled.flat_periods >= 150
    np.testing.assert_array_equal(compiled.history.last()[:, :-1], python.history.last()[:, :-1])
    log = compiled.history.last()
    ext = log[:, [col("tau_ext", i) for i in (1, 2, 3)]]
    on = np.nonzero(ext.any(axis=1))[0]
    assert on[0] == 150 and on[-1] == 549 and len(on) == 400  # from the push until it was set to 0
    np.testing.assert_allclose(ext[on, 2], 2.0, rtol=1e-12)
    assert np.abs(log[:, col("q", 3)]).max() > 0.02  # the wrist yields
    runner = ArmRunner("arm-3", "mpc-fast", disturbance=ArmPush(Push(2.0, 0.15, 0.55)))
    from fjmpc_lab.engine.arm_reference import make_arm_reference

    runner.reference = make_arm_reference("hold", 3, amplitude=compiled.amplitudes)
    runner.reset()
    runner.step(len(log))
    np.testing.assert_allclose(ext, runner.trajectory().joint("tau_ext"), rtol=1e-9, atol=1e-9)
    # one thing on the link at a time, each refused in one line naming the push
    s = compiled
    s.set_value("push", 1.0)
    assert isinstance(s.strike, PushOnArm) and s.value("push") == 1.0
    with pytest.raises(ParameterError) as info:
        s.release_pendulum()
    assert info.value.name == "push" and s.pendulum_release_t is None
    s.set_value("push", 0.0)
    assert s.strike is None
    s.release_pendulum()
    with pytest.raises(ParameterError) as info:
        s.set_value("push", 1.0)
    assert info.value.name == "push" and s.value("push") == 0.0 and s.strike is not None
    with pytest.raises(ParameterError) as info:
        s.set_value("push", 1e6)
    assert info.value.name == "push" and "[-50, 50]" in str(info.value)
    s.reset()
    assert s.value("push") == 0.0 and s.strike is None
