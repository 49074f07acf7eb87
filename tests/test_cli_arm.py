"""``fjmpc-lab run/compare --robot arm-N``: the CSV is the run's, bad input one line naming the parameter."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from fjmpc_lab.cli import main  # noqa: E402
from fjmpc_lab.engine.arm_schema import ARM_CSV, columns  # noqa: E402
from fjmpc_lab.runs.arm_run import ArmRunner  # noqa: E402
from fjmpc_lab.runs.arm_setup import arm_setup  # noqa: E402


def test_run_writes_the_arms_csv_the_runner_computes(tmp_path, capsys) -> None:  # noqa: ANN001
    out = tmp_path / "arm.csv"
    args = ["run", "--robot", "arm-3", "--controller", "sp", "--reference", "septic", "--duration", "1.6"]
    assert main([*args, "--set", "amplitude.2=-0.1", "K.3=50", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "sp on septic (arm-3, 3 joints): 1600 steps" in text and "joint 3:" in text
    header = out.read_text().splitlines()[0].split(",")
    assert tuple(header) == columns(ARM_CSV, 3)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    # the same run through the Python API, from the same settings
    setup = arm_setup("arm-3", "sp", "septic", settings={"amplitude.2": -0.1, "K.3": 50.0})
    assert setup.params.K == (362.0, 362.0, 50.0) and setup.amplitude == (0.26, -0.1, 0.26)
    run = ArmRunner(setup.params, "sp")
    run.reference = setup.make_reference(run.arm)
    run.reset()
    run.step(1600)
    want = run.trajectory().data
    keep = [i for i, c in enumerate(header) if c != "qp_solve_s"]  # (a wall time)
    np.testing.assert_allclose(data[:, keep], want[:, keep], rtol=1e-9, atol=1e-12)
    assert data[-1, header.index("q_d_2")] == pytest.approx(-0.1)


def test_run_with_the_strike_writes_tau_ext_per_joint_as_the_runner_computes(tmp_path, capsys) -> None:  # noqa: ANN001
    from fjmpc_lab.engine.arm_strike import ArmStrike
    from fjmpc_lab.engine.disturbances import PendulumImpact

    out = tmp_path / "F.csv"
    args = ["run", "--robot", "arm-3", "--controller", "mpc-fast", "--disturbance", "impact", "--duration", "1"]
    assert main([*args, "--set", "m_p=2", "strike_point=0.1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "strike at 0.1 m on the last link: P = " in text and "m_eff = " in text
    header = out.read_text().splitlines()[0].split(",")
    assert tuple(header) == columns(ARM_CSV, 3) and "tau_ext_3" in header
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    ext = data[:, [header.index(f"tau_ext_{i}") for i in (1, 2, 3)]]
    assert np.nonzero(ext.any(axis=1))[0].tolist() == list(range(500, 510))  # the default t_impact = 0.5 s
    run = ArmRunner("arm-3", "mpc-fast", disturbance=ArmStrike(PendulumImpact(m_p=2.0), 0.1))
    run.step(1000)
    keep = [i for i, c in enumerate(header) if c != "qp_solve_s"]
    np.testing.assert_allclose(data[:, keep], run.trajectory().data[:, keep], rtol=1e-9, atol=1e-12)


def test_run_with_the_pendulum_a_body_is_the_runners(tmp_path, capsys) -> None:  # noqa: ANN001
    from fjmpc_lab.engine.arm_strike import ArmStrike
    from fjmpc_lab.engine.disturbances import PendulumImpact

    out = tmp_path / "C.csv"
    args = ["run", "--robot", "arm-2", "--controller", "sp", "--disturbance", "impact", "--duration", "0.8"]
    assert main([*args, "--set", "strike_form=collision", "restitution=0.8", "--out", str(out)]) == 0
    assert "strike at 0.4 m on the last link (the pendulum a body" in capsys.readouterr().out
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    run = ArmRunner("arm-2", "sp", disturbance=ArmStrike(PendulumImpact(restitution=0.8), form="collision"))
    run.step(800)
    want = run.trajectory()
    header = out.read_text().splitlines()[0].split(",")
    keep = [i for i, c in enumerate(header) if c != "qp_solve_s"]
    np.testing.assert_allclose(data[:, keep], want.data[:, keep], rtol=1e-9, atol=1e-12)
    assert np.abs(want.joint("tau_ext")).max() > 1.0


def test_compare_strikes_every_controller_with_the_same_pendulum(tmp_path, capsys) -> None:  # noqa: ANN001
    args = ["compare", "--robot", "arm-3", "--disturbance", "impact", "--duration", "0.7", "--out", str(tmp_path)]
    assert main([*args, "--controllers", "motor-pd,mpc-fast"]) == 0
    assert "with a pendulum strike on the last link at t = 0.5 s" in capsys.readouterr().out
    for name in ("motor-pd", "mpc-fast"):
        path = tmp_path / f"arm-3_chirp_{name}.csv"
        header = path.read_text().splitlines()[0].split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1)
        assert np.abs(data[:, header.index("tau_ext_3")]).max() > 1.0


def test_compare_runs_every_arm_controller(tmp_path, capsys) -> None:  # noqa: ANN001
    args = ["compare", "--robot", "arm-2", "--reference", "step", "--duration", "0.2", "--out", str(tmp_path)]
    assert main([*args, "--controllers", "motor-pd,sp"]) == 0
    text = capsys.readouterr().out
    assert "rmse q_2" in text and "motor-pd" in text and "sp " in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm-2_step_motor-pd.csv", "arm-2_step_sp.csv"]


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["run", "--robot", "arm-7"], "robot"),
        (["run", "--robot", "arm-3", "--set", "tau_max.4=10"], "tau_max.4"),
        (["run", "--robot", "arm-3", "--set", "B.0=1"], "B.0"),
        (["run", "--robot", "arm-2", "--set", "K.1=-5"], "K.1"),
        (["run", "--robot", "arm-2", "--set", "amplitude=0.1,0.2,0.3"], "amplitude"),
        (["run", "--robot", "arm-2", "--set", "mgl=1"], "--set"),
        (["run", "--robot", "arm-2", "--controller", "lqr"], "controller"),
        (["run", "--robot", "arm-2", "--reference", "zigzag"], "reference"),
        (["run", "--robot", "arm-2", "--realism", "hardware"], "--realism"),
        (["run", "--robot", "arm-2", "--disturbance", "wall"], "--disturbance"),
        (["run", "--robot", "arm-2", "--disturbance", "impact", "--set", "tau_push=2"], "--disturbance"),
        (["run", "--robot", "arm-2", "--disturbance", "push", "--set", "push_point=0.5"], "push_point"),
        (["run", "--robot", "arm-2", "--disturbance", "push", "--set", "t_release=0.1"], "t_release"),
        (["compare", "--robot", "arm-2", "--disturbance", "wall"], "--disturbance"),
        (["run", "--robot", "arm-2", "--set", "m_p=2"], "--disturbance"),
        (["run", "--robot", "arm-2", "--disturbance", "impact", "--set", "strike_point=-1"], "strike_point"),
        (["run", "--robot", "arm-3", "--disturbance", "impact", "--set", "strike_point=0.2"], "strike_point"),  # 0.15 m
        (["run", "--robot", "arm-2", "--disturbance", "impact", "--set", "restitution=2"], "restitution"),
        (["run", "--robot", "arm-2", "--disturbance", "impact", "--set", "strike_form=hammer"], "strike_form"),
        (["run", "--urdf", "x.urdf"], "--urdf"),
        (["compare", "--robot", "arm-2", "--controllers", "sp,lqr"], "--controllers"),
        (["compare", "--robot", "arm-2", "--repeat"], "--repeat"),
    ],
)
def test_bad_arm_input_is_one_line_naming_the_parameter(args: list[str], name: str, capsys) -> None:  # noqa: ANN001
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"parameter '{name}'" in err, err
    assert "Traceback" not in err


def test_a_missing_or_broken_urdf_is_one_line(tmp_path, capsys) -> None:  # noqa: ANN001
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")  # cut off
    for path in (tmp_path / "missing.urdf", broken):
        assert main(["run", "--robot", "arm-2", "--urdf", str(path), "--duration", "0.01"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "parameter 'urdf'" in err, err
    # a URDF of another arm: its joints do not match the robot's per-joint values
    from fjmpc_lab.engine.arm import robot

    assert main(["run", "--robot", "arm-2", "--urdf", str(robot("arm-3").urdf), "--duration", "0.01"]) == 2
    assert "parameter 'urdf'" in capsys.readouterr().err


def test_reproduce_arm_writes_the_table_and_the_qp_figure(tmp_path, capsys, monkeypatch) -> None:  # noqa: ANN001
    import csv

    from fjmpc_lab.analysis import arm_reproduce
    from fjmpc_lab.engine.arm_control.registry import ARM_CONTROLLERS

    monkeypatch.setattr(arm_reproduce, "NS", (1, 2))  # a smaller grid: the files' form is what is checked
    monkeypatch.setattr(arm_reproduce, "N_CS", (3,))
    monkeypatch.setattr(arm_reproduce, "QP_RUN_S", 0.05)
    assert main(["reproduce", "arm", "--out", str(tmp_path), "--quiet"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["arm_qp.csv", "arm_qp.png", "arm_table.csv", "arm_table.png"]
    table = list(csv.DictReader((tmp_path / "arm_table.csv").open()))
    assert [r["controller"] for r in table] == list(ARM_CONTROLLERS)
    from fjmpc_lab.runs.arm_run import simulate_arm

    sp = simulate_arm("arm-3", "sp", "septic").metrics  # the table's row is the run's
    row = next(r for r in table if r["controller"] == "sp")
    assert float(row["rmse_q_3"]) == pytest.approx(sp["rmse_q_3"], rel=1e-5)
    qp = list(csv.DictReader((tmp_path / "arm_qp.csv").open()))
    mpcs = [n for n, c in ARM_CONTROLLERS.items() if c.has_qp]
    assert sorted({(r["controller"], r["n"]) for r in qp}) == sorted((m, str(n)) for m in mpcs for n in (1, 2))
    assert all(0 < float(r["qp_median_s"]) <= float(r["qp_p99_s"]) for r in qp)
    assert all(0 < float(r["constrained_median_s"]) <= float(r["constrained_p99_s"]) for r in qp)
    # MPC-fast: n QPs of N_C variables; the coupled MPCs: one of n·N_C
    for r in qp:
        assert int(r["qp_variables"]) == int(r["n"]) * 3, r
    assert main(["reproduce", "arm", "--realism", "hardware", "--out", str(tmp_path)]) == 2
    assert "parameter '--realism'" in capsys.readouterr().err


def test_bench_robot_refuses_bad_input_in_one_line(capsys) -> None:  # noqa: ANN001
    assert main(["bench", "--robot", "arm-5"]) == 2
    assert "parameter 'robot'" in capsys.readouterr().err
