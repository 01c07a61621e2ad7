"""Atomic file writes: readers see the old file or the complete new one, never a partial one.

Also the checks that go with them: a folder is writable (before the work that fills it
starts), and the temporary files a killed writer left behind can be found and removed.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)
#: Marks the temporary files of ``atomic_path``: ``.<stem>.partial-<random><suffix>``.
PARTIAL_MARK = ".partial-"


class NotWritableError(OSError):
    """An output or cache folder that cannot be written; the message names it."""


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched. The
    temporary name keeps ``path``'s suffix, so writers that infer a format from it work.
    A writer killed outright (kill -9) leaves its temporary file: ``remove_partial_files``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.stem}{PARTIAL_MARK}", suffix=path.suffix
    )
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_partial_files(folder: str | Path) -> list[Path]:
    """Delete the temporary files ``atomic_path`` left in ``folder`` (not its sub-folders)
    when its writer was killed; returns them. Only call it while no writer is at work
    there (a run directory under its lock)."""
    found = sorted(Path(folder).glob(f".*{PARTIAL_MARK}*"))
    for path in found:
        path.unlink(missing_ok=True)
    return found


def check_writable(folder: str | Path, what: str) -> Path:
    """Create ``folder`` if needed and check a file can be written there, so that a
    command fails before its work rather than after it.

    Args:
        folder: the folder.
        what: what it is for, for the message (e.g. "--out").

    Raises:
        NotWritableError: it cannot be created or written; the message names it and why.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=f".probe{PARTIAL_MARK}")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise NotWritableError(
            f"{what} {folder}: cannot write there ({err.strerror or err})"
        ) from err
    return folder
