"""Fixtures shared by the lab's tests, and the ``server`` and ``slow`` markers.

``server``: the test (or one of its fixtures) starts a lab server, a viser server, a
``fjmpc-lab serve`` process or a raw websocket client on one; found from the source.
``slow``: the test takes more than about 10 s (on a busy 2-core machine), listed below;
every ``browser`` test is both. ``python -m pytest -m "not slow"`` is the quick tier.
"""

from __future__ import annotations

import inspect
import re

import pytest

#: what starts a server in a test's or a fixture's source
_STARTS_SERVER = re.compile(r"LabServer\(|\bserve\(|RawClient\(|ViserServer\(|\"fjmpc_lab\.cli\", \"serve\"")

#: the tests that take more than about 10 s: a module's name alone means all of its tests,
#: "module::name" the tests whose name starts with ``name`` (parametrised ones included)
SLOW = (
    "test_app_browser.py",
    "test_app_arm.py::test_a_tab_chooses_arm_3",
    "test_app_output.py::test_a_slow_tab_clicking_export",
    "test_app_output.py::test_a_congested_tab",
    "test_app_display.py::test_the_feasibility_map_shows",
    "test_app_server.py::test_a_restart_on_the_same_port",
    "test_app_class.py::test_twenty_tabs",
    "test_app_class.py::test_one_tabs_flood",
    "test_app_class.py::test_nan_flood",
    "test_app_class.py::test_a_stop_signal",
    "test_app_fairness.py::test_slow_solver_tabs",
    "test_app_fairness.py::test_a_lesson_run_holds_no_worker",
    "test_app_fairness.py::test_a_small_sweep_waits",
    "test_app_fairness.py::test_a_flood_of_any_kind",
    "test_app_sweep.py::test_a_2d_sweep",
    "test_app_sweep.py::test_one_sweep_at_a_time",
    "test_app_sweep.py::test_the_sweep_worker",
    "test_app_sweep.py::test_a_worker_process_ends",
    "test_sweep.py::test_cluster_gives",
    "test_sweep.py::test_local_dask_cluster",
    "test_sweep.py::test_ctrl_c_on_a_local_cluster",
    "test_sweep.py::test_a_frozen_cluster",
    "test_claims.py::test_the_readmes_claims_table_is_the_generated_one",
    "test_interaction.py::test_reproduce_interaction",
)


def _starts_server(item: pytest.Item) -> bool:
    funcs = [getattr(item, "function", None)]
    info = getattr(item, "_fixtureinfo", None)
    for name in item.fixturenames:  # every fixture it uses, those its fixtures use included
        for fixturedef in info.name2fixturedefs.get(name, ()) if info is not None else ():
            funcs.append(fixturedef.func)
    for func in funcs:
        try:
            if func is not None and _STARTS_SERVER.search(inspect.getsource(func)):
                return True
        except (OSError, TypeError):  # a built-in fixture: no source, no server
            pass
    return False


def _is_slow(item: pytest.Item) -> bool:
    key = f"{item.path.name}::{getattr(item, 'originalname', item.name)}"
    return any(key.startswith(s if "::" in s else s + "::") for s in SLOW)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        browser = item.get_closest_marker("browser") is not None
        if browser or _starts_server(item):
            item.add_marker(pytest.mark.server)
        if browser or _is_slow(item):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def lab_server():
    """A lab server on a free port of 127.0.0.1, for one test module."""
    from fjmpc_lab.app.server import serve

    server = serve(port=0, block=False)
    yield server
    server.stop()


@pytest.fixture
def lab(lab_server):
    """A raw websocket client's tab on ``lab_server``: (the client, its ClientLab)."""
    from _util import wait

    from fjmpc_lab.devtools.rawclient import RawClient

    before = set(lab_server.labs)
    rc = RawClient(lab_server.port)
    try:
        wait(lambda: set(lab_server.labs) - before)
        (cid,) = set(lab_server.labs) - before
        yield rc, lab_server.labs[cid]
    finally:
        rc.close()
