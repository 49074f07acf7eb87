"""The control panel of one session: folders of labelled inputs bound to a ``LabSession``.

A value a browser sends is checked twice: first raw, before viser casts it, by the
validator this panel gives the server's message gate for each input (``validators``);
then as a change of the session (``LabSession.set_value``: buildable controller, N_C ≤
N_P). Callbacks only queue a job in the tab's ``Mailbox`` (keyed by the input, so a drag
applies its last value once); the jobs run on the server's workers, one at a time per
tab. A refused value raises a notification in that browser (at most one per input per
``NOTICE_S``) and the input is put back to the session's value; the loop keeps running.
"""

from __future__ import annotations

import collections
import io
import threading
import time
import zipfile
from collections.abc import Callable
from typing import Any

import viser

from fjmpc_lab.app.infra.viser_adapter import download_busy, handle_id, send_download
from fjmpc_lab.app.infra.workers import Mailbox
from fjmpc_lab.app.views.glyphs import page_text
from fjmpc_lab.engine.params import GAIN_FIELDS
from fjmpc_lab.engine.specs import SPECS
from fjmpc_lab.errors import FjmpcLabError, ParameterError
from fjmpc_lab.session.controls import (
    CONTROLS,
    HARDWARE_PARAMETERS,
    USES,
    check_click,
    check_value,
    format_weights,
    one_of,
    options,
)
from fjmpc_lab.session.lab_session import LabSession

_PRESETS = {"Table I gains of this controller": "table-i", "Paper defaults (joint + every Table I)": "paper"}
MAX_UPLOAD = 100_000  # largest parameter file accepted [B]
NOTICE_S = 1.0  # at most one refusal notice per input per this many seconds [s]


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return format_weights(value)
    return f"{value:g}" if isinstance(value, float) else str(value)


class ControlPanel:
    """Inputs for ``session`` in the current GUI container of ``client``.

    Attributes:
        inputs: Control name -> viser handle (``specs.CONTROLS`` names).
        refused: The last refusal messages sent to this client (newest last).
    """

    def __init__(
        self, client: viser.ClientHandle, session: LabSession, mailbox: Mailbox, on_change: Callable[[], None]
    ) -> None:
        self.client, self.session, self.mailbox, self.on_change = client, session, mailbox, on_change
        self.inputs: dict[str, Any] = {}
        self.refused: collections.deque[str] = collections.deque(maxlen=50)
        self.validators: dict[str, Callable[[Any], Any]] = {}  # uuid -> raw-value check (for the gate)
        self._names: dict[str, str] = {}  # uuid -> control name
        #: more files for the lab report's zip (the Lessons tab's progress), name -> bytes
        self.report_files: Callable[[], dict[str, bytes]] = dict
        self._notice: dict[str, tuple[float, int]] = {}  # input -> (time of last notice, refusals since)
        self._pause_clicks = 0  # clicks on Pause not yet applied (two clicks cancel out)
        self._clicks_lock = threading.Lock()
        self.folders: list[Any] = []  # the joint's folders (hidden while the Robot is an arm)
        #: puts back the input ``name`` of another view (the arm's) after the gate refused a value for it
        self.refresh_other: Callable[[str], None] = lambda _name: None
        gui = client.gui
        with self._folder("Run"):
            self._add("controller")
            gui.add_markdown("<small>Each controller keeps its own gains: switching back restores them.</small>")
            self._add("reference")
            self._add("amplitude")
            self.pause = self._button("Pause", "pause or resume the loop", self._on_pause, counted=True)
            self.reset = self._button("Reset", "start over at rest at t = 0", lambda: session.reset())
            self._add("speed")
            self._add("max_speed")
            self._add("safety")
            self._add("stop")
            self._add("tau_stop")
        with self._folder("Compare (lockstep)", expand_by_default=False):
            gui.add_markdown(
                "<small>Tick up to four controllers to run beside the selected one, each with "
                "its own gains; the runs start together at t = 0. Their plots and ranking are "
                "in the <i>Compare</i> plot tab, their links the coloured ghosts.</small>"
            )
            self.compare_boxes: dict[str, Any] = {}
            for name in options("controller"):
                self._compare_box(name)
            from fjmpc_lab.session.compare_runs import REPORT_MAX_S

            self.report = self._button(
                "Lab report (HTML + CSVs)",
                f"the comparison from t = 0 to now (at most its first {REPORT_MAX_S:g} s) rerun headless with "
                "the settings of now: its table is the live ranking's (changes on the way are listed); with "
                "the command that reproduces it",
                self._on_report,
            )
        with self._folder("Pendulum impact (Fig. 9)"):
            self.release = self._button(
                "Release pendulum", "it swings down and strikes the link", lambda: session.release_pendulum()
            )
            self._add("m_p")
            self._add("release_angle")
        with self._folder("Interaction (Sec. IV-C)", expand_by_default=False):
            gui.add_markdown(
                "<small>The link-side law (10) is an impedance: the link should yield as a spring of "
                "K_q = (M + B_d)·ω_n² (motor-PD: K_p in series with the joint's K). Push it with a known "
                "τ_push, or press it into a wall, and read the stiffness it shows in the plot of τ_ext "
                "against q − q_d, beside the torque sensor's. MPC-fast's (14) leaves τ_ext out; K_O > 0 "
                "estimates it.</small>"
            )
            for name in ("tau_push", "push", "wall", "q_wall", "k_wall", "K_O"):
                self._add(name)
        with self._folder("Plant (eqs. 1–2)"):
            for name in ("K", "B", "M", "tau_max"):
                self._add(name)
        with self._folder("SP torque loop"):
            self._add("gamma_rf")
            self._add("zeta_f")
        with self._folder("Outer loop"):
            self._add("omega_n")
            self._add("zeta")
        with self._folder("MPC"):
            for name in ("N_P", "N_C", "Q_y", "Q_u", "solver", "terminal_cost", "slow_inertia"):
                self._add(name)
        with self._folder("Hardware: the real joint vs the ideal twin", expand_by_default=False):
            gui.add_markdown(
                "<small>The controllers keep the model above; these change the simulated joint "
                "(its K, B, M off by %, friction), what the controller measures, and the paper's "
                "literal forms. <i>hardware</i> sets the physically argued preset.</small>"
            )
            for name in HARDWARE_PARAMETERS:
                self._add(name)
        with self._folder("Presets"):
            self.preset = gui.add_dropdown("Preset", tuple(_PRESETS), hint="Table I of the paper")
            self._names[handle_id(self.preset)] = "preset"
            self.validators[handle_id(self.preset)] = one_of("preset", tuple(_PRESETS))
            self.apply_preset = self._button("Apply preset", "", self._on_preset)
        with self._folder("Data", expand_by_default=False):
            self.export = self._button("Export run as CSV", "the kept history, as `fjmpc-lab run`", self._on_export)
            self.save = self._button("Save parameters (JSON)", "", self._on_save)
            self.load = gui.add_upload_button("Load parameters (JSON)", mime_type="application/json")

            async def on_upload(_event: Any) -> None:
                self._queue("load", self._on_load)

            self.load.on_upload(on_upload)
        with self._folder("View"):
            self._add("exaggeration")
            self._add("torque_view")
            self._add("plot_window")
            self._add("plot_back")
        self.refresh()

    # ---- building ------------------------------------------------------------------------

    def _folder(self, label: str, **kw: Any) -> Any:
        folder = self.client.gui.add_folder(label, **kw)
        self.folders.append(folder)
        return folder

    def _add(self, name: str) -> None:
        c, gui, value = CONTROLS[name], self.client.gui, self.session.value(name)
        c = c._replace(label=page_text(c.label), hint=page_text(c.hint))  # Chromium drew τ̇ as "ŧ"
        h: Any
        choices = self.session.solvers if name == "solver" else None
        if c.kind in ("float", "int"):
            cast = int if c.kind == "int" else float
            h = gui.add_slider(
                c.label, min=cast(c.lo), max=cast(c.hi), step=cast(c.step), initial_value=cast(value), hint=c.hint
            )
            wire: Callable[[Any], Any] | None = cast
        elif c.kind == "bool":
            h = gui.add_checkbox(c.label, initial_value=bool(value), hint=c.hint)
            wire = bool
        elif c.kind == "choice":
            h = gui.add_dropdown(c.label, choices or options(name), initial_value=value, hint=c.hint)
            wire = str
        else:  # weights: the text box keeps the text the student typed
            h = gui.add_text(c.label, initial_value=format_weights(value), hint=c.hint)
            wire = None
        self.inputs[name] = h
        uuid = handle_id(h)
        self._names[uuid] = name

        def validate(raw: Any) -> Any:  # the raw client value, before viser's cast
            checked = check_value(name, raw, choices)
            return raw if wire is None else wire(checked)

        self.validators[uuid] = validate

        async def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # set from code: our own refresh
                return
            value = h.value  # already validated by the gate; the last one queued wins
            self._queue("set:" + name, lambda: self._apply(name, value))

        h.on_update(on_update)

    def _compare_box(self, name: str) -> None:
        h = self.client.gui.add_checkbox(f"Compare {name}", initial_value=False, hint=SPECS["compare"].hint)
        self.compare_boxes[name] = h
        uuid = handle_id(h)
        self._names[uuid] = f"compare {name}"
        self.validators[uuid] = lambda raw: bool(check_value("compare", raw))

        async def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # set from code (``refresh``): the session has it already
                return
            self._queue("compare", self._on_compare)

        h.on_update(on_update)

    def _on_compare(self) -> None:
        picked = tuple(n for n, h in self.compare_boxes.items() if h.value)
        try:
            self.session.set_compare(picked)
        except FjmpcLabError as exc:
            self.refuse(str(exc), "compare")

    def _button(self, label: str, hint: str, action: Callable[[], Any], *, counted: bool = False) -> Any:
        """A button whose clicks queue ``action`` (coalesced; ``counted``: Pause, whose clicks are counted)."""
        h = self.client.gui.add_button(label, hint=hint or None)
        self._names[handle_id(h)] = label
        self.validators[handle_id(h)] = check_click

        async def on_click(_event: Any) -> None:
            if counted:
                with self._clicks_lock:
                    self._pause_clicks += 1
            self._queue("button:" + label, action)

        h.on_click(on_click)
        return h

    def _queue(self, key: str, job: Callable[[], Any]) -> None:
        """Run ``job`` on the tab's work queue; errors become a notice, never a traceback."""

        def run() -> None:
            try:
                job()
            except FjmpcLabError as exc:
                self.refuse(str(exc))
            except Exception as exc:  # anything else must not escape into a worker either
                self.refuse(f"{type(exc).__name__}: {exc}"[:300])
            if not key.startswith("set:"):
                self.refresh()
            self.on_change()

        if not self.mailbox.put(key, run):
            self.refuse("too many changes at once: this one was dropped, please retry")

    # ---- applying ------------------------------------------------------------------------

    def _apply(self, name: str, raw: Any, *, from_input: bool = True) -> None:
        before = self._shown_values()
        try:
            self.session.set_value(name, raw)
        except FjmpcLabError as exc:
            self.refuse(str(exc), name)
            self.refresh((name,))  # put this input back to the session's value
        else:
            # show only what the change changed elsewhere (a controller's gains, a reference's
            # amplitude): rewriting an untouched input could clobber a value still in flight
            after = self._shown_values()
            skip = name if from_input else None  # the input that sent it already shows it
            self.refresh(tuple(n for n in after if n != skip and after[n] != before[n]))

    def _shown_values(self) -> dict[str, Any]:
        return {n: self.session.value(n) for n in self.inputs}

    def refused_raw(self, uuid: str, message: str) -> None:
        """The gate refused a raw value for ``uuid``: tell the client, show the session's value."""
        name = self._names.get(uuid, "input")

        def job() -> None:
            self.refuse(message, name)
            if name in self.inputs:
                self.refresh((name,))
            else:
                self.refresh_other(name)

        self.mailbox.put("refused:" + name, job)

    def refuse(self, message: str, key: str = "", title: str = "Value refused") -> None:
        """Tell this client a value (or an action: ``title``) was refused (the session carries on unchanged).

        At most one notice per ``key`` per ``NOTICE_S``; the next one says how many more
        were refused in between.
        """
        self.refused.append(message if title == "Value refused" else f"{title}: {message}")
        now = time.monotonic()
        last, count = self._notice.get(key, (-1e9, 0))
        if now - last < NOTICE_S:
            self._notice[key] = (last, count + 1)
            return
        self._notice[key] = (now, 0)
        more = f" ({count} more refused)" if count else ""
        self.client.add_notification(title, message + more, auto_close_seconds=8.0, color="red")

    def refresh(self, names: tuple[str, ...] | None = None) -> None:
        """Show the session's values of ``names`` (all if None), and which gains are in use."""
        s = self.session
        uses = USES[s.controller_name]
        for name, h in self.inputs.items():
            if names is None or name in names:
                v = s.value(name)
                if CONTROLS[name].kind == "weights":
                    v = format_weights(v)
                if h.value != v:
                    h.value = v
            disabled = name in GAIN_FIELDS and name not in uses  # a gain this controller does not read
            if h.disabled != disabled:
                h.disabled = disabled
        for name, h in self.compare_boxes.items():  # the selected controller is always one of the runs
            on, disabled = (
                name in s.compare_with or (bool(s.compare_with) and name == s.controller_name),
                name == s.controller_name,
            )
            if h.value != on:
                h.value = on
            if h.disabled != disabled:
                h.disabled = disabled
        label = "Resume" if s.paused else "Pause"
        if self.pause.label != label:
            self.pause.label = label

    # ---- buttons -------------------------------------------------------------------------

    def _on_pause(self) -> None:
        with self._clicks_lock:
            clicks, self._pause_clicks = self._pause_clicks, 0
        if clicks % 2:
            self._apply("paused", not self.session.paused, from_input=False)

    def _on_preset(self) -> None:
        key = _PRESETS.get(self.preset.value)
        if key is None:
            raise ParameterError("preset", "one of " + ", ".join(_PRESETS), self.preset.value)
        before = self._shown_values()
        self.session.apply_preset(key)
        after = self._shown_values()
        changed = [f"{n} {_show(before[n])} → {_show(after[n])}" for n in after if after[n] != before[n]]
        text = ("changed " + ", ".join(changed)) if changed else "nothing changed: the values were the preset's"
        self.client.add_notification(f"Preset applied: {self.preset.value}", text[:400], auto_close_seconds=8.0)

    def _export_refused(self) -> bool:
        """True (and a notice) while this tab's last download is still on its way: a tab
        on a slow link clicking Export never queues files without bound in the server."""
        why = download_busy(self.client)
        if why is not None:
            self.refuse(why, "export", title="Export refused")
        return why is not None

    def _on_export(self) -> None:
        if self._export_refused():  # checked first: a refused export costs no CSV
            return
        stamp = time.strftime("%Y%m%d-%H%M%S")
        send_download(self.client, [(f"fjmpc_lab_run_{stamp}.csv", self.session.csv_bytes())])

    def _on_report(self) -> None:
        if self._export_refused():
            return
        html, csvs = self.session.report()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        pack = io.BytesIO()
        with zipfile.ZipFile(pack, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in {**csvs, **self.report_files()}.items():
                z.writestr(name, data)
        send_download(
            self.client,
            [(f"fjmpc_lab_report_{stamp}.html", html.encode()), (f"fjmpc_lab_report_{stamp}_csv.zip", pack.getvalue())],
        )

    def _on_save(self) -> None:
        if not self._export_refused():
            send_download(self.client, [("fjmpc_lab_parameters.json", self.session.to_json().encode())])

    def _on_load(self) -> None:
        f = self.load.value
        content = getattr(f, "content", b"")
        if not isinstance(content, bytes) or len(content) > MAX_UPLOAD:
            raise ParameterError("file", f"JSON of at most {MAX_UPLOAD} bytes")
        self.session.load_json(content)
        self.client.add_notification("Parameters loaded", str(getattr(f, "name", "file"))[:80], auto_close_seconds=4.0)
