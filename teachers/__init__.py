"""teachers: offline teacher-target pipeline for vehicle motion forecasting (MISC)."""

__version__ = "0.1.0"
