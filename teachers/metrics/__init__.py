"""Metrics as pure array functions: displacement errors and temporal inconsistency."""
