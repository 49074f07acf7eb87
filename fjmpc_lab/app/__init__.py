"""The browser lab: ``fjmpc-lab serve`` starts a viser server with one live lab per tab.

``server`` (``serve``: one session per client, built and freed with it, every thread and
process owned) assembles the plumbing of ``infra`` and the page of ``views`` around the
headless ``fjmpc_lab.session``. The lab's benchmarks and development tools are in
``fjmpc_lab.devtools``.
"""
