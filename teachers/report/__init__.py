"""The run report: one static HTML page of tables, curves, calibration, failures and a gallery.

:mod:`calibration`, :mod:`breakdown` and :mod:`spread` hold the pure computations,
:mod:`inputs` reads a run's files, :mod:`figures` draws, :mod:`page` assembles ``index.html``.
"""
