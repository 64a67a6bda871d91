"""``python -m teachers`` (and ``torchrun -m teachers``) runs the CLI."""

from teachers.cli.main import main

main()
