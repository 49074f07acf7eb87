"""The lab server under a class: tabs opened and closed, floods, hostile messages, shutdown.

Raw websocket clients on loopback only; every loop is bounded in count and time.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Iterator
from functools import partial

import pytest
from _util import wait

from fjmpc_lab.app.infra import oplog
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.server import LabServer
from fjmpc_lab.app.views.lab import ClientLab
from fjmpc_lab.devtools.rawclient import RawClient

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")


_wait = partial(wait, step=0.01)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _new_lab(server: LabServer, before: set[int]) -> ClientLab:
    _wait(lambda: set(server.labs) - before)
    (cid,) = set(server.labs) - before
    return server.labs[cid]


@contextlib.contextmanager
def _tab(server: LabServer) -> Iterator[tuple[RawClient, ClientLab]]:
    """A new tab (raw client) and its lab, closed after the block."""
    before = set(server.labs)  # the tabs of earlier tests may still be closing
    rc = RawClient(server.port)
    try:
        yield rc, _new_lab(server, before)
    finally:
        rc.close()


def _idle(server: LabServer) -> dict[str, int]:
    """What a server holds for its tabs (all zero when no tab is open), and its threads."""
    return {
        "labs": len(server.labs),
        "building": server.building(),
        "scheduled": len(server.scheduler.labs()),
        "gate_bindings": len(server.gate._inputs),
        "map_waiters": server.maps.waiting(),
        "threads": threading.active_count(),
    }


@pytest.fixture(scope="module")
def server():
    s = LabServer("127.0.0.1", 0)
    # warm up: the first tab loads the lazy imports and the analysis maps
    rc = RawClient(s.port)
    lab = _new_lab(s, set())
    # (the maps' worker is niced: on a busy machine the first map can take minutes)
    _wait(lambda: "p99" in lab.analysis._feas_md.content, timeout=300.0, step=0.1)
    rc.close()
    _wait(lambda: not s.labs)
    yield s
    s.stop()


def test_twenty_tabs_opened_and_closed_leave_nothing_behind(server: LabServer) -> None:
    """20 tabs, 5 closed within 0.2 s of connecting (while their lab is built): sessions, threads
    and memory return. (200 tabs, and how long they take: ``fjmpc-lab bench --class``.)"""
    gc.collect()
    idle, rss0 = _idle(server), _rss_mb()
    alive: list[weakref.ref] = []
    for i in range(20):
        quick = i % 4 == 0  # 5 of them close while their lab is still being built
        before = set(server.labs)
        rc = RawClient(server.port)
        if quick:
            time.sleep(0.2 * (i % 3) / 2)  # 0, 0.1 or 0.2 s: closed at different points of its build
        else:
            alive.append(weakref.ref(_new_lab(server, before)))
        rc.close()
    _wait(lambda: not server.labs and not server.building(), timeout=60.0)
    # one more tab, built by the same single builder after every earlier one: once it is up, a
    # late build of the quick tabs would have registered; there must be none once it closes
    with _tab(server):
        pass
    _wait(lambda: not server.labs and not server.building(), timeout=60.0)
    gc.collect()
    # a worker's thread that ended may still be winding down on a loaded machine: give it time
    _wait(lambda: _idle(server) == idle, timeout=60.0, step=0.1)
    assert _idle(server) == idle
    # built tabs are frozen out of the collector: the server collects them, and hands the freed
    # heap back to the OS, every TRIM_S; on a busy machine give it a few periods
    _wait(lambda: not [r for r in alive if r() is not None], timeout=120.0, step=0.5)
    _wait(lambda: _rss_mb() - rss0 < 50.0, timeout=120.0, step=0.5)


def test_one_tabs_flood_does_not_stop_another_tab(server: LabServer) -> None:
    """2,000 slider values in 0.2 s from one tab; another tab's K, sent mid-flood, applies, and the
    flood's last value sticks. (10,000 values, and how long the other tab waits: ``fjmpc-lab bench
    --class``; the server reads a flood at a share of its loop: on a busy machine 2,000 take a minute.)"""
    before = set(server.labs)  # the tabs of earlier tests may still be closing
    flood, other = RawClient(server.port), RawClient(server.port)
    try:
        _wait(lambda: len(set(server.labs) - before) == 2)
        a, b = (server.labs[cid] for cid in sorted(set(server.labs) - before))  # a: the flooding tab (first)
        uuid_a, uuid_b = handle_id(a.panel.inputs["K"]), handle_id(b.panel.inputs["K"])
        sent = threading.Event()
        read0 = server.gate.passed + sum(server.gate.dropped.values())

        def send() -> None:
            t0 = time.monotonic()
            for i in range(2_000):
                flood.send_gui_value(uuid_a, 100.0 + i)
                if i % 100 == 0:  # 10,000 a second (the pace of a flood, not a wait)
                    time.sleep(max(0.0, t0 + i / 10_000 - time.monotonic()))
            flood.send_gui_value(uuid_a, 777.0)
            sent.set()

        th = threading.Thread(target=send)
        th.start()
        # mid-flood: the server is reading it
        _wait(lambda: server.gate.passed + sum(server.gate.dropped.values()) - read0 > 200, timeout=60.0)
        other.send_gui_value(uuid_b, 1234.0)
        _wait(lambda: b.session.joint.K == 1234.0, timeout=60.0)
        th.join(60)
        assert sent.is_set()
        # the flood's last value sticks, once the paced reader has read it all (READ_SHARE of the loop)
        _wait(lambda: a.session.joint.K == 777.0, timeout=300.0)
        assert a.mailbox.wait_idle(30.0)
        assert a.session.joint.K == 777.0 and a.panel.inputs["K"].value == 777.0
        assert b.session.joint.K == 1234.0 and a.failed is None and b.failed is None
    finally:
        flood.close()
        other.close()


def test_nan_flood_and_reset_burst_leave_the_sender_responsive(server: LabServer) -> None:
    """10,000 NaN and 500 Reset clicks: refused/coalesced, and the sender's next change applies."""
    with _tab(server) as (rc, lab):
        k, reset = handle_id(lab.panel.inputs["K"]), handle_id(lab.panel.reset)
        for _ in range(10_000):
            rc.send_gui_value(k, math.nan)
        for _ in range(500):
            rc.send_gui_value(reset, True)
        rc.send_gui_value(k, 900.0)
        _wait(lambda: lab.session.joint.K == 900.0, timeout=60.0)  # once its share of the loop has read the flood
        assert lab.session.joint.K == 900.0
        assert len(lab.panel.refused) >= 1 and "nan" in lab.panel.refused[0]
        assert server.gate.dropped.get("GuiUpdateMessage", 0) >= 10_000


def test_relayed_and_unused_messages_are_dropped(server: LabServer) -> None:
    """GuiFormDirtyMessage (any uuid, any size) is neither relayed nor kept; nor are the others."""
    rc, watcher = RawClient(server.port), RawClient(server.port)
    try:
        server.wait_for_labs(2)
        buf = server.server._websock_server._broadcast_buffer
        kept = len(buf.message_from_id)
        got = watcher.received_bytes
        rss0 = _rss_mb()
        blob = "x" * 500_000
        for i in range(100):
            rc.send("GuiFormDirtyMessage", uuid=f"u{i}-{blob}")
        others = [
            ("GuiFormSubmitMessage", {"uuid": "f"}),
            ("CommandTriggerMessage", {"uuid": "c"}),
            ("GuiButtonHoldMessage", {"uuid": "b", "frequency": 10.0}),
            ("ShareUrlDisconnect", {}),
        ]
        dropped = {name: server.gate.dropped.get(name, 0) for name, _ in others}
        for name, fields in others:
            rc.send(name, **fields)
        _wait(lambda: server.gate.dropped.get("GuiFormDirtyMessage", 0) >= 100)
        # all of them read (a connection's messages are read in order, the last ones dropped too)
        _wait(lambda: all(server.gate.dropped.get(name, 0) > n for name, n in dropped.items()), timeout=60.0)
        frames = watcher.received_messages  # and the watcher has frames sent after them: a relay would be there
        _wait(lambda: watcher.received_messages > frames + 3, timeout=60.0)
        assert len(buf.message_from_id) == kept
        assert watcher.received_bytes - got < 1_000_000  # no 50 MB relayed to the other tab
        assert _rss_mb() - rss0 < 50.0
    finally:
        rc.close()
        watcher.close()


def test_uploads_are_bounded_as_they_arrive(server: LabServer) -> None:
    """A huge declared upload is refused at its start; parts beyond the declared size are dropped."""
    with _tab(server) as (rc, lab):
        up = handle_id(lab.panel.load)
        states = lab.client.gui._current_file_upload_states
        rc.send(
            "FileTransferStartUpload",
            source_component_uuid=up,
            transfer_uuid="big",
            filename="a.json",
            mime_type="application/json",
            part_count=630,
            size_bytes=315 * 2**20,
        )
        for i in range(20):
            rc.send(
                "FileTransferPart",
                source_component_uuid=up,
                transfer_uuid="big",
                part_index=i,
                content=b"\0" * 512 * 1024,
            )
        _wait(lambda: any("at most" in m for m in lab.panel.refused))
        assert "big" not in states
        # a small declared file whose parts lie about their size
        rc.send(
            "FileTransferStartUpload",
            source_component_uuid=up,
            transfer_uuid="liar",
            filename="b.json",
            mime_type="application/json",
            part_count=1,
            size_bytes=10,
        )
        rc.send(
            "FileTransferPart", source_component_uuid=up, transfer_uuid="liar", part_index=0, content=b"\0" * 400_000
        )
        _wait(lambda: server.gate.dropped.get("FileTransferPart", 0) >= 21)
        assert "liar" not in states and not server.gate._transfers
        assert lab.session.joint.K == 362.0  # nothing was loaded


@pytest.mark.parametrize(
    ("control", "raw"),
    [
        ("N_P", 200.199),
        ("N_P", 40.5),
        ("N_P", "40"),
        ("N_P", 1e400),
        ("safety", ""),
        ("safety", 0),
        ("safety", None),
        ("safety", "false"),
        ("controller", 5),
        ("Q_y", [1, 2]),
    ],
)
def test_values_are_checked_before_viser_casts_them(server: LabServer, control: str, raw: object) -> None:
    """Fractional and out-of-range integers and non-bool checkbox values are refused with a notice."""
    with _tab(server) as (rc, lab):
        before = lab.session.value(control)
        rc.send_gui_value(handle_id(lab.panel.inputs[control]), raw)
        _wait(lambda: len(lab.panel.refused) >= 1)
        assert f"'{control}'" in lab.panel.refused[-1]
        assert lab.mailbox.wait_idle()
        assert lab.session.value(control) == before and lab.session.safety_on


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_leaves_no_child_process(sig: int) -> None:
    """``fjmpc-lab serve`` stopped by SIGTERM or Ctrl-C ends its analysis worker processes too, at once,
    and leaves nothing for the resource tracker to clean up (no "leaked semaphore" warning)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "fjmpc_lab.cli", "serve", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = ""
        t0 = time.monotonic()
        while "open http" not in line and time.monotonic() - t0 < 120:  # (imports on a busy machine)
            line = proc.stdout.readline()
        port = int(line.split("http://127.0.0.1:")[1].split()[0])
        rc = RawClient(port)

        def children() -> set[int]:
            out = set()
            for task in os.listdir(f"/proc/{proc.pid}/task"):
                with open(f"/proc/{proc.pid}/task/{task}/children") as f:
                    out |= {int(p) for p in f.read().split()}
            return out

        _wait(lambda: len(children()) >= 2, timeout=30.0, step=0.1)  # the maps' worker processes
        kids = children()
        rc.close()
        proc.send_signal(sig)
        assert proc.wait(30) == 0  # Ctrl-C used to take about a minute
        _wait(lambda: not [k for k in kids if os.path.exists(f"/proc/{k}") and "zombie" not in _state(k)], 30.0)
        rest = proc.stdout.read()  # everything printed after start-up, the shutdown's warnings included
        assert "leaked" not in rest and "Traceback" not in rest, rest[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/status") as f:
            return f.read().lower()
    except OSError:
        return "zombie"


def test_a_parameter_file_is_checked_against_every_controller_it_names() -> None:
    """A 3-entry Q_y for mpc-fast (not the current controller) refuses the whole file."""
    import json

    from fjmpc_lab.errors import ParameterError
    from fjmpc_lab.session.lab_session import LabSession

    s = LabSession("sp")
    doc = json.loads(s.to_json())
    doc["gains"]["mpc-fast"]["Q_y"] = [1.0, 2.0, 3.0]
    with pytest.raises(ParameterError, match=r"gains\.mpc-fast\.Q_y"):
        s.load_json(json.dumps(doc))
    assert s.gains_by_controller["mpc-fast"].Q_y == (1.0, 5e-3)
    s.set_value("controller", "mpc-fast")  # still switchable: nothing was loaded
    assert s.controller_name == "mpc-fast"


def test_a_refused_horizon_names_the_parameter_that_was_changed() -> None:
    """With N_P = 200 and N_C = 50, N_P = 10 is refused as N_P (not as N_C)."""
    from fjmpc_lab.errors import ParameterError
    from fjmpc_lab.session.lab_session import LabSession

    s = LabSession("mpc-fast")
    s.set_value("N_P", 200)
    s.set_value("N_C", 50)
    with pytest.raises(ParameterError, match=r"parameter 'N_P' must be an integer in \[N_C=50"):
        s.set_value("N_P", 10)
    assert s.gains.N_P == 200


def test_attacks_log_one_bounded_line_each(server: LabServer, caplog) -> None:  # noqa: ANN001
    """Bare TCP connects and 1 MB values: a few short lines, no traceback, no value echoed."""
    import logging
    import socket

    caplog.set_level(logging.INFO)
    for _ in range(30):
        with socket.create_connection(("127.0.0.1", server.port)):
            pass
    with _tab(server) as (rc, lab):
        huge = "9" * 1_000_000
        dropped = server.gate.dropped.get("GuiUpdateMessage", 0)
        for _ in range(5):
            rc.send_gui_value(handle_id(lab.panel.inputs["K"]), huge)
        rc.send_gui_value(handle_id(lab.panel.inputs["K"]), 900.0)  # read after them: once it applies, all were
        _wait(lambda: server.gate.dropped.get("GuiUpdateMessage", 0) >= dropped + 5 and lab.panel.refused, 60.0)
        _wait(lambda: lab.session.joint.K == 900.0, timeout=60.0)
    records = [r for r in caplog.records if r.name.startswith(("fjmpc_lab", "websockets", "asyncio"))]
    ops = [r for r in records if r.name == "fjmpc_lab.oplog"]  # the operator's lines: a join, a leave, the refusals
    assert len(records) - len(ops) <= 10
    assert len(ops) <= 2 + oplog.BURST and all("999" not in r.getMessage() for r in ops)  # bounded, no value echoed
    assert all(r.exc_info is None and len(r.getMessage()) <= 400 for r in records)
    assert all(len(m) <= 300 for m in lab.panel.refused)


def test_the_viser_internals_the_lab_relies_on_are_there(server: LabServer) -> None:
    """The adapter's checks pass on the installed viser and fail loudly on one without them."""
    from fjmpc_lab.app.infra import viser_adapter

    viser_adapter.check_compatible(server.server)  # raises on a viser that moved them

    class Bare:
        pass

    with pytest.raises(viser_adapter.ViserIncompatible, match="_websock_server"):
        viser_adapter.check_compatible(Bare())  # type: ignore[arg-type]


def test_pushed_frames_go_on_the_wire_as_viser_would_serialise_them() -> None:
    """``push``'s short-cut serialisation gives viser's own wire dict and binary buffers, for a
    uPlot data tuple (one array a strided view), a pose update and values that are no arrays."""
    import numpy as np
    from viser import _messages

    from fjmpc_lab.app.infra import viser_adapter

    rng = np.random.default_rng(3)
    column = rng.random((200, 3)).astype(np.float32)[:, 1]  # not contiguous: copied to be sent
    series = tuple(rng.random(200).astype(np.float32) for _ in range(4))
    plot = _messages.GuiUpdateMessage("uuid-1", {"data": (*series, column)})
    poses = _messages.SceneNodeUpdateMessage(
        "/joint/parts",
        {
            "batched_wxyzs": rng.random((12, 4)).astype(np.float32),
            "batched_positions": rng.random((12, 3)),
            "visible": True,
            "label": "τ_m",
            "scale": np.float32(0.5),
        },
    )
    poses.owner = "client-7"
    for msg in (plot, poses):
        ref: list[memoryview] = []
        fast: list[memoryview] = []
        expected = type(msg).as_serializable_dict(msg, ref)
        wire = viser_adapter._Wire(weakref.ref(msg))
        assert wire(fast) == expected
        assert [bytes(b) for b in fast] == [bytes(b) for b in ref] and len(ref) >= 2
        assert wire() == type(msg).as_serializable_dict(msg)  # arrays inlined


def test_pushes_keep_viser_s_coalescing_key_per_handle() -> None:
    """A handle's later pushes carry the key viser itself would give them (so a newer frame
    still replaces an unsent older one), for each set of properties pushed."""
    from types import SimpleNamespace

    import numpy as np
    from viser import _messages

    from fjmpc_lab.app.infra.viser_adapter import push

    sent: list = []
    api = SimpleNamespace(_websock_interface=SimpleNamespace(queue_message=sent.append))
    impl = SimpleNamespace(uuid="plot-1", props=SimpleNamespace(), gui_api=api)
    handle = SimpleNamespace(_impl=impl)
    z = np.zeros(3, dtype=np.float32)
    for props in ({"data": (z, z)}, {"data": (z, z)}, {"title": "x", "data": (z,)}, {"data": (z, z, z)}):
        push(handle, **props)
        fresh = _messages.GuiUpdateMessage("plot-1", dict(props))
        assert sent[-1].redundancy_key() == fresh.redundancy_key()
    assert sent[0].redundancy_key() == sent[1].redundancy_key() != sent[2].redundancy_key()
    assert impl.props.data is sent[-1].updates["data"]
    gc.collect()
    gc.disable()  # a pushed message is freed when the last reference goes: no cycle left for the collector
    try:
        last = weakref.ref(sent[-1])
        sent.clear()
        assert last() is None
    finally:
        gc.enable()


def test_a_registered_controller_appears_in_the_lab_with_its_own_controls(server: LabServer) -> None:
    """A controller registered at run time is offered by a new tab's dropdown; its gains are enabled."""
    from fjmpc_lab.engine.controllers import register, unregister
    from fjmpc_lab.engine.controllers.motor_pd import MotorPD

    class _Stiff(MotorPD):
        """Test-only: the motor-side PD with a stiffer preset."""

        name = "test-stiff-pd"
        preset = {"omega_n": 20.0, "zeta": 0.7}

    register(_Stiff)
    try:
        with _tab(server) as (rc, lab):
            dropdown = lab.panel.inputs["controller"]
            assert "test-stiff-pd" in dropdown.options
            rc.send_gui_value(handle_id(dropdown), "test-stiff-pd")
            _wait(lambda: lab.session.controller_name == "test-stiff-pd")
            assert lab.mailbox.wait_idle()
            assert lab.session.gains.omega_n == 20.0 and lab.panel.inputs["omega_n"].value == 20.0
            enabled = {n for n, h in lab.panel.inputs.items() if not h.disabled}
            assert {"omega_n", "zeta"} <= enabled and not {"N_P", "gamma_rf", "Q_y"} & enabled
    finally:
        unregister("test-stiff-pd")


def test_a_burst_of_pause_clicks_toggles_by_their_count(server: LabServer) -> None:
    """Coalescing must not turn two clicks into one: an even burst leaves the run as it was."""
    with _tab(server) as (rc, lab):
        pause = handle_id(lab.panel.pause)
        passed = server.gate.passed
        for _ in range(40):
            rc.send_gui_value(pause, True)
        _wait(lambda: server.gate.passed >= passed + 40)  # all 40 clicks were handled (and queued)
        assert lab.mailbox.wait_idle() and not lab.session.paused
        passed = server.gate.passed
        for _ in range(41):
            rc.send_gui_value(pause, True)
        _wait(lambda: server.gate.passed >= passed + 41)  # (the first click alone pauses: wait for all 41)
        assert lab.mailbox.wait_idle() and lab.session.paused
