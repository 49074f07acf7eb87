"""The browser lab: ``fjmpc-lab serve`` starts a viser server with one live lab per tab.

Modules: ``server`` (``serve``: one session per client, built and freed with it, every
thread and process owned), ``viser_adapter`` (every use of viser's private API: fast
pushes, share refusal, the gate on client messages), ``workers`` (per-tab coalescing work
queues on shared threads), ``scheduler`` (one loop stepping every session in real time, on
viser's event loop), ``session`` (one student's parameters, loop and history, no GUI), ``specs`` (the
lab's controls, from the parameter registry), ``panels`` / ``plots`` / ``eigen_view`` /
``scene`` / ``analysis_tab`` (the page), ``maps`` (the analysis maps: worker processes,
cache, rendering), ``lab`` (one tab's glue). The lab's benchmarks are in
``fjmpc_lab.bench``, development tools in ``fjmpc_lab.devtools``.
"""
