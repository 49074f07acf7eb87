"""The engine: one flexible joint and everything one control period needs, no runs, no GUI.

Parameters (``specs``: the registry of every setting; ``params``: the joint, the gains), the
plant's exact discretisation (``plant``), the five controllers (``controllers``) and their QP
solvers (``solvers``, ``boxqp``), the references, disturbances and the pendulum's contact,
the hardware twin's imperfections (``realism``, ``sensors``), the safety stop and the log's
columns (``schema``). Imports nothing above it.
"""
