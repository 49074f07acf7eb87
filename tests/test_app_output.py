"""Per-tab output is bounded: a tab that reads slowly gets frames skipped and exports refused,
never an unbounded queue in the server; a tab that reads normally still gets its exports."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from _util import stop_process, wait

from fjmpc_lab.devtools.slowclient import SlowTab, rss_mb

pytestmark = pytest.mark.filterwarnings("ignore:Queued a .* on a closed connection")

SLOW = 0.5e6  #: the slow tab's reading rate [B/s]
CLICKS_S = 0.25  #: between its Export CSV clicks [s]
RUN_S = 25.0  #: how long it clicks [s]
BOUND_MB = 150.0  #: the server's RSS growth allowed meanwhile [MB] (unbounded, it was +490 MB in 25 s)


@pytest.fixture
def server_process():
    """``fjmpc-lab serve`` on a free port of 127.0.0.1, in its own process (its RSS is the server's alone)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    script = Path(sys.executable).with_name("fjmpc-lab")
    p = subprocess.Popen(
        [str(script), "serve", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ},
    )

    def page() -> bool:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as r:
                return r.status == 200
        except OSError:
            return p.poll() is not None

    try:
        wait(page, timeout=60)
        assert p.poll() is None, p.stderr.read() if p.stderr else ""
        yield port, p.pid
    finally:
        stop_process(p)


def test_a_slow_tab_clicking_export_keeps_the_server_bounded(server_process) -> None:  # noqa: ANN001
    """A tab reading at 0.5 MB/s clicks Export CSV 4 times a second for 25 s: the server's
    RSS stays within +150 MB of what it was with the tab's page loaded, the tab is told
    its exports are refused (naming the limit), and a normal tab beside it gets its exports."""
    port, pid = server_process
    slow = SlowTab(port, SLOW)
    normal = None
    try:
        slow.wait_page()
        base = rss_mb(pid)
        normal = SlowTab(port, None)
        normal.wait_page()
        peak, clicks, end = base, 0, time.monotonic() + RUN_S
        while time.monotonic() < end:
            slow.click_export()
            if clicks % 8 == 0:  # every 2 s: the normal tab exports too
                normal.click_export()
            clicks += 1
            slow.scan()
            normal.scan()
            peak = max(peak, rss_mb(pid))
            time.sleep(CLICKS_S)  # the pace of the slow tab's clicks (an impatient student), not a wait for a result
        assert peak - base < BOUND_MB, f"server RSS {base:.0f} -> {peak:.0f} MB"
        wait(lambda: slow.scan() or slow.refusals(), timeout=60)
        refusal = slow.refusals()[0]
        assert "still being sent to this tab" in refusal and "MiB" in refusal and "\n" not in refusal
        wait(lambda: normal.scan() or len(normal.downloads) >= 3, timeout=60)  # of its ~13 clicks
        assert all(name.startswith("fjmpc_lab_run_") and name.endswith(".csv") for name in normal.downloads)
    finally:
        slow.close()
        if normal is not None:
            normal.close()


def test_a_congested_tab_skips_frames_and_its_queue_stays_small(lab_server) -> None:  # noqa: ANN001
    """In the server: a slow tab's live frames are skipped (counted) while its socket is
    behind, viser's queue for it stays a few hundred messages however often it clicks
    Export (each export is 1-2 MB of parts), and its exports after the first are refused."""
    before = set(lab_server.labs)
    slow = SlowTab(lab_server.port, 0.2e6)
    try:
        wait(lambda: set(lab_server.labs) - before)
        (cid,) = set(lab_server.labs) - before
        lab = lab_server.labs[cid]
        wait(lambda: lab.session.t > 3.0)  # a CSV of ~0.7 MB at least
        slow.wait_page(timeout=120)
        buf = lab.client._websock_connection.get_message_buffer()
        most = 0
        end = time.monotonic() + 10.0
        while time.monotonic() < end:
            slow.click_export()
            slow.scan()
            most = max(most, len(buf.message_from_id))
            time.sleep(0.25)  # the pace of its clicks, 4 a second for 10 s, not a wait for a result
        wait(lambda: lab.frames_dropped > 0)
        wait(lambda: any(r.startswith("Export refused: the last export") for r in lab.panel.refused))
        assert most < 500, f"{most} messages queued for the slow tab"
    finally:
        slow.close()


def test_a_download_is_busy_until_it_has_left_the_queue() -> None:
    """``download_busy`` is None for a tab with nothing queued, names the limit while its last
    download's last part is still in viser's buffer, and is None again once that part is sent."""
    from fjmpc_lab.app.infra.viser_adapter import download_busy, send_download
    from fjmpc_lab.app.server import serve

    server = serve(port=0, block=False)
    tab = SlowTab(server.port, None)
    try:
        (lab,) = server.wait_for_labs(1, timeout=60)
        client = lab.client
        assert download_busy(client) is None
        buf = client._websock_connection.get_message_buffer()
        with client.atomic():  # the sender holds back while the block is open: the parts stay queued
            send_download(client, [("a.csv", b"x" * 3_000_000), ("b.txt", b"")])
            why = download_busy(client)
            assert why is not None and "still being sent" in why and "2 MiB" in why
            assert sum(type(m).__name__ == "FileTransferPart" for m in buf.message_from_id.values()) == 3
        wait(lambda: download_busy(client) is None, timeout=30)
        wait(lambda: tab.scan() or tab.downloads == ["a.csv", "b.txt"], timeout=30)
    finally:
        tab.close()
        server.stop()
