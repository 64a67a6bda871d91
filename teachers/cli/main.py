"""Entry point of the ``teachers`` command: the command tree and the error boundary.

The command modules of :mod:`teachers.cli` define commands; this module adds them to the
groups. Each command parses its options into a config and calls one stage function; a
:class:`~teachers.errors.TeachersError` becomes a one-line ``error:`` message and exit code 1.
"""

from __future__ import annotations

import gc
import signal
import sys
from types import FrameType

import click

from teachers import __version__
from teachers.cli import (
    ablate,
    cluster,
    data_argoverse,
    data_commonroad,
    data_simulate,
    data_tools,
    data_womd,
    ensemble,
    pipeline,
    predictions,
    report,
    targets,
    train_eval,
)
from teachers.data.formats.paths import not_utf8
from teachers.errors import InvalidValueError, TeachersError


@click.group()
@click.version_option(__version__, prog_name="teachers")
def cli() -> None:
    """Teacher targets for motion forecasting: data, ensemble, cluster, train, evaluate."""


@click.group()
def data() -> None:
    """Turn datasets and simulated traffic into scenario shards; inspect and plot them."""


@click.group(name="import")
def data_import() -> None:
    """Import a real dataset (av2, av1, commonroad, womd) into scenario shards."""


# The command tree, in pipeline order. Command modules define commands and import nothing of
# this module, so the tree is built here, once, and nothing imports back up.
data_import.add_command(data_argoverse.import_av2)
data_import.add_command(data_argoverse.import_av1)
data_import.add_command(data_commonroad.commonroad)
data_import.add_command(data_womd.import_womd)
data.add_command(data_import)
data.add_command(data_simulate.simulate)
data.add_command(data_tools.inspect)
data.add_command(data_tools.plot)
for command in (data, ensemble.ensemble_train, ensemble.predict, cluster.cluster,
                train_eval.train, train_eval.average, train_eval.evaluate, data_tools.plot_teachers,
                report.report, pipeline.pipeline, ablate.ablate):
    cli.add_command(command)
cli.add_command(predictions.predictions)
cli.add_command(targets.targets)


def check_text_arguments(args: list[str]) -> None:
    """Refuse a command-line argument that is not UTF-8 text, naming it.

    A file or folder name of bytes that are not UTF-8 reaches Python decoded with surrogates;
    pyarrow, the shard manifests and every text column take UTF-8 only, so such a path would
    fail deep inside a reader or writer with a ``UnicodeEncodeError``.

    Raises:
        InvalidValueError: The first such argument, escaped with :func:`ascii`.
    """
    for index, arg in enumerate(args, start=1):
        if (err := not_utf8(arg)) is not None:
            raise InvalidValueError(
                f"{ascii(arg)}: command-line argument {index} is not valid UTF-8 text "
                f"({err.reason} at character {err.start}); expected UTF-8 names (shards, "
                "manifests and Parquet paths are UTF-8): rename the file or folder") from err


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (a batch scheduler, ``docker stop``, ``timeout``, ``kill``).

    A subclass of :class:`KeyboardInterrupt`, so the command unwinds exactly as on Ctrl-C:
    every ``finally`` runs (atomic writers remove their temporary files, ``teachers ablate
    run`` saves its run records and split counts) instead of the process dying where it stands.
    """


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signum}")


def install_sigterm_handler() -> None:
    """Make SIGTERM raise :class:`Terminated` in the main thread (the CLI's entry calls this)."""
    signal.signal(signal.SIGTERM, _raise_terminated)


def main() -> None:
    """Run the CLI, turning package errors into one-line messages.

    SIGTERM unwinds the command like Ctrl-C (:class:`Terminated`) and exits with 143.

    Before it exits it runs the garbage collector: with torch imported, a Parquet table read
    from an in-memory buffer (as :func:`~teachers.data.formats.shards.read_shard_table` reads
    every shard) leaves garbage that only the cycle collector frees; freed during
    interpreter shutdown, it aborted the process in about one run in five ("terminate called
    without an active exception", exit 134: 9 of 40 runs of ``data inspect`` failing on a
    shard's content), after the command's error line. Collecting it while everything is
    still alive avoids that.
    """
    code = 0
    install_sigterm_handler()
    try:
        check_text_arguments(sys.argv[1:])
        cli.main(standalone_mode=False)
    except Terminated:
        click.echo("terminated", err=True)
        code = 143
    except click.exceptions.Abort as err:
        # click turns a KeyboardInterrupt (and so Terminated) raised in a command into Abort.
        terminated = isinstance(err.__cause__, Terminated)
        click.echo("terminated" if terminated else "aborted", err=True)
        code = 143 if terminated else 130
    except click.ClickException as err:
        err.show()
        code = err.exit_code
    except TeachersError as err:
        # One line, whatever a wrapped foreign error (YAML, Arrow, torch) put in its text.
        message = " ".join(str(err).split())
        click.echo(f"error: {type(err).__name__}: {message}", err=True)
        code = 1
    gc.collect()
    if code:
        sys.exit(code)
