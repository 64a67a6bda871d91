"""Metrics as pure array functions: displacement errors, temporal inconsistency, and the
official Waymo Open Motion metrics (:mod:`teachers.metrics.womd`)."""
