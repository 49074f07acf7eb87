"""The lab's Analysis tab: built inside a viser container, follows the session's parameters."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from fjmpc_lab.analysis import live, validity
from fjmpc_lab.engine.params import PRESETS, JointParams

viser = pytest.importorskip("viser")


def _fast_maps(key, joint, gains):  # noqa: ANN001, ANN202
    """Small maps, so the test does not wait for the real ones."""
    if key[0] == "validity":
        return validity.validity_map(live.LIVE_K[::6], live.LIVE_GAMMA[::6], (gains.omega_n,), duration=0.2)
    from fjmpc_lab.analysis.feasibility import feasibility_map

    return feasibility_map(("mpc-fast",), (10, 50), (1, 5), (gains.solver,), record_steps=20, budget_s=0.002)


def _wait(pred, timeout: float = 20.0) -> bool:  # noqa: ANN001
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_analysis_tab_marks_and_follows_the_session() -> None:
    """The tab shows both maps, re-marks on update and queues a new map when ω_n changes."""
    from fjmpc_lab.app.infra.maps import AnalysisMaps
    from fjmpc_lab.app.infra.workers import Workers
    from fjmpc_lab.app.views.analysis_tab import AnalysisTab
    from fjmpc_lab.devtools.rawclient import RawClient

    maps = AnalysisMaps(_fast_maps, processes=False)
    workers = Workers(1)
    box = workers.mailbox()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    tabs: list = []

    @server.on_client_connect
    def _(client) -> None:  # noqa: ANN001
        with client.gui.add_tab_group().add_tab("Analysis"):
            tabs.append(AnalysisTab(client, maps, request=lambda: box.put("refresh", tabs[0].refresh)))
        tabs[0].refresh()

    rc = RawClient(server.get_port())
    try:
        rc.send_camera(position=(0.0, 0.0, -3.0))
        assert _wait(lambda: bool(tabs))
        tab = tabs[0]
        assert _wait(lambda: "p99" in tab._feas_md.content and "mean |e|" in tab._val_md.content)
        assert "SP closed-loop modes" in tab._sep_md.content
        before = np.array(tab._val_img.image)
        tab.update(JointParams(K=2000.0), PRESETS["sp"])
        assert _wait(lambda: "K = 2000" in tab._val_md.content)
        assert not np.array_equal(before, np.array(tab._val_img.image))
        from fjmpc_lab.analysis.eigen import sp_separation

        sep = sp_separation(JointParams(K=2000.0), PRESETS["sp"])  # the verdict shown is the analysis' own
        assert ("✅ time scales separated" in tab._sep_md.content) is bool(sep.separated)
        # each verdict says which question it answers; the ideal ratio is the ideal subsystems' own
        assert "Do the two time scales exist?" in tab._sep_md.content
        assert "Does SP still track?" in tab._val_md.content
        assert f"ratio ω_f/ω_n = {sep.fast_wn[0] / sep.slow_wn[0]:.2f}" in tab._sep_md.content
        tab.update(JointParams(K=2000.0), dataclasses.replace(PRESETS["sp"], omega_n=8.0))
        assert _wait(lambda: "ω_n = 8 rad/s:" in tab._val_md.content)
        tab.close()
        assert maps.waiting() == 0  # a closed tab leaves no waiter behind
    finally:
        rc.close()
        server.stop()
        workers.stop()
        maps.stop()
