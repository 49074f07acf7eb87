"""Development tools, not part of the lab at run time: nothing ``fjmpc-lab serve`` runs imports them.

- ``bench``, ``bench_batch``, ``bench_fairness``: ``fjmpc-lab bench`` (the loop, the QPs,
  the CLI, sweeps, a class of tabs and what one tab's load does to another's);
- ``rawclient``: a browserless websocket client of the lab (for the tests and the
  benchmarks; it can send what no honest browser would);
- ``slowclient``: a client that reads slowly (a tab on a bad network);
- ``screenshot``: the README's pictures, from headless Chromium.
"""
