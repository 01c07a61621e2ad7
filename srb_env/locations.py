"""Where srb-track's files are: the shipped data and the cache.

The shipped data (policies, their evaluations and MMIK deltas) is the repository's
top-level ``assets/`` folder in a source checkout, and in an installed package the
package ``srb_track_assets`` that ``setup.py`` maps onto that folder, found with
:mod:`importlib.resources`. Everything that reads shipped data goes through
:func:`policies_dir`; everything cached goes under :func:`cache_root`.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

#: The import name of the installed ``assets/`` folder.
ASSETS_PACKAGE = "srb_track_assets"
_CHECKOUT = Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    """The shipped data folder (holding ``policies/``).

    Raises:
        FileNotFoundError: when neither a checkout's ``assets/`` nor the installed
            package is there (a broken install).
    """
    # The checkout this code runs from comes first: with PYTHONPATH set to a checkout,
    # the import system may find the package data of another install instead.
    if (_CHECKOUT / "pyproject.toml").is_file() and (_CHECKOUT / "assets" / "policies").is_dir():
        return _CHECKOUT / "assets"
    try:
        root = importlib.resources.files(ASSETS_PACKAGE)
    except ModuleNotFoundError as err:
        raise FileNotFoundError(
            f"no shipped data: neither {_CHECKOUT / 'assets'} nor the installed package "
            f"{ASSETS_PACKAGE} exists; reinstall srb-track"
        ) from err
    if not isinstance(root, Path):  # a zipped install: the loaders need real files
        raise FileNotFoundError(f"{ASSETS_PACKAGE} is not installed as files: {root}")
    return root


def policies_dir() -> Path:
    """The shipped policies: ``policies_dir() / <name> / model.zip``, ``deltas.npz``, ..."""
    return assets_dir() / "policies"


def cache_root() -> Path:
    """srb-track's cache folder: ``$SRB_TRACK_CACHE`` or ``~/.cache/srb-track``."""
    return Path(os.environ.get("SRB_TRACK_CACHE") or Path.home() / ".cache" / "srb-track")
