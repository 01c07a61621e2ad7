"""The page's downloads: the recording as a rollout file, and its full body as BVH and MP4.

The rollout is the recorder's (``srb_env.wrappers.RolloutRecorder``: the steps of the
env in force since it started, its last restart or "Record from now"). A blended switch
goes on in the same recording (format 4: the controllers in force, the blend weight and
each clip's own time per step, every controller in ``meta["controllers"]``); a hard
switch, a terrain change or a fall starts a new one. The full body comes from the
project's own command, ``mmik retarget`` with the shipped deltas of the env's own
controller (controller 0; ``mmik`` takes every other controller's shipped deltas), run
in a subprocess at low priority so that it does not hold the simulation thread's
interpreter.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from srb_live.app import LiveApp

#: A retarget (and its video) of a long recording takes a while; give up after this (s).
RETARGET_TIMEOUT_S = 600.0
#: Fewer recorded steps than this cannot be retargeted (two output frames at 30 fps).
MIN_STEPS = 3


class Downloads:
    """Builds the files for a tab (state: the folder the files are written in)."""

    def __init__(self, app: LiveApp):
        self.app = app
        self.folder = Path(tempfile.mkdtemp(prefix="srb-live-"))
        self._busy = threading.Lock()

    def _save_rollout(self, done: threading.Event, out: dict[str, Any]) -> None:
        """On the simulation thread: write the recording (between steps)."""
        recorder = self.app.session.controller.env
        try:
            if recorder.recorded_steps < MIN_STEPS:
                out["error"] = "nothing recorded yet: let it run a moment"
                return
            out["name"] = self.app.session.controller.name
            out["path"] = recorder.save(self.folder / "srb_live_rollout.npz")
        finally:
            done.set()

    def _rollout_file(self) -> dict[str, Any]:
        done, out = threading.Event(), {}
        self.app.request(lambda: self._save_rollout(done, out))
        if not done.wait(timeout=10.0):
            out["error"] = "the simulation thread did not answer in 10 s"
        return out

    def rollout(self, client: Any) -> None:
        """Send the recording's rollout file to ``client``."""
        out = self._rollout_file()
        if "error" in out:
            self.app.request(lambda: _refuse(out["error"]), client)
            return
        client.send_file_download(out["path"].name, out["path"].read_bytes(), save_immediately=True)

    def full_body(self, client: Any) -> None:
        """Retarget the recording (``mmik retarget``) and send its BVH and MP4 to ``client``."""
        if not self._busy.acquire(blocking=False):
            self.app.request(lambda: _refuse("a retarget is already running"), client)
            return
        try:
            self._retarget_for(client)
        finally:
            self._busy.release()

    def _retarget_for(self, client: Any) -> None:
        out = self._rollout_file()
        if "error" in out:
            self.app.request(lambda: _refuse(out["error"]), client)
            return
        note = client.add_notification("srb-live", "retargeting the recording...", loading=True)
        full = self.folder / "srb_live_fullbody.npz"
        command = [sys.executable, "-m", "mmik.cli", "retarget", str(out["path"]), "-o", str(full)]
        command += ["--deltas", out["name"], "--video", str(full.with_suffix(".mp4"))]
        try:
            done = subprocess.run(
                ["nice", "-n", "10", *command],
                capture_output=True,
                text=True,
                timeout=RETARGET_TIMEOUT_S,
                check=False,
            )
        except subprocess.TimeoutExpired:
            done = None
        note.remove()
        if done is None or done.returncode != 0:
            why = "timed out" if done is None else done.stderr.strip().splitlines()[-1:]
            self.app.request(lambda: _refuse(f"mmik retarget failed: {why}"), client)
            return
        for path in (full.with_suffix(".bvh"), full.with_suffix(".mp4")):
            client.send_file_download(path.name, path.read_bytes(), save_immediately=True)


def _refuse(text: str) -> None:
    from srb_live.session import LiveInputError

    raise LiveInputError(text)
