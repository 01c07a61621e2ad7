"""On-disk cache of reference SRB motions, keyed by a hash of their inputs.

The key (:func:`srb_env.reference.srb_reference.reference_key`) names the inputs and
``REFERENCE_VERSION``; shipped deltas carry it, so it does not change with the code. A
cache file also records a digest of the code that built it (:func:`builder_digest`) and
is rebuilt when that differs: a reference written by other code (an older checkout, a
branch) is never served under the same key.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

from srb_env.atomic import check_writable
from srb_env.locations import cache_root
from srb_env.motion.motion import Motion
from srb_env.npz_file import NpzFormatError, load_npz, save_npz
from srb_env.reference.clip_settings import ClipSettings
from srb_env.reference.contacts import ContactParams
from srb_env.reference.srb_reference import ReferenceSRB, build_reference, reference_key

CACHE_KIND = "reference"
CACHE_FORMAT_VERSION = 1
#: The code a reference is built by: these packages and modules of srb_env.
_BUILDER_SOURCES = ("reference", "character", "motion", "spatial.py")
_PACKAGE_DIR = Path(__file__).resolve().parents[1]


@functools.cache
def builder_digest() -> str:
    """sha256 (first 16 hex digits) of the source files that build a reference."""
    h = hashlib.sha256()
    for name in _BUILDER_SOURCES:
        root = _PACKAGE_DIR / name
        for path in sorted(root.rglob("*.py")) if root.is_dir() else [root]:
            h.update(str(path.relative_to(_PACKAGE_DIR)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The reference motions' cache: :func:`cache_root`, sub-folder ``reference``."""
    return cache_root() / "reference"


def load_reference(
    motion: Motion,
    params: ClipSettings | ContactParams | None = None,
    use_cache: bool = True,
) -> ReferenceSRB:
    """The reference SRB motion of ``motion``, from the cache when its inputs are unchanged.

    ``params``: the clip's settings (or fixed contact thresholds; None: the defaults).

    A cache file that cannot be read (truncated, from another version) or that other
    code wrote (:func:`builder_digest`) is rebuilt.

    Raises:
        NotWritableError: the reference is not cached and the cache folder cannot be
            written (checked before the reference is built).
        ValueError: the reference holds a NaN or infinite value (never cached).
    """
    path = cache_dir() / f"{motion.name}-{reference_key(motion, params)}.npz"
    if use_cache and path.is_file():
        try:
            meta, arrays = load_npz(path, CACHE_KIND, CACHE_FORMAT_VERSION)
            if meta.get("builder") == builder_digest():
                return ReferenceSRB.from_arrays(arrays)
        except (NpzFormatError, KeyError, TypeError, ValueError):
            pass  # unreadable or stale: rebuild below
    if use_cache:
        check_writable(path.parent, "reference cache ($SRB_TRACK_CACHE)")
    ref = build_reference(motion, params)
    arrays = ref.arrays()
    for name, value in arrays.items():
        if np.asarray(value).dtype.kind == "f" and not np.isfinite(value).all():
            raise ValueError(f"{motion.source}: its reference SRB motion has non-finite {name}")
    if use_cache:
        meta = {"builder": builder_digest()}
        save_npz(path, CACHE_KIND, CACHE_FORMAT_VERSION, meta, arrays, compress=False)
    return ref
