"""Worked examples that use ``teachers`` from the outside, as any other project would."""
