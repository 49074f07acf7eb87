"""The lab report: a self-contained page with the setup, the table and images, whose printed
``fjmpc-lab compare`` command reproduces its own table; and compare's new arguments refused in one line."""

from __future__ import annotations

import base64
import dataclasses
import shlex
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from fjmpc_lab.cli import main
from fjmpc_lab.engine.controllers import PRESETS
from fjmpc_lab.engine.disturbances import PendulumImpact
from fjmpc_lab.engine.params import JOINT_FIELDS, JointParams
from fjmpc_lab.engine.realism import NAMES as REALISM_NAMES
from fjmpc_lab.engine.realism import make_realism
from fjmpc_lab.errors import ParameterError
from fjmpc_lab.runs.lockstep import Lockstep
from fjmpc_lab.runs.report import render, report_lockstep, write_report


class _Page(HTMLParser):
    """What a test reads off a report: pre blocks by id, table cells by data-*, images, links."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.pre: dict[str, str] = {}
        self.cells: list[dict[str, str]] = []  # the metrics table's data-key/data-value cells
        self.params: dict[str, list[str]] = {}  # setup cells by data-name (one per table it is in)
        self.images: list[bytes] = []
        self.external: list[str] = []
        self.tags: set[str] = set()
        self.heads: list[str] = []  # the metrics table's column heads
        self._pre: str | None = None
        self._param: str | None = None
        self._table: str | None = None
        self._head = False
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        self.tags.add(tag)
        for k in ("src", "href"):
            if k in a and not a[k].startswith("data:"):
                self.external.append(a[k])
        if tag == "img":
            head, _, data = a["src"].partition(",")
            assert head == "data:image/png;base64"
            self.images.append(base64.b64decode(data))
        if tag == "pre":
            self._pre = a.get("id", "")
            self.pre[self._pre] = ""
        if tag == "table":
            self._table = a.get("id") or a.get("class")
        if tag == "td" and "data-key" in a and self._table == "metrics":
            self.cells.append({"key": a["data-key"], "value": a["data-value"]})
        if tag == "th" and self._table == "metrics":
            self._head = True
            self.heads.append("")
        if tag == "td" and "data-name" in a:
            self._param = a["data-name"]
            self.params.setdefault(self._param, []).append("")

    def handle_endtag(self, tag: str) -> None:
        if tag == "pre":
            self._pre = None
        if tag == "td":
            self._param = None
        if tag == "th":
            self._head = False

    def handle_data(self, data: str) -> None:
        if self._pre is not None:
            self.pre[self._pre] += data
        if self._param is not None:
            self.params[self._param][-1] += data
        if self._head:
            self.heads[-1] += data


def _rerun(page: _Page, report: Path, capsys: pytest.CaptureFixture[str]) -> tuple[str, _Page]:
    """The page's printed command run in-process (with its own --report): its stdout and its report."""
    argv = shlex.split(page.pre["command"])
    assert argv[0] == "fjmpc-lab"
    capsys.readouterr()
    assert main([*argv[1:], "--report", str(report)]) == 0
    return capsys.readouterr().out, _Page(report.read_text(encoding="utf-8"))


def test_cli_report_has_setup_table_images_and_reproduces_itself(tmp_path, capsys):
    """sp (own γ_rf) and mpc-fast on the chirp with noise, a seed and the impact: the report lists the
    setup, the table beside Table II and four PNGs, nothing external; its command prints the same table."""
    first = tmp_path / "report.html"
    argv = [
        "compare",
        "--controllers",
        "sp,mpc-fast",
        "--reference",
        "chirp",
        "--disturbance",
        "impact",
        "--set",
        "sp.gamma_rf=2.5",
        "K=350",
        "sensor.tau_noise=0.05",
        "seed=11",
        "t_impact=3",
        "--report",
        str(first),
        "--out",
        str(tmp_path / "csv"),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    page = _Page(first.read_text(encoding="utf-8"))

    assert page.external == [] and "script" not in page.tags and "link" not in page.tags
    assert len(page.images) == 4 and all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in page.images)
    # the setup: every joint parameter, both controllers' gains, the realism with its seed, the impact
    assert JOINT_FIELDS <= set(page.params) and set(REALISM_NAMES) <= set(page.params)
    assert page.params["K"] == ["350 *"] and page.params["seed"] == ["11 *"]
    assert page.params["sensor.tau_noise"] == ["0.05 *"] and page.params["t_impact"] == ["3 *"]
    assert page.params["gamma_rf"] == ["2.5 *", f"{PRESETS['mpc-fast'].gamma_rf:g}"]  # sp's own, mpc-fast's preset
    assert page.params["reference"] == ["chirp"] and page.params["duration"] == ["20"]
    # the table: two rows, the same text compare printed, the paper's Table II beside it on the chirp
    rows = [c["value"] for c in page.cells if c["key"] == "controller"]
    assert rows == ["sp", "mpc-fast"]
    assert page.pre["table"] in printed and "paper pos RMSE [rad]" in page.heads
    assert sorted(p.name for p in (tmp_path / "csv").glob("*.csv")) == ["chirp_mpc-fast.csv", "chirp_sp.csv"]

    out, again = _rerun(page, tmp_path / "again.html", capsys)
    assert page.pre["table"] in out  # the printed table, character for character
    assert again.cells == page.cells  # every figure to the last bit (repr of the float)
    assert again.pre["command"] == page.pre["command"]


def test_lab_report_of_a_lockstep_reproduces_its_table(tmp_path, capsys):
    """A report written from a Lockstep (as the lab's button would: changed joint, one run's own gains,
    the hardware realism, a pendulum released mid-run to strike at 0.7 s, 1.5 s run) reruns to the same table."""
    g = dataclasses.replace(PRESETS["mpc-fast"], N_C=4, Q_u=(0.9,))
    ls = Lockstep(
        ["motor-pd", "sp", "mpc-fast"],
        gains={"mpc-fast": g},
        joint=JointParams(K=400.0, tau_max=90.0),
        reference="septic",
        realism=make_realism("hardware", {"seed": 5}),
    )
    ls.advance(300)
    pendulum = PendulumImpact(t_impact=0.7, release_angle=0.9)
    assert 0.3 < 0.7 - pendulum.swing_time  # released (as a body) after now: as if it had been there all along
    ls.set_disturbance(pendulum)
    ls.advance(1200)
    assert ls.changes == []
    path = write_report(tmp_path / "lab.html", ls.setup(), ls.trajectories(), changes=ls.changes)
    page = _Page(path.read_text(encoding="utf-8"))
    cmd = page.pre["command"]
    for part in (
        "--controllers motor-pd,sp,mpc-fast",
        "--reference septic",
        "--duration 1.5",
        "K=400.0",
        "tau_max=90.0",
        "mpc-fast.N_C=4",
        "mpc-fast.Q_u=0.9",
        "plant.K=344.0",
        "seed=5",
        "impact=collision",
        "t_impact=0.7",
        "release_angle=0.9",
    ):
        assert part in cmd, part
    assert "paper pos RMSE [rad]" not in page.heads  # Table II is the chirp's
    out, again = _rerun(page, tmp_path / "again.html", capsys)
    assert page.pre["table"] in out
    assert again.cells == page.cells and len(page.cells) == 3 * 6
    assert "changes" not in page.pre and 'id="changes"' not in path.read_text(encoding="utf-8")
    ls.set_gains("sp", dataclasses.replace(PRESETS["sp"], zeta=0.7))  # a change mid-run: the report says so
    assert ls.changes == [(1.5, "sp gains")]
    text = render(ls.setup(), ls.trajectories(), changes=ls.changes)
    assert 'id="changes"' in text and "sp gains at t = 1.500 s" in text


def test_report_of_a_lockstep_without_history_reruns_the_same_runs(tmp_path):
    """The lab keeps no history (keep=False): its report reruns the setup headless, the same table as
    the report of the same lockstep with its history; after a change on the way it is refused."""
    kw = {"reference": "chirp", "realism": make_realism("hardware", {"seed": 2})}
    kept, lab = Lockstep(["sp", "mpc-fast"], **kw), Lockstep(["sp", "mpc-fast"], keep=False, **kw)
    for ls in (kept, lab):
        ls.advance(1200)
    a = _Page(report_lockstep(tmp_path / "kept.html", kept).read_text(encoding="utf-8"))
    b = _Page(report_lockstep(tmp_path / "lab.html", lab, csv_dir=tmp_path / "csv").read_text(encoding="utf-8"))
    assert b.cells == a.cells and b.pre["command"] == a.pre["command"]
    assert sorted(p.name for p in (tmp_path / "csv").glob("*.csv")) == ["chirp_mpc-fast.csv", "chirp_sp.csv"]
    lab.set_gains("sp", dataclasses.replace(PRESETS["sp"], zeta=0.8))
    with pytest.raises(ParameterError, match="'keep'"):
        report_lockstep(tmp_path / "no.html", lab)


def test_compare_repeat_runs_the_lab_reference_and_its_report_reproduces_itself(tmp_path, capsys):
    """`compare --repeat` past the septic's 3 s: q_d goes back down as the lab's does (0.26 − septic(t − 3),
    against the engine's septic, which holds 0.26), every run in lockstep; its report asks for --repeat,
    plots the error as q_d − q in mrad, and its command reruns to the same cells, bit for bit."""
    import csv

    import numpy as np

    from fjmpc_lab.engine.references import make_reference

    argv = ["compare", "--controllers", "sp,mpc-fast", "--reference", "septic", "--repeat", "--duration", "4.0"]
    argv += ["--out", str(tmp_path / "csv"), "--report", str(tmp_path / "r.html")]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "as the lab runs it: out to its amplitude over 3 s and back over the next 3 s, repeating" in printed
    with open(tmp_path / "csv" / "septic_sp.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    t, q_d = (np.array([float(r[c]) for r in rows]) for c in ("t", "q_d"))
    septic = make_reference("septic").evaluate(np.clip(t - 3.0, 0.0, None))[:, 0]
    back = t > 3.0
    assert np.any(back) and np.allclose(q_d[back], 0.26 - septic[back], atol=1e-12)
    assert make_reference("septic").evaluate(np.array([3.9]))[0, 0] == pytest.approx(0.26)  # the engine's holds
    text = (tmp_path / "r.html").read_text(encoding="utf-8")
    page = _Page(text)
    assert "--repeat" in page.pre["command"] and page.pre["table"] in printed
    assert "e = q_d − q [mrad]" in text and "q − q_d" not in text
    out, again = _rerun(page, tmp_path / "again.html", capsys)
    assert page.pre["table"] in out and again.cells == page.cells


BAD = [
    (["--controllers", "sp"], "'controllers'"),
    (["--controllers", "sp,sp"], "'controllers'"),
    (["--controllers", "sp,lqr"], "'controller'"),
    (
        ["--controllers", "sp,mpc-fast", "--set", "sp.K=300"],
        "'--set' must be sp.GAIN=VALUE with GAIN one of omega_n, zeta, gamma_rf, zeta_f,",
    ),  # the gains SP reads, in Table I's order
    (["--controllers", "sp,mpc-fast", "--set", "sp.N_P=10"], "'--set'"),
    (["--controllers", "sp,mpc-fast", "--set", "mpc-full.N_P=10"], "'--set'"),
    (["--controllers", "sp,mpc-fast", "--set", "mpc-fast.gamma_rf=0"], "'gamma_rf'"),
    (["--controllers", "sp,mpc-fast", "--set", "mpc-fast.N_C=80"], "'N_C'"),
    (["--controllers", "sp,mpc-fast", "--set", "sp.gamma_rf"], "'--set'"),
    (["--controllers", "sp,mpc-fast", "--disturbance", "wind"], "'disturbance'"),
    (["--report", "/proc/fjmpc/report.html"], "'--report'"),
    (["--report", "{dir}"], "'--report'"),
    (["--controllers", "sp,mpc-fast", "--duration", "0"], "'duration'"),
]


@pytest.mark.parametrize("args,name", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_compare_arguments_give_one_line_and_exit_2(args, name, tmp_path, capsys):
    """Refused before anything runs or is written: one line naming the parameter, exit status 2."""
    argv = ["compare", *(a.replace("{dir}", str(tmp_path)) for a in args)]
    with pytest.raises(SystemExit) as e:
        sys.exit(main(argv))
    assert e.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and list(tmp_path.iterdir()) == []
    lines = err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in err
