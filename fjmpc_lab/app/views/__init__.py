"""The page of one tab: ``lab`` (one tab's glue) and what it shows.

``panels`` (the controls), ``plots``, ``eigen_view``, ``scene`` (the 3-D joint),
``analysis_tab``, ``sweep_panel``, ``lessons_tab`` and ``lecturer_panel``.
"""
