"""Entry point of the ``teachers`` command: the click groups and the error boundary.

Each command parses its options into a config and calls one stage function; a
:class:`~teachers.errors.TeachersError` becomes a one-line ``error:`` message and exit code 1.
"""

from __future__ import annotations

import sys

import click

from teachers import __version__
from teachers.errors import TeachersError


@click.group()
@click.version_option(__version__, prog_name="teachers")
def cli() -> None:
    """Teacher targets for motion forecasting: data, ensemble, cluster, train, evaluate."""


@cli.group()
def data() -> None:
    """Turn datasets and simulated traffic into scenario shards; inspect and plot them."""


@data.group(name="import")
def data_import() -> None:
    """Import a real dataset (av2, av1, commonroad) into scenario shards."""


def _register() -> None:
    # Imported here so that each command module can import this one for its group.
    from teachers.cli import (  # noqa: F401
        ablate,
        cluster,
        data_argoverse,
        data_commonroad,
        data_simulate,
        data_tools,
        ensemble,
        pipeline,
        train_eval,
    )


def main() -> None:
    """Run the CLI, turning package errors into one-line messages."""
    _register()
    try:
        cli.main(standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
    except TeachersError as err:
        # One line, whatever a wrapped foreign error (YAML, Arrow, torch) put in its text.
        message = " ".join(str(err).split())
        click.echo(f"error: {type(err).__name__}: {message}", err=True)
        sys.exit(1)

