"""A tab on a slow connection, for tests and for measuring the server's memory (no browser).

``SlowTab`` is a ``RawClient`` behind a local proxy that reads from the server at a fixed
rate [B/s] through a socket with a small receive buffer, so the server's writes to it back
up as they would to a student's tab on a bad link. It finds the "Export run as CSV" button
in the page it receives and can click it as a browser would.

``python -m fjmpc_lab.devtools.slowclient PORT PID [RATE_BPS] [CLICKS_PER_S] [SECONDS]``
clicks Export CSV on a server at 127.0.0.1:PORT and prints the server's resident memory
(/proc/PID/status VmRSS) every few seconds, and the export refusals the tab was sent.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import msgspec.msgpack

from fjmpc_lab.devtools.rawclient import RawClient

EXPORT_LABEL = "Export run as CSV"


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` [MB] (from /proc; no psutil needed)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for process {pid}")


class ThrottledProxy:
    """One connection to 127.0.0.1:``port``, relayed; server→client at most ``rate`` B/s.

    The server-side socket has a ``rcvbuf`` [B] receive buffer, so little more than that
    waits in the kernel: the rest stays in the server's write buffers.
    """

    def __init__(self, port: int, rate: float, *, rcvbuf: int = 16 * 1024, chunk: int = 8 * 1024) -> None:
        self.rate, self.chunk = rate, chunk
        self._listen = socket.create_server(("127.0.0.1", 0))
        self.port = int(self._listen.getsockname()[1])
        self._upstream = socket.socket()
        self._upstream.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)  # before connect: the window
        self._upstream.connect(("127.0.0.1", port))
        self._down: socket.socket | None = None
        self._stop = threading.Event()
        self.relayed = 0  # server→client bytes so far [B]
        threading.Thread(target=self._accept, name="slowproxy", daemon=True).start()

    def _accept(self) -> None:
        self._down, _ = self._listen.accept()
        threading.Thread(target=self._pump, args=(self._down, self._upstream, None), daemon=True).start()
        self._pump(self._upstream, self._down, self.rate)

    def _pump(self, src: socket.socket, dst: socket.socket, rate: float | None) -> None:
        t0 = time.monotonic()
        sent = 0
        try:
            while not self._stop.is_set():
                data = src.recv(self.chunk)
                if not data:
                    break
                dst.sendall(data)
                if rate is not None:
                    sent += len(data)
                    self.relayed = sent
                    ahead = sent / rate - (time.monotonic() - t0)
                    if ahead > 0:
                        time.sleep(ahead)
        except OSError:
            pass
        finally:
            self.close()

    def close(self) -> None:
        """Close both sides (the server sees the tab go)."""
        self._stop.set()
        for s in (self._down, self._upstream, self._listen):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass


def _messages(frame: bytes) -> list[dict[str, Any]]:
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    body = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed], max_output_size=size)
    out = msgspec.msgpack.decode(body).get("messages", [])
    return out if isinstance(out, list) else []


class SlowTab:
    """A raw tab reading at ``rate`` B/s (None: at full speed, without the proxy).

    Attributes:
        client: the ``RawClient`` (its ``received_bytes`` count what got through).
        export_uuid: the Export CSV button's id, once its page arrived.
        notifications: the (title, body) of every notification received.
        downloads: the file names of the downloads started for this tab.
    """

    def __init__(self, port: int, rate: float | None) -> None:
        self.proxy = ThrottledProxy(port, rate) if rate is not None else None
        self.client = RawClient(self.proxy.port if self.proxy is not None else port, keep=True)
        self.export_uuid: str | None = None
        self.notifications: list[tuple[str, str]] = []
        self.downloads: list[str] = []
        self._seen = 0
        self._lock = threading.Lock()

    def scan(self) -> None:
        """Read the frames received since the last scan (then dropped: the tab keeps no page)."""
        with self._lock:
            frames = self.client.frames or []
            new, self._seen = frames[self._seen :], len(frames)
            for i in range(len(frames) - len(new), len(frames)):
                frames[i] = b""  # read once: a long run keeps no copy of what it received
            for f in new:
                if not f:
                    continue
                for m in _messages(f):
                    kind, props = m.get("type"), m.get("props") or {}
                    if kind == "GuiButtonMessage" and props.get("label") == EXPORT_LABEL:
                        self.export_uuid = m.get("uuid")
                    elif kind == "NotificationShowMessage":
                        self.notifications.append((str(props.get("title", "")), str(props.get("body", ""))))
                    elif kind == "FileTransferStartDownload":
                        self.downloads.append(str(m.get("filename")))

    def wait_page(self, timeout: float = 60.0) -> None:
        """Block until the Export button arrived."""
        end = time.monotonic() + timeout
        while self.export_uuid is None:
            if time.monotonic() > end:
                raise TimeoutError(f"the lab page did not arrive within {timeout} s")
            time.sleep(0.2)
            self.scan()

    def click_export(self) -> None:
        """Click Export CSV, as a browser does."""
        assert self.export_uuid is not None, "wait_page() first"
        self.client.send_gui_value(self.export_uuid, True)

    def refusals(self) -> list[str]:
        """The export refusals received so far (title: body)."""
        return [f"{t}: {b}" for t, b in self.notifications if t.startswith("Export refused")]

    def close(self) -> None:
        """Close the tab."""
        if self.proxy is not None:
            self.proxy.close()
        self.client.close()


def _main(argv: list[str] | None = None) -> None:
    import sys

    args = sys.argv[1:] if argv is None else argv
    port, pid = int(args[0]), int(args[1])
    rate = (None if args[2] == "full" else float(args[2])) if len(args) > 2 else 0.5e6
    clicks = float(args[3]) if len(args) > 3 else 4.0
    seconds = float(args[4]) if len(args) > 4 else 30.0
    base = rss_mb(pid)
    tab = SlowTab(port, rate)
    tab.wait_page()
    speed = "full speed" if rate is None else f"{rate / 1e6:g} MB/s"
    print(
        f"slowclient: server RSS {base:.0f} MB before, page arrived at {rss_mb(pid):.0f} MB; reading at {speed}, "
        f"{clicks:g} Export CSV clicks a second for {seconds:g} s",
        flush=True,
    )
    t0 = time.monotonic()
    peak, next_print = 0.0, 0.0
    while (t := time.monotonic() - t0) < seconds:
        tab.click_export()
        tab.scan()
        peak = max(peak, rss := rss_mb(pid))
        if t >= next_print:
            print(
                f"  t = {t:5.1f} s  server RSS {rss:6.0f} MB  received {tab.client.received_bytes / 1e6:6.1f} MB  "
                f"downloads {len(tab.downloads)}  refusals {len(tab.refusals())}",
                flush=True,
            )
            next_print += 5.0
        time.sleep(1.0 / clicks)
    tab.close()
    time.sleep(15.0)
    print(
        f"slowclient: peak {peak:.0f} MB (+{peak - base:.0f} MB); 15 s after the tab left {rss_mb(pid):.0f} MB; "
        f"refusals {len(tab.refusals())}" + (f", e.g. {tab.refusals()[0]!r}" if tab.refusals() else ""),
        flush=True,
    )


if __name__ == "__main__":
    _main()
