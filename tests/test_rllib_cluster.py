"""``srb-train --backend rllib --address auto`` joining a Ray cluster begun by
``ray start --head`` (one node, loopback, 2 CPUs): it trains there, exports a policy file
srb-eval reads, and the head is stopped whatever happens.

srb-train runs as a command here, in a process of its own, as a user runs it: Ray reads
``LOOPBACK_ENV`` when it is imported."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from trainers.cli import eval_main
from trainers.policy_file import read_policy_file

pytest.importorskip("ray.rllib", reason="the ray extra: pip install 'srb-track[ray]'")

ROOT = Path(__file__).resolve().parents[1]
#: Ray resolves ``--node-ip-address 127.0.0.1`` to this machine's routable address on
#: Linux (``ray._private.services.resolve_ip_for_localhost``) unless clusters are off:
#: then every node address it picks is the loopback one.
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
HEAD_START_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_port(port: int, head: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + HEAD_START_S
    while time.monotonic() < deadline:
        if head.poll() is not None:
            raise RuntimeError(f"ray start --head exited ({head.returncode}):\n{log.read_text()}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise RuntimeError(f"ray start --head: no GCS on port {port} in {HEAD_START_S} s")


def _stop(head: subprocess.Popen) -> None:
    """Stop the head we started, by its process group: SIGTERM makes ``ray start
    --block`` shut its node down (``ray stop`` would end every Ray of this user)."""
    if head.poll() is None:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()


def _loopback_env() -> dict[str, str]:
    """This process's environment with ``LOOPBACK_ENV`` and this tree on the Python path
    (the env runners on the head import srb_env)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, **LOOPBACK_ENV, "PYTHONPATH": path}


@pytest.fixture
def ray_head() -> Iterator[tuple[str, Path]]:
    """(address, temp dir) of a one-node Ray cluster of 2 CPUs begun by ``ray start
    --head`` on a free port of the loopback address."""
    port = _free_port()
    client_port, agent_port = _free_port(), _free_port()
    env = _loopback_env()
    ray_cli = [sys.executable, "-c", "from ray.scripts.scripts import main; main()"]
    options = ["start", "--head", "--block", "--port", str(port), "--num-cpus", "2"]
    options += ["--node-ip-address", "127.0.0.1", "--include-dashboard", "false"]
    options += ["--ray-client-server-port", str(client_port)]
    options += ["--dashboard-agent-listen-port", str(agent_port), "--disable-usage-stats"]
    with tempfile.TemporaryDirectory(prefix="ray", dir="/tmp") as temp_dir:  # short: sockets
        log = Path(temp_dir) / "head.log"
        with log.open("w") as out:
            head = subprocess.Popen(
                [*ray_cli, *options, "--temp-dir", temp_dir],
                env=env,
                cwd=ROOT,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        try:
            _wait_for_port(port, head, log)
            yield f"127.0.0.1:{port}", Path(temp_dir)
        finally:
            _stop(head)


@pytest.mark.slow  # two Ray starts (head, driver) and a command: 2-3 min on a loaded machine;
# the short run of tests/test_rllib_backend.py stays in the default suite
def test_address_auto_trains_on_a_ray_start_head(ray_head, tmp_path, capsys):
    address, temp_dir = ray_head
    out = tmp_path / "run"
    args = ["--backend", "rllib", "--address", "auto", "--env-runners", "2", "--n-envs", "2"]
    args += ["--samples-per-update", "256", "--batch-size", "128", "--n-epochs", "1"]
    args += ["--total-steps", "512", "--checkpoint-every", "512", "--eval-every", "512"]
    args += ["--eval-episodes", "1", "--eval-episode-s", "0.5", "--out", str(out)]
    # RAY_ADDRESS names this head, so "auto" finds it and no other Ray of this machine.
    env = {**_loopback_env(), "RAY_ADDRESS": address}
    command = [sys.executable, "-m", "trainers.cli", "srb-train", *args]
    done = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    # The driver joined this head: its first job's driver log is in the head's session.
    assert list(temp_dir.glob("session_latest/logs/python-core-driver-01000000*"))
    contents = read_policy_file(out / "policy.json")
    assert contents.samples == 512
    assert contents.normalizer is not None
    assert contents.normalizer.count >= 512
    report = tmp_path / "eval"
    assert eval_main([str(out), "--episodes", "1", "--episode-s", "0.5", "--out", str(report)]) == 0
    assert (report / "episodes.csv").is_file()
    capsys.readouterr()
