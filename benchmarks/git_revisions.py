"""Run a benchmark case on an earlier git revision, for ratios taken under the same load.

A benchmark script that supports ``--previous REV`` extracts that revision's source tree
(``git archive``) once and runs itself in a subprocess with that tree on ``PYTHONPATH``
(and as its working directory), alternating with subprocesses on this tree, so both
revisions see the same load on the machine. The subprocess prints its figures on its
last output line.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator

#: This checkout's root (the parent of benchmarks/).
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@contextlib.contextmanager
def revision_tree(rev: str) -> Iterator[str]:
    """A temporary directory holding the source tree of git revision ``rev``."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(
            ["git", "-C", ROOT, "archive", rev], capture_output=True, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        yield tmp


def figures_of(source_dir: str, script: str, args: list[str]) -> list[float]:
    """The numbers on the last output line of ``python script args`` run on the source
    tree in ``source_dir``.

    Raises:
        RuntimeError: the run failed (the tail of its stderr in the message).
    """
    command = [sys.executable, os.path.abspath(script), *args]
    env = {**os.environ, "PYTHONPATH": source_dir}
    out = subprocess.run(command, cwd=source_dir, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{args} run in {source_dir} failed:\n{out.stderr[-2000:]}")
    return [float(x) for x in out.stdout.strip().splitlines()[-1].split()]
