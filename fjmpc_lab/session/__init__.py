"""One student's lab without a GUI: the session the browser lab, the lessons and the benches drive.

``lab_session`` (``LabSession``: parameters, the live loop, its history and scripts),
``controls`` (the lab's controls, from the parameter registry), ``compare_runs`` (compare
mode), ``live_reference`` (references that change while they run), ``ring`` (the history's
ring buffer). Imports the engine, runs and analysis, never the app.
"""
