"""The ``teachers`` command line: one module per command family, the tree in ``main``."""
