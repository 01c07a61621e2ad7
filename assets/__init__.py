"""Shipped data: trained policies with their config, evaluations and MMIK deltas.

Installed as the package ``srb_track_assets`` (``setup.py`` maps it onto this folder);
code finds it with :func:`srb_env.locations.policies_dir`, never by a path of its own.
"""
