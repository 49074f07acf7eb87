"""Fixtures shared by the lab's tests."""

import pytest


@pytest.fixture(scope="module")
def lab_server():
    """A lab server on a free port of 127.0.0.1, for one test module."""
    from fjmpc_lab.app.server import serve

    server = serve(port=0, block=False)
    yield server
    server.stop()
