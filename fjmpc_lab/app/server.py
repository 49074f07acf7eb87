"""``fjmpc-lab serve``: the viser server with one lab per browser tab.

- binds 127.0.0.1 unless another host is asked for (viser's own default is 0.0.0.0);
- never opens a public share tunnel: the share-URL request handlers are removed from the
  websocket server and ``request_share_url`` is disabled on the instance, so a raw client
  that sends ``ShareUrlRequest`` gets a refusal notification, not a tunnel;
- a session per client (``on_client_connect``), freed on disconnect; a reload is a new
  client and so a fresh session;
- one scheduler thread steps all sessions; eigen/analysis refreshes run in a small pool.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import logging
import sys
import threading
import time
import warnings

import viser
from viser import _messages

from fjmpc_lab.app.lab import ClientLab
from fjmpc_lab.app.scheduler import Scheduler

log = logging.getLogger("fjmpc_lab.app")
# a frame may be pushed while its tab is closing; viser then warns once per client
warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")


def _preimport() -> None:
    try:
        import fjmpc_lab.app.analysis_tab  # noqa: F401
    except Exception:  # reported when a client connects
        pass


class ShareRefused(RuntimeError):
    """Raised by the disabled ``request_share_url``: this lab never opens a public tunnel."""


def disable_share_tunnel(server: viser.ViserServer, on_request=None) -> None:
    """Make ``server`` refuse share-URL requests from any client, on the server side.

    viser registers handlers for ``ShareUrlRequest`` / ``ShareUrlDisconnect`` that open a
    tunnel to share.viser.studio; they are replaced by ``on_request(client_id)`` (if
    given), and ``server.request_share_url`` raises ``ShareRefused``.
    """

    def refused(*_args: object, **_kwargs: object) -> None:
        raise ShareRefused("fjmpc-lab does not open public share URLs")

    server.request_share_url = refused  # type: ignore[method-assign]
    ws = server._websock_server
    for msg_cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        if msg_cls in ws._incoming_handlers:
            ws.unregister_handler(msg_cls)

    def handler(client_id: int, _msg: object) -> None:
        log.warning("share-URL request from client %s refused", client_id)
        if on_request is not None:
            on_request(client_id)

    ws.register_handler(_messages.ShareUrlRequest, handler)


class LabServer:
    """A running lab server.

    Attributes
    ----------
    server : viser.ViserServer
    scheduler : Scheduler
    labs : dict
        Client id -> ``ClientLab`` of each connected tab.
    share_requests_refused : int
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8080) -> None:
        # the loop thread and viser's event loop share the GIL; hand it over every 1 ms
        # instead of 5 ms so neither waits long for the other (measured: +2 Hz scene rate
        # and real time held with 30 sessions)
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.001))
        self.server = viser.ViserServer(host=host, port=port, label="fjmpc-lab", verbose=False)
        self.host = host
        self.labs: dict[int, ClientLab] = {}
        self.share_requests_refused = 0
        self._lock = threading.Lock()
        self._phase = itertools.count()
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="fjmpc-analysis")
        self.scheduler = Scheduler()
        disable_share_tunnel(self.server, self._on_share_request)
        self.server.gui.configure_theme(show_share_button=False)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self.scheduler.start()
        # the Analysis tab's imports take ~2 s: load them now, not at the first client
        threading.Thread(target=_preimport, name="fjmpc-lab-preimport", daemon=True).start()

    @property
    def port(self) -> int:
        """The port actually bound (useful with port=0)."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The page's address."""
        host = "127.0.0.1" if self.host in ("127.0.0.1", "localhost") else self.host
        return f"http://{host}:{self.port}"

    def _connect(self, client: viser.ClientHandle) -> None:
        phase = (next(self._phase) * 0.618) % 1.0  # spread the UI work of many sessions
        try:
            lab = ClientLab(client, self.pool, phase=phase)
        except Exception:
            log.exception("could not build the lab for client %s", client.client_id)
            return
        with self._lock:
            self.labs[client.client_id] = lab
        self.scheduler.add(client.client_id, lab)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        lab = self.labs.get(client.client_id)
        if lab is not None:
            lab.closed = True
        self.scheduler.remove(client.client_id)
        with self._lock:
            self.labs.pop(client.client_id, None)

    def _on_share_request(self, client_id: int) -> None:
        self.share_requests_refused += 1
        lab = self.labs.get(client_id)
        if lab is not None:
            lab.client.add_notification("Share URL refused", "this lab never opens a public tunnel", color="red",
                                        auto_close_seconds=8.0)  # fmt: skip

    def wait_for_labs(self, n: int, timeout: float = 20.0) -> list[ClientLab]:
        """Block until at least ``n`` labs are connected; returns them (oldest first)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                labs = list(self.labs.values())
            if len(labs) >= n:
                return labs
            time.sleep(0.02)
        raise TimeoutError(f"{n} lab sessions did not connect within {timeout} s")

    def stop(self) -> None:
        """Stop the loop, the analysis pool and the server (frees the port)."""
        self.scheduler.stop()
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.server.stop()


def serve(host: str = "127.0.0.1", port: int = 8080, *, block: bool = True) -> LabServer:
    """Start the lab at ``http://host:port`` and print the URL.

    Parameters
    ----------
    host : str
        Interface to bind; 127.0.0.1 (this machine only) unless asked otherwise.
    port : int
        TCP port; 0 picks a free one (see ``.port``).
    block : bool
        Serve until Ctrl-C (then stop) if True; else return the running server at once.

    Returns
    -------
    LabServer
        With ``.port``, ``.url`` and ``.stop()``.
    """
    lab = LabServer(host, port)
    print(f"fjmpc-lab: open {lab.url} in a browser (Ctrl-C to stop)", flush=True)
    if not block:
        return lab
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("fjmpc-lab: stopping", flush=True)
    finally:
        lab.stop()
    return lab
