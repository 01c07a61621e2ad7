"""On-disk cache of reference SRB motions, keyed by a hash of their inputs."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from srb_env.atomic import atomic_path
from srb_env.locations import cache_root
from srb_env.motion.motion import Motion
from srb_env.reference.contacts import ContactParams
from srb_env.reference.srb_reference import ReferenceSRB, build_reference, reference_key


def cache_dir() -> Path:
    """The reference motions' cache: :func:`cache_root`, sub-folder ``reference``."""
    return cache_root() / "reference"


def load_reference(
    motion: Motion, params: ContactParams | None = None, use_cache: bool = True
) -> ReferenceSRB:
    """The reference SRB motion of ``motion``, from the cache when its inputs are unchanged.

    A cache file that cannot be read (truncated, from another version) is rebuilt.
    """
    params = params or ContactParams()
    path = cache_dir() / f"{motion.name}-{reference_key(motion, params)}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path) as data:
                return ReferenceSRB.from_arrays(dict(data))
        except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
            pass  # unreadable or stale: rebuild below
    ref = build_reference(motion, params)
    if use_cache:
        with atomic_path(path) as tmp:
            np.savez(tmp, **ref.arrays())
    return ref
