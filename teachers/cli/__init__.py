"""The ``teachers`` command line: one click group, one module per command family."""

from teachers.cli.main import main

__all__ = ["main"]
