"""The lab's "Analysis" tab: SP validity map and real-time feasibility map, session point marked.

Built by the lab inside its "Analysis" tab container::

    with tab_group.add_tab("Analysis"):
        analysis = AnalysisTab(client, maps, request=lambda: mailbox.put("analysis", analysis.refresh))
    ...
    analysis.update(joint, gains)   # on every parameter change (cheap: asks for a refresh)

The tab owns no thread: ``refresh`` runs as a job of the tab's work queue. Maps come from
the server's ``AnalysisMaps`` (computed once per key in a worker process, cached for every
client); a refresh only re-marks unless ω_n, ζ, ζ_f or the joint's inertias/limit changed
(validity) or the solver changed (feasibility), in which case the new map is queued and
the tab asks for another refresh when it is ready. Given the session, the tab also has the
"Sweep this setup" folder (``sweep_panel``): its sweeps run in the maps' "sweep" worker
process and ``refresh`` shows a finished one.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import viser

from fjmpc_lab.analysis import live
from fjmpc_lab.analysis.eigen import RATIO_MIN, ZETA_MIN, sp_separation
from fjmpc_lab.analysis.validity import THRESHOLD
from fjmpc_lab.app.infra.maps import AnalysisMaps, placeholder
from fjmpc_lab.app.infra.viser_adapter import handle_id
from fjmpc_lab.app.views.sweep_panel import SweepPanel
from fjmpc_lab.engine.controllers import SingularPerturbation
from fjmpc_lab.engine.controllers.registry import mpc_structures
from fjmpc_lab.engine.params import PRESETS, Gains, JointParams
from fjmpc_lab.session.controls import check_click, one_of

if TYPE_CHECKING:
    from fjmpc_lab.session.lab_session import LabSession


#: under each map: viser's image shows an enlarge button on hover (the maps are drawn at 2× for it)
ENLARGE = "<small>Hover a map and click its corner button to see it enlarged.</small>"


class AnalysisTab:
    """SP validity (Fig. 5) and feasibility (Fig. 4) maps with the session's point marked.

    Args:
        client: the tab; the widgets go into the current GUI container.
        maps: the server's map cache and workers.
        request: asks for ``refresh`` to run soon, off the event loop (coalesced).
        session: the tab's session, for the sweep folder (None: no sweep folder).
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        maps: AnalysisMaps,
        request: Callable[[], None],
        session: LabSession | None = None,
    ) -> None:
        gui = client.gui
        self._owner = client.client_id
        self._maps = maps
        self._request = request
        self._lock = threading.Lock()
        self._closed = False
        self._joint = JointParams()
        self._gains = PRESETS[SingularPerturbation.name]
        self._shown: dict[str, object] = {}  # what each image shows now (skip identical re-sends)
        with gui.add_folder("SP validity (paper Fig. 5)"):
            self._val_md = gui.add_markdown("Computing the validity map …")
            self._val_img = gui.add_image(placeholder(), format="png")
            gui.add_markdown(ENLARGE)
            self._sep_md = gui.add_markdown("")
        with gui.add_folder("Real-time feasibility (paper Fig. 4)"):
            self._feas_md = gui.add_markdown("Measuring QP solve times (a few seconds, in the background) …")
            structures = mpc_structures()
            self._structure = gui.add_dropdown(
                "MPC structure", structures, initial_value=structures[0], hint="whose QP times the map shows"
            )
            self._feas_img = gui.add_image(placeholder((330, 380)), format="png")
            gui.add_markdown(ENLARGE)
            self._remeasure = gui.add_button("Re-measure solve times", hint="time the QP again on this machine")
        self.sweep = None if session is None else SweepPanel(client, session, maps, request)
        self._remeasure.on_click(self._on_remeasure)
        self._structure.on_update(self._on_structure)
        #: uuid -> raw-value check of this tab's inputs (the server's message gate applies them)
        self.validators = {
            handle_id(self._remeasure): check_click,
            handle_id(self._structure): one_of("MPC structure", structures),
            **(self.sweep.validators if self.sweep is not None else {}),
        }

    async def _on_structure(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self._request()

    async def _on_remeasure(self, _event: object) -> None:
        with self._lock:
            joint, gains = self._joint, self._gains
        self._maps.forget(live.feasibility_key(joint, gains))
        self._shown.pop("feasibility", None)
        self._feas_md.content = "Measuring QP solve times …"
        self._request()

    def close(self) -> None:
        """Stop updating (the client is gone) and drop this tab's map and sweep waiters."""
        self._closed = True
        if self.sweep is not None:
            self.sweep.close()
        self._maps.release(self._owner)

    def update(self, joint: JointParams, gains: Gains) -> None:
        """Show ``joint`` and ``gains`` from the next ``refresh`` on (returns at once)."""
        with self._lock:
            self._joint, self._gains = joint, gains
        self._request()

    def _map_ready(self) -> None:
        if not self._closed:
            self._request()

    def refresh(self) -> None:
        """Show a finished sweep; redraw the separation text and both maps for the newest parameters."""
        if self._closed:
            return
        if self.sweep is not None:
            self.sweep.show()
        with self._lock:
            joint, gains = self._joint, self._gains
        self._update_separation(joint, gains)
        self._update_validity(joint, gains)
        self._update_feasibility(joint, gains)

    def _update_separation(self, joint: JointParams, gains: Gains) -> None:
        sep = sp_separation(joint, gains)
        modes = []
        for p, wn, z in zip(sep.closed_loop, sep.closed_loop_wn, sep.closed_loop_zeta, strict=True):
            if p.imag < 0:
                continue  # listed with its conjugate
            modes.append(f"{wn:.1f} rad/s ζ {z:.2f}" + (" (pair)" if p.imag > 0 else ""))
        # ✔ and ⚠ as text glyphs (DejaVu has them; ✅ and the emoji ⚠️ were empty boxes in Debian's Chromium)
        status = "✔ SP law: time scales separated" if sep.separated else f"⚠ SP law: {sep.warning}"
        ideal_ratio = sep.fast_wn[0] / max(sep.slow_wn[0], 1e-12)
        self._sep_md.content = (
            "*Do the two time scales exist? The eigenvalues of the linearised SP law's loop (3) + (10), "
            "with the session's gains, against the "
            f"ideal slow (9) and fast subsystems; separated when min|λ_fast| / max|λ_slow| ≥ {RATIO_MIN:g} "
            f"and every mode keeps ζ ≥ {ZETA_MIN:g}. (The Lab tab's eigen plot shows the running "
            "controller's own loop, e.g. MPC-fast's: its verdict can differ.)*  \n"
            f"**SP closed-loop modes:** {'; '.join(modes)}; their ratio {sep.ratio:.2f}  \n"
            f"ideal: slow ω_n = {gains.omega_n:g} rad/s (ζ {gains.zeta:g}), fast ω_f = {sep.fast_wn[0]:.1f} rad/s "
            f"(ζ_f {gains.zeta_f:g}), ratio ω_f/ω_n = {ideal_ratio:.2f}; ε = 1/√K = {sep.epsilon:.3g}  \n"
            f"coupling {sep.coupling:.3f} (0 = ideal separation)  \n{status}"
        )

    def _update_validity(self, joint: JointParams, gains: Gains) -> None:
        key = live.validity_key(joint, gains)
        m = self._maps.get_map(key, joint, gains, owner=self._owner, done=self._map_ready)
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
            "*Does SP still track? Fig. 5's criterion: the simulated step's mean |e| over 5 s against "
            f"{THRESHOLD:g} rad. It can hold where the time scales are not separated (below), and fail "
            "where they are.*  \n"
            f"● K = {joint.K:g} N·m/rad, γ_rf = {gains.gamma_rf:g}, ω_n = {gains.omega_n:g} rad/s: "
            f"{m.lookup(joint.K, gains.gamma_rf)}{note}"
        )

    def _update_feasibility(self, joint: JointParams, gains: Gains) -> None:
        key = live.feasibility_key(joint, gains)
        m = self._maps.get_map(key, joint, gains, owner=self._owner, done=self._map_ready)
        if m is None:
            return
        part = m.parts.get(self._structure.value, m)
        shown = (key, self._structure.value, part.to_pixel[0](gains.N_P, gains.N_C))
        if self._shown.get("feasibility") != shown:
            self._feas_img.image = part.marked([(gains.N_P, gains.N_C)])
            self._shown["feasibility"] = shown
        assert m.lookup is not None  # both renderers of live.render set it
        self._feas_md.content = f"● {m.lookup(gains.N_P, gains.N_C)}"


__all__ = ["AnalysisTab"]
