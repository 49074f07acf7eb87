"""The server's plumbing: everything between viser and the views, no view of its own.

``viser_adapter`` (every use of viser's private API: fast pushes, share refusal, the gate
on client messages, paced reads), ``scheduler`` and ``budget`` (one loop stepping every
session in real time, fairly), ``workers`` (per-tab coalescing work queues on shared
threads), ``maps`` (analysis maps and jobs in worker processes), ``heap`` (the collector's
policy), ``classroom`` (the lecturer and the tabs that follow).
"""
