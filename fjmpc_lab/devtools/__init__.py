"""Development tools, not part of the lab at run time: nothing ``fjmpc-lab serve`` runs imports them.

- ``rawclient``: a browserless websocket client of the lab (for the tests and the
  benchmarks; it can send what no honest browser would);
- ``screenshot``: the README's pictures, from headless Chromium.
"""
