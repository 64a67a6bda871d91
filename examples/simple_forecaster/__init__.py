"""A deliberately simple, non-MISC forecaster trained with and without teacher targets.

``data`` (numpy/pyarrow only) builds the inputs from scenario shards and aligns the teacher
targets; ``model`` is the network, ``loss`` its own winner-takes-all loss, ``train`` one run,
``study`` the seeds x {without, with targets} comparison, ``predict`` a run's forecasts for
``teachers predictions import``, ``self_distill`` the model taught by its own ensemble. See
README.md.
"""
