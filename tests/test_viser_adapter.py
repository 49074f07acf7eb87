"""viser's internals stay in ``app.infra.viser_adapter``: every private name it uses is in its
``INTERNALS`` table and checked at start; a missing shortcut falls back to viser's public API,
a missing guard refuses to start, an untested minor version with every name present starts."""

from __future__ import annotations

import ast
import logging
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import viser
from _util import wait

import fjmpc_lab
from fjmpc_lab.app.infra import viser_adapter as va

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")

PACKAGE = Path(fjmpc_lab.__file__).parent
ADAPTER = Path(va.__file__)


def _private_names_used(tree: ast.Module) -> set[str]:
    """The private names the adapter's code uses outside its ``INTERNALS`` table: attributes
    not on ``self``, private modules and names imported, and private names spelled as strings
    (``getattr``, ``__dict__``), less the adapter's own (its ``self._…``, ``_fjmpc_…``)."""
    (table,) = (
        n
        for n in tree.body
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "INTERNALS" for t in n.targets)
    )
    nodes = [n for top in tree.body if top is not table for n in ast.walk(top)]
    own = {
        n.attr for n in nodes if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "self"
    }

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith(("__", "_fjmpc_")) and name not in own

    found: set[str] = set()
    for n in nodes:
        if (
            isinstance(n, ast.Attribute)
            and private(n.attr)
            and not (isinstance(n.value, ast.Name) and n.value.id == "self")
        ):
            found.add(n.attr)
        elif isinstance(n, ast.Constant) and isinstance(n.value, str) and private(n.value):
            found.add(n.value)
        elif isinstance(n, ast.ImportFrom) and n.module and n.module != "__future__":
            if any(p.startswith("_") for p in n.module.split(".")):
                found.add(n.module)
            found |= {f"{n.module}.{a.name}" for a in n.names if a.name.startswith("_")}
    return found


def test_the_table_lists_exactly_the_private_names_the_adapter_uses() -> None:
    """A new private use in the adapter cannot be left out of ``check_compatible``, nor a stale one kept."""
    used = _private_names_used(ast.parse(ADAPTER.read_text()))
    listed = {i.name for i in va.INTERNALS}
    assert {"_impl", "_cached_redundancy_key", "_handle_incoming_message", "viser._messages"} <= used
    assert used == listed, f"used, not in INTERNALS: {sorted(used - listed)}; listed, not used: {sorted(listed - used)}"


def test_no_viser_private_name_outside_the_adapter() -> None:
    """Only the adapter touches viser's private API (``._impl`` and every other private name it
    knows, or a private viser module): the views ask it for a handle's id (``handle_id``)."""
    names = {i.name for i in va.INTERNALS if not i.name.startswith("viser.")} | {"_impl"}
    attrs = r"\.(" + "|".join(sorted(names)) + r")\b"
    use = re.compile(attrs + r"|\bviser(\.\w+)*\._(?!_)\w+|from viser[.\w]* import .*\b_\w+")  # (not __version__)
    assert use.search(ADAPTER.read_text())  # the pattern finds the adapter's own uses
    found = [
        f"{f.relative_to(PACKAGE.parent)}:{k}: {line.strip()}"
        for f in sorted(PACKAGE.rglob("*.py"))
        if f != ADAPTER
        for k, line in enumerate(f.read_text().splitlines(), 1)
        if use.search(line)
    ]
    assert not found, "\n".join(found)


def test_the_installed_viser_has_every_internal_and_keeps_every_shortcut_on(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="fjmpc_lab.app")
    assert [i.name for i in va.INTERNALS if not va._present(i, None)] == []
    assert va.check_compatible() == []
    assert all(va.FAST.values())
    assert set(va.FAST) == set(va.FALLBACK) == {i.shortcut for i in va.INTERNALS if i.shortcut}
    assert not caplog.records  # a tested viser: nothing to say


def test_the_fast_paths_are_used_by_default(lab, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    """With the installed viser, a live tab's frames go out grouped on the event loop, serialised
    by ``_Wire`` and with the handle's cached coalescing key."""
    rc, lab = lab
    wires = []
    grouped = []

    class CountedWire(va._Wire):
        __slots__ = ()

        def __init__(self, ref: object) -> None:
            super().__init__(ref)  # type: ignore[arg-type]
            wires.append(1)

    init = va.frame.__init__

    def counted_frame(self: va.frame, client: viser.ClientHandle) -> None:
        init(self, client)
        grouped.append(self._atomic is None)

    monkeypatch.setattr(va, "_Wire", CountedWire)
    monkeypatch.setattr(va.frame, "__init__", counted_frame)
    pushes = lab.plots.pushes
    wait(lambda: lab.plots.pushes > pushes + 3 and len(wires) > 10 and len(grouped) > 3)
    assert all(grouped)  # every frame of a tick: on the loop, no cross-thread wake-up
    assert lab.plots.torque._impl.__dict__["_fjmpc_keys"]  # the plot keeps its coalescing keys


@pytest.fixture
def restore_fast(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Put viser back as installed and the shortcuts as they were after the test."""
    yield
    monkeypatch.undo()
    va.check_compatible()


def test_a_missing_shortcut_internal_falls_back_to_viser_s_public_api(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, restore_fast: None
) -> None:
    """A viser whose scene handles send their updates elsewhere and whose messages cache no
    coalescing key (both wrapped here, so viser itself still works) starts the lab with one log line; the pushes
    then take viser's public path and still reach the tab."""
    from fjmpc_lab.app.server import LabServer
    from fjmpc_lab.devtools.rawclient import RawClient

    redundancy_key = viser._messages.Message.redundancy_key
    monkeypatch.setattr(viser._messages.Message, "redundancy_key", lambda self: redundancy_key(self))
    queue_update = viser.SceneNodeHandle._queue_update
    monkeypatch.setattr(viser.SceneNodeHandle, "_queue_update", lambda self, *a: queue_update(self, *a))
    caplog.set_level(logging.INFO, logger="fjmpc_lab.app")
    server = LabServer(port=0)
    try:
        lines = [r.getMessage() for r in caplog.records if r.name == "fjmpc_lab.app"]
        assert len(lines) == 1 and "shortcuts off" in lines[0] and "\n" not in lines[0]
        assert "_queue_scene_message" in lines[0] and "_cached_redundancy_key" in lines[0]
        assert "viser's property assignment" in lines[0] and "viser's coalescing keys" in lines[0]
        assert not va.FAST["push"] and not va.FAST["key"] and va.FAST["wire"] and va.FAST["frame"]
        rc = RawClient(server.port, keep=True)
        try:
            wait(lambda: server.labs)
            (lab,) = server.labs.values()
            plot = va.handle_id(lab.plots.torque).encode()
            pushes = lab.plots.pushes
            wait(lambda: lab.plots.pushes > pushes + 3)
            seen = len(rc.frames or [])
            wait(lambda: any(plot in p and b"GuiUpdateMessage" in p for p in rc.payloads()[seen:]))
        finally:
            rc.close()
        assert not lab.plots.torque._impl.__dict__.get("_fjmpc_keys")  # viser's own path, no cached key
    finally:
        server.stop()


def test_a_missing_gate_hook_refuses_to_start_with_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], restore_fast: None
) -> None:
    """A viser without the incoming-message hook the gate replaces is refused (``serve`` says why in
    one line and exits 1), and the viser server it had started is stopped."""
    import socket

    from fjmpc_lab.app.server import LabServer
    from fjmpc_lab.cli import main

    monkeypatch.delattr(viser.infra.WebsockMessageHandler, "_handle_incoming_message")
    with pytest.raises(va.ViserIncompatible) as refused:
        LabServer(port=0)
    assert "_handle_incoming_message (the gate)" in str(refused.value) and "\n" not in str(refused.value)
    with socket.socket() as s:  # a fixed port, refused: it is free again at once
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["serve", "--port", str(port)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("fjmpc-lab: error: ") and "_handle_incoming_message" in err and "\n" not in err
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def _wrapped(cls: type, name: str) -> object:
    """``cls.name`` behind a lambda: viser still works, but its code no longer shows what it uses."""
    inner = getattr(cls, name)
    return lambda *a, **k: inner(*a, **k)


@pytest.mark.parametrize(
    ("owner", "name", "refused"),
    [
        ("WebsockServer", "_background_worker", "_handle_incoming_message (the gate)"),
        ("WebsockServer", "_handle_incoming_message", "_incoming_handlers (share refusal)"),
        ("GuiApi", "__init__", "_current_file_upload_states (the upload bound)"),
    ],
)
def test_each_guard_refuses_a_viser_without_its_internal(
    monkeypatch: pytest.MonkeyPatch, restore_fast: None, owner: str, name: str, refused: str
) -> None:
    """The gate, the share refusal and the upload bound each refuse a viser that no longer uses the
    internal they hook (a hook set where viser does not look would guard nothing)."""
    cls = getattr(viser.infra, owner, None) or getattr(viser, owner)
    monkeypatch.setattr(cls, name, _wrapped(cls, name))
    with pytest.raises(va.ViserIncompatible, match=re.escape(refused)):
        va.check_compatible()


def test_an_untested_minor_version_with_every_internal_starts_with_a_note(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, restore_fast: None
) -> None:
    from fjmpc_lab.app.server import LabServer

    monkeypatch.setattr(viser, "__version__", "1.9.0")
    caplog.set_level(logging.INFO, logger="fjmpc_lab.app")
    server = LabServer(port=0)
    try:
        lines = [r.getMessage() for r in caplog.records if r.name == "fjmpc_lab.app"]
        assert lines == ["viser 1.9.0 (tested: 1.1): untested, but every viser internal fjmpc-lab uses is present"]
        assert all(va.FAST.values())
    finally:
        server.stop()
    monkeypatch.delattr(viser.infra.WebsockMessageHandler, "_handle_incoming_message")
    with pytest.raises(va.ViserIncompatible, match=r"^viser 1\.9\.0 \(tested: 1\.1\): .*_handle_incoming_message"):
        va.check_compatible()
