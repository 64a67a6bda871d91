"""Output paths checked against a stage's inputs: no writer writes into what it reads.

Every writer calls :func:`refuse_overlap` before it reads or writes anything. A single-file
writer (``targets export``, ``predictions export``, ``plot``) must not write a file that is,
or lies inside, one of its input files or shard sets; a shard-set writer (``cluster``,
``predictions import``, ``data import``, ``predict``) must not write a directory that is,
lies inside, or holds one of its inputs. Paths are compared after ``resolve()`` (symlinks,
``..`` and relative spellings), so ``S/../S`` and a link to ``S`` are ``S``.

Names found by listing a folder (a predictions folder's member folders) are checked to be UTF-8
text by :func:`check_utf8_path`; names given on the command line are checked by the CLI.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from teachers.errors import InvalidValueError, OutputPathError


def check_utf8_path(path: Path, what: str) -> None:
    """Refuse a path found on disk whose name is not UTF-8 text, naming it.

    Such a name reaches Python decoded with surrogates; pyarrow and the manifests take UTF-8
    only, so it would fail later with a ``UnicodeEncodeError``.

    Args:
        path: The path (its every part is checked).
        what: What it is, for the message (``member folder``).

    Raises:
        InvalidValueError: Naming the path, escaped with :func:`ascii`.
    """
    if (err := not_utf8(str(path))) is not None:
        raise InvalidValueError(f"{ascii(str(path))}: the {what}'s name is not valid UTF-8 text "
                                f"({err.reason}); rename it (shards and manifests name files "
                                "in UTF-8)") from err


def not_utf8(text: str) -> UnicodeEncodeError | None:
    """The error encoding ``text`` as UTF-8 raises (a name decoded with surrogates), or None.

    Every check that a name, id or argument is UTF-8 text asks this, then raises its own
    :class:`~teachers.errors.InvalidValueError` naming what to rename.
    """
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as err:
        return err
    return None


def _resolved(path: Path) -> Path:
    return Path(path).expanduser().resolve()


def refuse_overlap(out: Path, inputs: Mapping[str, Path | str | None], kind: str = "output"
                   ) -> None:
    """Refuse an output path that is, lies inside or holds one of ``inputs``.

    Args:
        out: The file or directory about to be written.
        inputs: What the input is (``--shards``, ``targets``) -> its path; None is skipped.
        kind: What ``out`` is, for messages (``output file``, ``output directory``).

    Raises:
        OutputPathError: Naming the output, the input and how they overlap.
    """
    target = _resolved(out)
    for name, given in inputs.items():
        if given is None or not str(given):
            continue
        source = _resolved(Path(given))
        if target == source:
            relation = "is"
        elif target.is_relative_to(source):
            relation = "is inside"
        elif source.is_relative_to(target):
            relation = "holds"
        else:
            continue
        raise OutputPathError(f"{out}: the {kind} {relation} the input {name} {given}; writing "
                              "it would change what this command reads, expected a path "
                              "outside every input")
