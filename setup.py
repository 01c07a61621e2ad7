"""Package discovery that pyproject.toml cannot express (it takes a found list or a fixed
one, not both): the code packages found as usual, plus ``srb_track_assets``, the
top-level ``assets/`` folder installed as package data. Everything else is in
pyproject.toml."""

from setuptools import find_packages, setup

setup(
    packages=[
        *find_packages(include=["srb_env*", "trainers*", "mmik*", "srb_live*"]),
        "srb_track_assets",
    ],
    package_dir={"srb_track_assets": "assets"},
)
