"""Metrics as pure array functions: displacement errors, temporal inconsistency, WOMD's own.

The official Waymo Open Motion metrics are in :mod:`teachers.metrics.womd`.
"""
