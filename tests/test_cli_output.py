"""Output paths and ports are checked before anything runs: one line, exit status 2."""

from __future__ import annotations

import socket

import pytest

from fjmpc_lab.cli import main


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--duration", "0.01", "--out", "{tmp}"],  # a directory
        ["run", "--duration", "0.01", "--out", ""],
        ["run", "--duration", "0.01", "--out", "/proc/fjmpc/x.csv"],
        ["run", "--duration", "0.01", "--out", "{file}/x.csv"],  # below a file
        ["compare", "--duration", "0.01", "--out", "{file}"],
        ["compare", "--duration", "0.01", "--out", "/proc/fjmpc"],
        ["reproduce", "table2", "--out", "{file}"],
    ],
)
def test_unwritable_outputs_are_refused_before_the_run(argv: list[str], tmp_path, capsys) -> None:  # noqa: ANN001
    """Each gets one error line naming --out, and nothing is simulated."""
    f = tmp_path / "a_file"
    f.write_text("x")
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{file}", str(f)) for a in argv]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and "parameter '--out'" in err
    assert "steps" not in out  # refused before the simulation ran


def test_a_full_disk_is_one_line(capsys) -> None:  # noqa: ANN001
    """/dev/full accepts the open and fails the write: one line, exit 2, no traceback."""
    assert main(["run", "--duration", "0.01", "--out", "/dev/full"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left" in err


def test_a_busy_port_is_refused(capsys) -> None:  # noqa: ANN001
    """serve on a port in use says so (viser alone would take the next port silently)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["serve", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "parameter '--port'" in err and str(port) in err


def test_usage_errors_name_the_command_once(capsys) -> None:  # noqa: ANN001
    """The hint reads 'see fjmpc-lab --help', not 'fjmpc-lab fjmpc-lab --help'."""
    with pytest.raises(SystemExit) as e:
        main(["bogus"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "(see fjmpc-lab --help)" in err and "fjmpc-lab fjmpc-lab" not in err


def test_a_joint_too_soft_for_the_terminal_cost_is_one_line() -> None:
    """K = 1e-300 is a positive stiffness, but no Riccati solution exists: one line naming the switch."""
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-m", "fjmpc_lab.cli", "run", "--duration", "0.01", "--set", "K=1e-300"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "parameter 'terminal_cost' must be false" in p.stderr  # no numpy warnings
