"""Pipelines: whole runs as YAML stage lists, skipped when up to date, resumable."""
