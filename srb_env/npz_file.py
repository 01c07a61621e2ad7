"""Versioned ``.npz`` files: named arrays plus a JSON ``meta`` entry saying what they are.

Every file the project exchanges (rollouts, MMIK deltas and output, the reference cache)
is one of these: arrays only (read with ``allow_pickle=False``, so loading runs no code),
and ``meta["kind"]`` and ``meta["format_version"]`` checked on load, every error naming
the file. Written atomically (:func:`srb_env.atomic.atomic_path`).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from srb_env.atomic import atomic_path


class NpzFormatError(ValueError):
    """A file that is not the expected kind, version or shape; the message names it."""


def write_npz(
    path: str | Path,
    kind: str,
    version: int,
    meta: dict[str, Any],
    arrays: dict[str, np.ndarray],
    compress: bool = True,
) -> None:
    """Write the file at ``path`` directly (see :func:`save_npz` for the atomic form).

    Raises:
        TypeError: ``meta`` is not JSON-serialisable (the offending value is named).
    """
    full = {"kind": kind, "format_version": version, **meta}
    try:
        text = json.dumps(full)
    except TypeError as err:
        raise TypeError(f"{path}: {kind} metadata is not JSON-serialisable ({err})") from err
    writer = np.savez_compressed if compress else np.savez
    # Through a file object: given a name not ending in ".npz", numpy would write to that
    # name plus ".npz" instead.
    with open(path, "wb") as file:
        writer(file, meta=np.array(text), **arrays)


def save_npz(
    path: str | Path,
    kind: str,
    version: int,
    meta: dict[str, Any],
    arrays: dict[str, np.ndarray],
    compress: bool = True,
) -> Path:
    """Write the file atomically (readers see the old file or the whole new one)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        write_npz(tmp, kind, version, meta, arrays, compress)
    return path


def load_npz(
    path: str | Path,
    kind: str,
    version: int,
    error: type[NpzFormatError] = NpzFormatError,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by :func:`save_npz`: (meta without kind and version, arrays).

    Raises:
        FileNotFoundError: no such file.
        NpzFormatError (or ``error``): unreadable, truncated, not JSON metadata, another
            kind or version; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {kind} file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
        raise error(f"{path}: not a readable {kind} file ({err})") from err
    if "meta" not in arrays:
        raise error(f"{path}: no 'meta' entry: not a {kind} file")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as err:
        raise error(f"{path}: field 'meta' is not JSON ({err})") from err
    if not isinstance(meta, dict):
        raise error(f"{path}: field 'meta' is not a JSON object")
    found = meta.pop("kind", None)
    if found != kind:
        raise error(f"{path}: a {found!r} file, expected a {kind!r} file")
    found_version = meta.pop("format_version", None)
    if found_version != version:
        raise error(
            f"{path}: {kind} format version {found_version!r}; this srb-track reads "
            f"version {version}"
        )
    return meta, arrays
