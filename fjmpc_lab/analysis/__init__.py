"""Analyses on the engine: time-scale separation, SP validity (Fig. 5), real-time
feasibility (Fig. 4) and the paper's reproduction (Table II, Figs. 4-9).

Submodules are imported on use so that ``eigen`` stays light for the lab::

    from fjmpc_lab.analysis.eigen import sp_separation
"""
