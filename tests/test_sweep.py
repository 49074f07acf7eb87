"""fjmpc-lab sweep: the spec, its one-line errors, rows against simulate, Dask (a real cluster,
a killed worker), resuming an interrupted sweep."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fjmpc_lab.cli import main
from fjmpc_lab.engine.controllers import PRESETS
from fjmpc_lab.engine.params import JointParams
from fjmpc_lab.engine.realism import Realism
from fjmpc_lab.engine.references import make_reference
from fjmpc_lab.runs.simulate import simulate
from fjmpc_lab.runs.sweep import load_spec, run_sweep

if importlib.util.find_spec("distributed") is None or importlib.util.find_spec("pyarrow") is None:
    if os.environ.get("CI", "").lower() == "true":  # CI installs the test extra, which has them
        pytest.fail("dask[distributed] or pyarrow is missing under CI=true: pip install -e '.[test]'", pytrace=False)
    pytest.skip("the sweep needs the extra: pip install 'fjmpc-lab[sweep]'", allow_module_level=True)

import pyarrow.parquet as pq  # noqa: E402

from fjmpc_lab.runs.sweep import MAX_RUNS, SweepError, chunks, parse_spec  # noqa: E402

EXAMPLE = """\
controllers = ["sp", "mpc-fast"]
reference = "step"
duration = 2.0
metrics = ["pos_rmse", "vel_rmse", "max_abs_tau_m_cmd"]

[set]
N_P = 50

[grid]
gamma_rf = [1.0, 2.0, 4.0]
omega_n = { linspace = [10.0, 20.0, 3] }

[random]
samples = 10
seed = 1
"plant.K" = { uniform = [290.0, 434.0] }
"""

#: small and quick: 2 controllers × 2 grid points × 3 samples with sensor noise
SMALL = """\
controllers = ["mpc-fast", "sp"]
reference = "septic"
duration = 0.4
metrics = ["pos_rmse", "max_abs_tau_m_cmd", "saturated_fraction"]

[set]
"sensor.tau_noise" = 0.05

[grid]
omega_n = [12.0, 18.0]

[random]
samples = 3
seed = 4
sensor_seeds = true
"plant.K" = { normal = [362.0, 30.0] }
"""


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist()


def _same_tables(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k, v in ra.items():
            if isinstance(v, float):
                assert np.isclose(v, rb[k], rtol=1e-12, atol=0.0, equal_nan=True), (k, v, rb[k])
            else:
                assert v == rb[k], (k, v, rb[k])


def test_example_spec_as_written(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's example: 180 rows, its columns, each row the metrics simulate gives for its settings."""
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, EXAMPLE)), "--out", str(out), "--workers", "0", "--csv"]) == 0
    assert "180 runs" in capsys.readouterr().out
    t = pq.read_table(out / "results.parquet")
    assert t.column_names == [
        "run_id",
        "controller",
        "gamma_rf",
        "omega_n",
        "plant.K",
        "pos_rmse",
        "vel_rmse",
        "max_abs_tau_m_cmd",
        "status",
        "seed",
    ]
    rows = t.to_pylist()
    assert [r["run_id"] for r in rows] == list(range(180))
    assert {r["controller"] for r in rows} == {"sp", "mpc-fast"}
    grid = {(g, w) for g in (1.0, 2.0, 4.0) for w in (10.0, 15.0, 20.0)}
    assert {(r["gamma_rf"], r["omega_n"]) for r in rows} == grid
    K = [r["plant.K"] for r in rows]
    assert all(290.0 <= k <= 434.0 for k in K) and len(set(K)) == 10  # the same 10 samples at every point
    assert (out / "results.csv").read_text().count("\n") == 181
    assert (out / "spec.toml").read_text() == EXAMPLE and (out / "summary.png").stat().st_size > 10_000
    for r in (rows[0], rows[57], rows[131], rows[179]):  # independent reference: the same run through simulate
        gains = dataclasses.replace(PRESETS[r["controller"]], gamma_rf=r["gamma_rf"], omega_n=r["omega_n"], N_P=50)
        tr = simulate(
            r["controller"], make_reference("step"), gains=gains, duration=2.0, realism=Realism(K=r["plant.K"])
        )
        for m in ("pos_rmse", "vel_rmse", "max_abs_tau_m_cmd"):
            assert np.isclose(r[m], tr.metrics[m], rtol=1e-9, atol=1e-12), (r, m)
        assert r["status"] == ("ok" if tr.stop is None else r["status"])
        if tr.stop is not None:
            assert r["status"].startswith(f"safety stop at {tr.stop.t:.4g} s")
    assert any(r["status"].startswith("safety stop at") for r in rows)


def test_sensor_seeds_per_sample(tmp_path: Path) -> None:
    """Each sample's noise seed is the row's seed: the row equals simulate with that seed."""
    out = tmp_path / "out"
    run_sweep(load_spec(_spec(tmp_path, SMALL)), out, workers=0, progress=False, figure=False)
    rows = _rows(out / "results.parquet")
    assert len({r["seed"] for r in rows}) == 3
    r = rows[4]
    gains = dataclasses.replace(PRESETS[r["controller"]], omega_n=r["omega_n"])
    tr = simulate(
        r["controller"],
        "septic",
        gains=gains,
        duration=0.4,
        realism=Realism(K=r["plant.K"], tau_noise=0.05, seed=r["seed"]),
        joint=JointParams(),
    )
    assert np.isclose(r["pos_rmse"], tr.metrics["pos_rmse"], rtol=1e-9)


BAD = [
    ("controllers = []\n", "controllers"),
    ('controllers = ["nope"]\n', "controllers"),
    ('controllers = ["sp"]\nreference = "zigzag"\n', "reference"),
    ('controllers = ["sp"]\nduration = -1\n', "duration"),
    ('controllers = ["sp"]\nmetrics = ["speed"]\n', "metrics"),
    ('controllers = ["sp"]\nwhat = 1\n', "what"),
    ('controllers = ["sp"]\n[set]\nomega_n = -3.0\n', "set.omega_n"),
    ('controllers = ["sp"]\n[set]\nbogus = 1.0\n', "set.bogus"),
    ('controllers = ["sp"]\n[grid]\ngamma_rf = { linspace = [1.0, 2.0] }\n', "grid.gamma_rf"),
    ('controllers = ["sp"]\n[grid]\nK = { logspace = [0.0, 100.0, 3] }\n', "grid.K"),
    ('controllers = ["sp"]\n[grid]\nN_P = [10, 20.5]\n', "grid.N_P"),
    ('controllers = ["sp"]\n[random]\nsamples = 3\n"plant.K" = { uniform = [400.0, 300.0] }\n', "random.plant.K"),
    ('controllers = ["sp"]\n[random]\nsamples = 3\nN_P = { uniform = [10.0, 20.0] }\n', "random.N_P"),
    ('controllers = ["sp"]\n[random]\n"plant.K" = { normal = [362.0, 10.0] }\n', "random.samples"),
    ('controllers = ["sp"]\n[random]\nsamples = 0\n', "random.samples"),
    ('controllers = ["sp"]\n[set]\nomega_n = 10.0\n[grid]\nomega_n = [10.0]\n', "grid.omega_n"),
    # a list or a table where a name belongs (were TypeError tracebacks, exit 1)
    ('controllers = ["sp"]\nreference = ["step"]\n', "reference"),
    ('controllers = ["sp"]\nrealism = { a = 1 }\n', "realism"),
    ('controllers = ["sp"]\nrealism = ["hardware"]\n', "realism"),
    ('controllers = [["sp"]]\n', "controllers"),
    ('controllers = ["sp"]\nmetrics = [{ a = 1 }]\n', "metrics"),
    ('controllers = ["sp"]\n[grid]\nomega_n = { linspace = [1e308, -1e308, 3] }\n', "grid.omega_n"),  # overflow
]


@pytest.mark.parametrize(("text", "key"), BAD)
def test_bad_specs_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str) -> None:
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, text)), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"fjmpc-lab: error: parameter '{key}' must be"), err
    assert not out.exists()  # refused before anything ran or was written


def test_a_list_valued_axis_runs_and_says_why_it_has_no_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A grid of weight lists (Q_y) runs each point (equal to simulate) and, as the summary figure plots
    numbers or names, skips it with a line saying so (was an IndexError traceback after the results)."""
    text = 'controllers = ["mpc-fast"]\nreference = "step"\nduration = 0.1\n[grid]\nQ_y = [[1.0, 5e-3], [2.0, 1e-3]]\n'
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, text)), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "no summary.png: the grid axis Q_y has list values" in printed and not (out / "summary.png").exists()
    rows = _rows(out / "results.parquet")
    for r, q_y in zip(rows, [(1.0, 5e-3), (2.0, 1e-3)], strict=True):
        gains = dataclasses.replace(PRESETS["mpc-fast"], Q_y=q_y)
        tr = simulate("mpc-fast", "step", gains=gains, duration=0.1)
        assert np.isclose(r["pos_rmse"], tr.metrics["pos_rmse"], rtol=1e-9)


def test_progress_in_a_log_is_lines_without_carriage_returns() -> None:
    """On a stream that is no terminal the bar writes one line per tenth of the runs, no \\r redraws;
    on a terminal it redraws one line."""
    import io

    from fjmpc_lab.runs.sweep import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    log, tty = io.StringIO(), Tty()
    for stream in (log, tty):
        bar = Progress(100, stream=stream)
        for _ in range(100):
            bar.update(1)
        bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 10 and lines[-1].startswith("[" + "#" * 30 + "] 100/100 runs")
    assert tty.getvalue().count("\r") == 100 and tty.getvalue().endswith("\n")


def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = str(_spec(tmp_path, SMALL))
    for args, key in (
        (["--scheduler", "localhost"], "--scheduler"),
        (["--chunk", "0"], "--chunk"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "--scheduler"),
        (["--scheduler", "tcp://127.0.0.1:0"], "--scheduler"),
        (["--scheduler", "tcp://:8786"], "--scheduler"),
        (["--workers", "-1"], "--workers"),
    ):
        assert main(["sweep", spec, "--out", str(tmp_path / "o"), *args]) == 2
        assert f"parameter '{key}'" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.toml': cannot read" in capsys.readouterr().err
    broken = _spec(tmp_path, 'controllers = ["sp"\n', "broken.toml")
    assert main(["sweep", str(broken), "--out", str(tmp_path / "o")]) == 2
    assert "broken.toml': must be valid TOML" in capsys.readouterr().err


def test_interrupted_sweep_resumes_without_duplicates(tmp_path: Path) -> None:
    spec = load_spec(_spec(tmp_path, SMALL))
    ref = tmp_path / "ref"
    run_sweep(spec, ref, workers=0, chunk=5, progress=False, figure=False)
    out = tmp_path / "out"
    seen: list[list[int]] = []

    def interrupt(ids: list[int]) -> None:
        seen.append(ids)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=0, chunk=3, progress=False, figure=False, on_chunk=interrupt)
    parts = sorted((out / "parts").glob("*.parquet"))
    assert len(parts) == 2 and not (out / "results.parquet").exists()
    again = run_sweep(spec, out, workers=0, chunk=4, progress=False, figure=False)
    assert (again.rows, again.computed) == (len(spec), len(spec) - 6)
    rows = _rows(out / "results.parquet")
    assert [r["run_id"] for r in rows] == list(range(len(spec)))
    _same_tables(rows, _rows(ref / "results.parquet"))
    done = run_sweep(spec, out, workers=0, progress=False, figure=False)  # complete: nothing to do
    assert done.computed == 0 and _rows(out / "results.parquet") == rows


def test_other_spec_in_same_dir_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, SMALL)), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    other = _spec(tmp_path, SMALL.replace("samples = 3", "samples = 2"), "other.toml")
    assert main(["sweep", str(other), "--out", str(out), "--workers", "0"]) == 2
    assert "parameter '--out'" in capsys.readouterr().err


class _Cluster:
    """A dask scheduler and two worker processes on loopback (no nannies: a killed worker stays dead)."""

    def __init__(self, tmp: Path) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []
        file = tmp / "scheduler.json"
        bindir = Path(sys.executable).parent
        dask = str(bindir / "dask") if (bindir / "dask").exists() else "dask"
        self.procs.append(
            subprocess.Popen(
                [
                    dask,
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(file),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        )
        deadline = time.monotonic() + 60
        while not file.exists() or not file.read_text().strip():
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.1)
        self.address = json.loads(file.read_text())["address"]
        for _ in range(2):
            self.procs.append(
                subprocess.Popen(
                    [
                        dask,
                        "worker",
                        self.address,
                        "--nthreads",
                        "1",
                        "--no-nanny",
                        "--no-dashboard",
                        "--host",
                        "127.0.0.1",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        self.workers = self.procs[1:]

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture
def cluster(tmp_path: Path):  # noqa: ANN201
    c = _Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def test_cluster_gives_the_local_table_and_survives_a_killed_worker(tmp_path: Path, cluster: _Cluster) -> None:
    """On a real scheduler with two worker processes: the table of the in-process run; then a sweep
    whose worker is killed (SIGKILL) after the first chunk still has every row exactly once."""
    spec_path = _spec(tmp_path, SMALL)
    spec = load_spec(spec_path)
    local = tmp_path / "local"
    run_sweep(spec, local, workers=0, chunk=2, progress=False, figure=False)
    reference = _rows(local / "results.parquet")
    out = tmp_path / "cluster"
    assert (
        main(["sweep", str(spec_path), "--out", str(out), "--scheduler", cluster.address, "--chunk", "2", "--quiet"])
        == 0
    )
    _same_tables(_rows(out / "results.parquet"), reference)

    killed: list[int] = []

    def kill(ids: list[int]) -> None:
        if not killed:
            victim = cluster.workers[0]
            os.killpg(victim.pid, signal.SIGKILL)
            victim.wait(timeout=20)
            killed.append(victim.pid)

    out2 = tmp_path / "killed"
    run_sweep(spec, out2, scheduler=cluster.address, chunk=1, progress=False, figure=False, on_chunk=kill)
    assert killed and cluster.workers[0].poll() is not None
    rows = _rows(out2 / "results.parquet")
    assert [r["run_id"] for r in rows] == list(range(len(spec)))
    _same_tables(rows, reference)


def test_local_dask_cluster(tmp_path: Path) -> None:
    """The default: a LocalCluster of worker processes, closed when the sweep ends."""
    spec = load_spec(_spec(tmp_path, SMALL))
    run_sweep(spec, tmp_path / "ref", workers=0, chunk=6, progress=False, figure=False)
    run_sweep(spec, tmp_path / "dask", workers=2, chunk=6, progress=False, figure=False)
    _same_tables(_rows(tmp_path / "dask" / "results.parquet"), _rows(tmp_path / "ref" / "results.parquet"))


def test_bench_batch_refuses_bad_sizes(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--batch", "3"]) == 2
    assert "parameter '--batch' must be an integer in [16, 20000]" in capsys.readouterr().err


def test_a_sweep_without_its_packages_says_what_to_install(tmp_path, monkeypatch, capsys) -> None:  # noqa: ANN001
    """Without pyarrow (the sweep extra) the CLI says what to install in one line, exit 2, and
    writes nothing; it never reaches an ImportError's traceback."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pyarrow" else real(name, *a))
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, EXAMPLE)), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pip install" in err and "pyarrow" in err
    assert not (out / "spec.toml").exists()


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err[-2000:]
    return lines[0]


def _stop_after(n: int):  # noqa: ANN202
    """An on_chunk that raises KeyboardInterrupt once ``n`` chunks are on disk (Ctrl-C in the middle)."""
    seen: list[list[int]] = []

    def on_chunk(ids: list[int]) -> None:
        seen.append(ids)
        if len(seen) == n:
            raise KeyboardInterrupt

    return on_chunk


def test_user_files_survive_a_sweep_and_its_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A sweep writes only into its own marked folder and removes only its own part files: the user's
    files beside --out, in it and in its parts/ survive an interrupted sweep and its resumption."""
    spec_path = _spec(tmp_path, SMALL)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(load_spec(spec_path), out, workers=0, chunk=3, progress=False, figure=False, on_chunk=_stop_after(1))
    assert (out / ".fjmpc-sweep").is_file() and len(list((out / "parts").glob("runs-*.parquet"))) == 1
    user = {
        tmp_path / "beside.txt": "mine",
        out / "notes.txt": "my notes",
        out / "parts" / "ch1.tex": "x",
        out / "parts" / "runs-draft.parquet": "not a part",
    }
    for f, text in user.items():
        f.write_text(text)
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    assert f"{len(load_spec(spec_path))} runs" in capsys.readouterr().out
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "0", "--quiet"]) == 0  # complete: again
    for f, text in user.items():
        assert f.read_text() == text, f
    assert sorted(p.name for p in (out / "parts").iterdir()) == ["ch1.tex", "runs-draft.parquet"]  # ours went
    assert [r["run_id"] for r in _rows(out / "results.parquet")] == list(range(len(load_spec(spec_path))))


def test_a_foreign_folder_is_refused_untouched(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A non-empty --out that is no sweep's (the issue: a thesis with parts/ch1.tex) is refused in one
    line, exit 2, and nothing in it is written or removed."""
    spec_path = _spec(tmp_path, SMALL)
    thesis = tmp_path / "thesis"
    (thesis / "parts").mkdir(parents=True)
    (thesis / "parts" / "ch1.tex").write_text("x")
    (thesis / "main.tex").write_text("y")
    assert main(["sweep", str(spec_path), "--out", str(thesis), "--workers", "0"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("fjmpc-lab: error: parameter '--out' must be a new or empty directory") and "thesis" in line
    assert sorted(str(p.relative_to(thesis)) for p in thesis.rglob("*")) == ["main.tex", "parts", "parts/ch1.tex"]
    with pytest.raises(Exception, match="no .fjmpc-sweep marker"):  # the library refuses it too
        run_sweep(load_spec(spec_path), thesis, workers=0, progress=False, figure=False)
    assert (thesis / "parts" / "ch1.tex").read_text() == "x"


TYPOS = [
    ('controllers = ["sp"]\n[grid]\ngama_rf = [1, 2]\n', "grid.gama_rf", "gamma_rf"),
    ('controlers = ["sp"]\n', "controlers", "controllers"),
    ('controllers = ["sp"]\n[set]\nomga_n = 12.0\n', "set.omga_n", "omega_n"),
    ('controllers = ["sp"]\n[random]\nsamples = 2\n"plant.k" = { uniform = [3, 4] }\n', "random.plant.k", "plant.K"),
    ('controllers = ["sp"]\n[random]\nsamples = 2\n"plant.K" = { unifrom = [3, 4] }\n', "random.plant.K", "uniform"),
    ('controllers = ["sp"]\n[grid]\nomega_n = { linspce = [10.0, 20.0, 3] }\n', "grid.omega_n", "linspace"),
]


@pytest.mark.parametrize(("text", "key", "near"), TYPOS)
def test_a_misspelled_key_names_the_nearest(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str, near: str
) -> None:
    """Any unknown key in a spec: one line naming it and the nearest valid one, exit 2 (was a KeyError traceback)."""
    assert main(["sweep", str(_spec(tmp_path, text)), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"fjmpc-lab: error: parameter '{key}' must be") and f"did you mean {near}?" in line, line


def _bad_files(tmp_path: Path) -> list[tuple[str, str]]:
    deep = _spec(tmp_path, 'controllers = ["sp"]\nx = ' + "[" * 3000 + "]" * 3000 + "\n", "deep.toml")
    inline = _spec(tmp_path, 'controllers = ["sp"]\nx = ' + "{a = " * 3000 + "1" + "}" * 3000 + "\n", "inline.toml")
    dotted = _spec(tmp_path, 'controllers = ["sp"]\n[' + "a." * 3000 + "a]\n", "dotted.toml")
    big = _spec(tmp_path, 'controllers = ["sp"]\n' + "#" * 1_000_001 + "\n", "big.toml")
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    return [
        (str(deep), "at most 32 deep"),
        (str(inline), "at most 32 deep"),
        (str(dotted), "at most 32 deep"),
        (str(big), "at most 1000000 bytes"),
        (str(folder), "must be a regular file"),
        ("/dev/zero", "must be a regular file"),
    ]


def test_spec_files_are_bounded_before_parsing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Deep nesting, /dev/zero, an oversized file, a directory: one line naming the file and the limit, exit 2
    (were a RecursionError's 3000 lines, a MemoryError, ...)."""
    for path, limit in _bad_files(tmp_path):
        if path == "/dev/zero" and not Path(path).exists():
            continue
        assert main(["sweep", path, "--out", str(tmp_path / "out"), "--workers", "0"]) == 2, path
        line = _one_line(capsys.readouterr().err)
        assert line.startswith(f"fjmpc-lab: error: spec {path!r}: ") and limit in line, line
    assert not (tmp_path / "out").exists()


def test_a_huge_spec_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's 9,996,980 runs: refused at once, naming the limit; at the limit the chunks are made lazily."""
    text = (
        'controllers = ["sp", "mpc-fast"]\n[grid]\nomega_n = { linspace = [10.0, 20.0, 49985] }\n'
        '[random]\nsamples = 100\n"plant.K" = { uniform = [300.0, 400.0] }\n'
    )
    assert main(["sweep", str(_spec(tmp_path, text)), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert f"at most {MAX_RUNS} runs" in line and "got 9997000" in line
    assert not (tmp_path / "out").exists()
    at_limit = parse_spec(
        {
            "controllers": ["sp"],
            "grid": {"omega_n": {"linspace": [10.0, 20.0, 10_000]}},
            "random": {"samples": 100, "plant.K": {"uniform": [300.0, 400.0]}},
        }
    )
    assert len(at_limit) == MAX_RUNS
    todo = chunks(at_limit, {1, 2}, 4)
    assert iter(todo) is todo  # an iterator: nothing made before it is asked for
    assert next(todo) == [0, 3, 4, 5] and next(todo) == [6, 7, 8, 9]


def test_ctrl_c_on_a_local_cluster_keeps_the_parts_in_one_line(tmp_path: Path) -> None:
    """Ctrl-C at a terminal reaches the whole process group (the workers too): the sweep stops with one
    line and no worker traceback, keeps its parts, and the same command resumes to the same table."""
    text = SMALL.replace("samples = 3", "samples = 100")
    spec_path = _spec(tmp_path, text)
    out = tmp_path / "out"
    argv = [
        sys.executable,
        "-m",
        "fjmpc_lab.cli",
        "sweep",
        str(spec_path),
        "--out",
        str(out),
        "--workers",
        "2",
        "--chunk",
        "2",
        "--quiet",
    ]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not list((out / "parts").glob("runs-*.parquet")):
            assert p.poll() is None and time.monotonic() < deadline, p.stderr.read() if p.stderr else ""
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130
    line = _one_line(err)
    kept = len(pq.read_table(out / "parts", columns=["run_id"]))
    assert 0 < kept < 400
    parts = out / "parts"
    assert line == f"fjmpc-lab: interrupted: {kept} of 400 runs kept in {parts}; run the same command again to resume"
    r = run_sweep(load_spec(spec_path), out, workers=0, progress=False, figure=False)
    assert (r.rows, r.computed) == (400, 400 - kept)
    ref = tmp_path / "ref"
    run_sweep(load_spec(spec_path), ref, workers=0, chunk=50, progress=False, figure=False)
    _same_tables(_rows(out / "results.parquet"), _rows(ref / "results.parquet"))


def test_a_cluster_that_cannot_start_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """LocalCluster failing (e.g. an unprivileged user): one line for ``sweep`` and for ``bench --batch``."""
    import distributed

    def refuse(*args: object, **kwargs: object) -> None:  # what distributed raises when its nannies cannot start
        raise RuntimeError("Nanny failed to start.\nPermission denied: '/tmp/dask-scratch-space'")

    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    assert main(["sweep", str(_spec(tmp_path, SMALL)), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    line = _one_line(capsys.readouterr().err)
    assert "cannot start a local Dask cluster" in line and "Nanny failed to start" in line and "--workers 0" in line
    assert main(["bench", "--batch", "16"]) == 1
    assert "cannot start a local Dask cluster" in _one_line(capsys.readouterr().err)


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A well-formed address where no scheduler listens: one line after the connect timeout (seconds, not 30)."""
    import socket

    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    assert main(["sweep", str(_spec(tmp_path, SMALL)), "--out", str(tmp_path / "out"), "--scheduler", address]) == 1
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"fjmpc-lab: error: no Dask scheduler answers at {address}")


def test_a_frozen_cluster_is_reported_and_parts_kept(tmp_path: Path, cluster: _Cluster) -> None:
    """Every worker killed in the middle (the issue: the bar froze at 550/1000 for minutes): after the stall
    time without a live worker, one line, the parts kept; the same sweep then resumes in this process."""
    spec_path = _spec(tmp_path, SMALL)

    def kill_all(ids: list[int]) -> None:
        for w in cluster.workers:
            if w.poll() is None:
                os.killpg(w.pid, signal.SIGKILL)
                w.wait(timeout=20)

    out = tmp_path / "out"
    with pytest.raises(SweepError) as e:
        run_sweep(
            load_spec(spec_path),
            out,
            scheduler=cluster.address,
            chunk=1,
            progress=False,
            figure=False,
            on_chunk=kill_all,
            stall=2.0,
        )
    msg = str(e.value)
    # the stall found (no worker alive), or the scheduler's own verdict on the chunk its dead workers held
    assert "\n" not in msg and ("no Dask worker alive" in msg or "failed on Dask" in msg), msg
    assert "kept in" in msg and "the same command resumes" in msg, msg
    assert list((out / "parts").glob("runs-*.parquet"))
    r = run_sweep(load_spec(spec_path), out, workers=0, progress=False, figure=False)
    assert r.rows == len(load_spec(spec_path)) and r.computed < r.rows


def test_the_summary_heat_maps_share_one_colour_scale_and_read_their_ticks(tmp_path: Path) -> None:
    """Two controllers' heat maps over a 2-D grid: one colour range over both (0.07 and 0.17
    were both yellow, each on its own scale), one colour bar, the cell values written, and
    grid values as short distinct ticks ("302", not "301.667")."""
    import matplotlib.pyplot as plt
    import pyarrow as pa

    from fjmpc_lab.runs.sweep_figure import draw_summary, tick_labels

    text = EXAMPLE.split("[random]")[0].replace("omega_n = { linspace = [10.0, 20.0, 3] }", "omega_n = [10.0, 20.0]")
    import tomllib

    spec = parse_spec(tomllib.loads(text), text)
    rows = [
        (c, g, w, (0.07 if c == "sp" else 0.17) + 0.001 * g * w)
        for c in ("sp", "mpc-fast")
        for g in (1.0, 2.0, 4.0)
        for w in (10.0, 20.0)
    ]
    table = pa.table(
        {
            "controller": [r[0] for r in rows],
            "gamma_rf": [r[1] for r in rows],
            "omega_n": [r[2] for r in rows],
            "pos_rmse": [r[3] for r in rows],
            "status": ["ok"] * len(rows),
        }
    )
    fig = draw_summary(spec, table)
    try:
        images = [ax.images[0] for ax in fig.axes if ax.images]
        assert len(images) == 2
        limits = {im.get_clim() for im in images}
        assert len(limits) == 1
        (lo, hi) = limits.pop()
        assert np.isclose(lo, min(r[3] for r in rows)) and np.isclose(hi, max(r[3] for r in rows))
        bars = [ax for ax in fig.axes if not ax.images and ax.get_label() == "<colorbar>"]
        assert len(bars) == 1
        sp_axes = next(ax for ax in fig.axes if ax.images and ax.get_title().startswith("sp"))
        assert {t.get_text() for t in sp_axes.texts} >= {"0.08", "0.11"}  # 0.07 + 0.001·1·10, + 0.001·4·10
    finally:
        plt.close(fig)
    assert tick_labels([290.0, 301.6666667, 434.0]) == ["290", "302", "434"]
    assert tick_labels([1.0, 1.0004, 2.0]) == ["1", "1.0004", "2"]  # as many digits as tell them apart
    assert tick_labels(["exact", "filtered"]) == ["exact", "filtered"]


def test_a_finished_chunk_whose_worker_died_is_not_waited_for_forever() -> None:
    """Dask keeps a finished chunk's data on its worker: killed after the chunk finished, the data is
    gone and ``Future.result()`` would wait for a live worker forever (seen once under load). With no
    worker alive for ``stall`` s: one line; with one alive it waits on, and Ctrl-C ends the wait."""
    import threading

    from fjmpc_lab.runs import sweep_dask

    class Lost:  # a finished future whose data went with its worker
        def result(self, timeout: float) -> None:
            time.sleep(min(timeout, 0.05))
            raise TimeoutError

    class Gone:  # the scheduler answers: no worker
        def nthreads(self) -> dict:
            return {}

    class Alive:
        def nthreads(self) -> dict:
            return {"tcp://w": 1}

    stop = threading.Event()
    with pytest.raises(SweepError, match="no Dask worker alive at tcp://x for 0.2 s"):
        sweep_dask._result(Gone(), Lost(), [3, 4], stop, 0.2, "tcp://x")
    timer = threading.Timer(0.5, stop.set)
    timer.start()
    assert sweep_dask._result(Alive(), Lost(), [3], stop, 0.1, "x") is None  # waited past stall, until Ctrl-C
    timer.join()

    class Broken:
        def result(self, timeout: float) -> None:
            raise RuntimeError("scheduler-connection-lost\nmore")

    lost = r"the chunk of runs 3-4 failed on Dask \(RuntimeError: scheduler-connection-lost\)$"
    with pytest.raises(SweepError, match=lost):
        sweep_dask._result(Alive(), Broken(), [3, 4], threading.Event(), 1.0, "x")
