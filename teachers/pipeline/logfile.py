"""Stage log files written atomically: a hidden temporary file beside the log, renamed over it.

The runner and its workers never open ``logs/<stage>.log`` itself for writing: a stage's output
goes to ``logs/.<stage>.log.XXXX.tmp`` (what :mod:`teachers.data.formats.shards` names its
temporary files), which replaces the log when the stage ends, however it ends. So a log is
always a whole run's output, and a symlink left at the log's path is replaced, never written
through (``os.replace`` renames over the link itself, not over what it points at).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

# The shard writers' private helpers: one naming and one file-mode rule for every atomic file.
from teachers.data.formats.shards import _new_file_mode, _temp_file
from teachers.errors import OutputPathError


@contextmanager
def atomic_log(path: Path) -> Iterator[TextIO]:
    """A text file that replaces ``path`` when the block ends (also on an error: a partial log).

    Raises:
        OutputPathError: The log's directory cannot be written, or the rename fails.
    """
    fd, tmp = _temp_file(path)
    try:
        with os.fdopen(fd, "w") as handle:
            yield handle
    finally:
        try:
            os.chmod(tmp, _new_file_mode())
            os.replace(tmp, path)
        except OSError as err:
            Path(tmp).unlink(missing_ok=True)
            raise OutputPathError(f"{path}: cannot write the stage log "
                                  f"({err.strerror or err})") from err
