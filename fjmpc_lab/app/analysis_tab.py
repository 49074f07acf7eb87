"""The lab's "Analysis" tab: SP validity map and real-time feasibility map, session point marked.

Built by the lab inside its "Analysis" tab container::

    with tab_group.add_tab("Analysis"):
        analysis = AnalysisTab(client)
    ...
    analysis.update(joint, gains)   # on every parameter change (cheap)

Maps are computed once per key in a worker process (``fjmpc_lab.analysis.live``) and
cached for every client; ``update`` only re-marks (a few pixels into a copy of the rendered
image) unless ω_n, ζ, ζ_f or the joint's inertias/limit changed (validity) or the solver
changed (feasibility), in which case the new map is queued and shown when ready.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from fjmpc_lab.analysis import live
from fjmpc_lab.analysis.eigen import sp_separation
from fjmpc_lab.params import PRESETS, Gains, JointParams


def _placeholder(text: str, shape: tuple[int, int] = (120, 460)) -> np.ndarray:
    img = np.full(shape + (3,), 245, np.uint8)
    img[:2], img[-2:], img[:, :2], img[:, -2:] = 200, 200, 200, 200
    del text  # the caption (markdown) says what is coming
    return img


class AnalysisTab:
    """SP validity (Fig. 5) and feasibility (Fig. 4) maps with the session's point marked."""

    def __init__(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        self._client = client
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = False
        self._joint = JointParams()
        self._gains = PRESETS["sp"]
        self._shown: dict[str, object] = {}  # what each image shows now (skip identical re-sends)
        with gui.add_folder("SP validity (paper Fig. 5)"):
            self._val_md = gui.add_markdown("Computing the validity map …")
            self._val_img = gui.add_image(_placeholder("validity"), format="png")
            self._sep_md = gui.add_markdown("")
        with gui.add_folder("Real-time feasibility (paper Fig. 4)"):
            self._feas_md = gui.add_markdown("Measuring QP solve times (a few seconds, in the background) …")
            self._feas_img = gui.add_image(_placeholder("feasibility", (110, 900)), format="png")
            self._remeasure = gui.add_button("Re-measure solve times", hint="time the QP again on this machine")

        @self._remeasure.on_click
        def _(_event: object) -> None:
            with self._lock:
                joint, gains = self._joint, self._gains
            live.forget(live.feasibility_key(joint, gains))
            self._shown.pop("feasibility", None)
            self._feas_md.content = "Measuring QP solve times …"
            self._wake.set()

        self._thread = threading.Thread(target=self._run, name="analysis-tab", daemon=True)
        self._thread.start()
        self._wake.set()

    def close(self) -> None:
        """Stop updating (the client is gone)."""
        self._closed = True
        self._wake.set()

    def update(self, joint: JointParams, gains: Gains) -> None:
        """Re-mark both maps for ``joint`` and ``gains`` (returns at once; the tab's own
        thread redraws at most every ``MIN_INTERVAL`` s, newest parameters first)."""
        with self._lock:
            self._joint, self._gains = joint, gains
        self._wake.set()

    MIN_INTERVAL = 0.05  #: [s] between two redraws of the tab

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._closed:
                return
            with self._lock:
                joint, gains = self._joint, self._gains
            try:
                self._update_separation(joint, gains)
                self._update_validity(joint, gains)
                self._update_feasibility(joint, gains)
            except Exception:  # the client went away under us
                self._closed = True
                return
            time.sleep(self.MIN_INTERVAL)

    def _refresh(self) -> None:
        self._wake.set()

    def _update_separation(self, joint: JointParams, gains: Gains) -> None:
        sep = sp_separation(joint, gains)
        modes = []
        for p, wn, z in zip(sep.closed_loop, sep.closed_loop_wn, sep.closed_loop_zeta, strict=True):
            if p.imag < 0:
                continue  # listed with its conjugate
            modes.append(f"{wn:.1f} rad/s ζ {z:.2f}" + (" (pair)" if p.imag > 0 else ""))
        status = "✅ time scales separated" if sep.separated else f"⚠️ {sep.warning}"
        self._sep_md.content = (
            f"**SP closed-loop modes:** {'; '.join(modes)}  \n"
            f"ideal: slow ω_n = {gains.omega_n:g} rad/s (ζ {gains.zeta:g}), fast ω_f = {sep.fast_wn[0]:.1f} rad/s "
            f"(ζ_f {gains.zeta_f:g}); ratio {sep.ratio:.2f}; ε = 1/√K = {sep.epsilon:.3g}  \n{status}"
        )

    def _update_validity(self, joint: JointParams, gains: Gains) -> None:
        key = live.validity_key(joint, gains)
        m = live.get_map(key, joint, gains, done=self._refresh)
        if m is None:
            self._val_md.content = f"Computing the validity map for ω_n = {gains.omega_n:g} rad/s …"
            self._shown.pop("validity", None)
            return
        shown = (key, m.to_pixel[0](joint.K, gains.gamma_rf))
        if self._shown.get("validity") != shown:
            self._val_img.image = m.marked([(joint.K, gains.gamma_rf)])
            self._shown["validity"] = shown
        note = " (gravity ignored in the map)" if joint.mgl else ""
        assert m.lookup is not None  # both renderers of live.render set it
        self._val_md.content = (
            f"● K = {joint.K:g} N·m/rad, γ_rf = {gains.gamma_rf:g}, ω_n = {gains.omega_n:g} rad/s: "
            f"{m.lookup(joint.K, gains.gamma_rf)}{note}"
        )

    def _update_feasibility(self, joint: JointParams, gains: Gains) -> None:
        key = live.feasibility_key(joint, gains)
        m = live.get_map(key, joint, gains, done=self._refresh)
        if m is None:
            return
        shown = (key, m.to_pixel[0](gains.N_P, gains.N_C))
        if self._shown.get("feasibility") != shown:
            self._feas_img.image = m.marked([(gains.N_P, gains.N_C)] * len(m.to_pixel))
            self._shown["feasibility"] = shown
        assert m.lookup is not None  # both renderers of live.render set it
        self._feas_md.content = f"● {m.lookup(gains.N_P, gains.N_C)}"


__all__ = ["AnalysisTab"]
