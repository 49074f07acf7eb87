"""The browser lab: ``fjmpc-lab serve`` starts a viser server with one live lab per tab.

Modules: ``server`` (``serve``, share-tunnel refusal, one session per client),
``scheduler`` (one loop thread stepping every session in real time), ``session`` (one
student's parameters, loop and history, no GUI), ``specs`` (what can be changed, ranges,
labels), ``panels`` / ``plots`` / ``eigen_view`` / ``scene`` (the page), ``lab`` (one tab's
glue), ``bench`` (real-time factor with n sessions), ``rawclient`` (a browserless client
for tests and the benchmark), ``screenshot`` (the README picture).
"""
