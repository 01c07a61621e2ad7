"""``LiveApp``: the viser server, its page's controls and the simulation thread.

One thread steps the :class:`srb_live.session.LiveSession` at the policy rate in real
time (:class:`srb_live.pacing.Pacer`), draws each step (SRB, contacts, forces, push,
ghost), the full body every ``deltas.dt_s`` (MMIK frame by frame), and follows the
character with each tab's camera. The page's controls run in viser's threads and only
queue requests; the simulation thread applies them between steps, so a request never
lands mid-step, and a bad one (out of range, unknown) answers that tab with a message.
Every tab sees and drives the same character; a second tab is told so.
"""

from __future__ import annotations

import math
import queue
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from srb_env.spatial import heading_rad
from srb_live.downloads import Downloads
from srb_live.pacing import Pacer, RateMeter
from srb_live.scene import LiveScene
from srb_live.session import (
    BOX_MASSES_KG,
    MAX_BLEND_S,
    MAX_PUSH_N,
    MAX_PUSH_POINT_M,
    PUSH_DURATION_RANGE_S,
    TERRAINS,
    LiveInputError,
    LiveSession,
    live_controllers,
)

#: Status and plots are refreshed this often (s of wall time).
STATUS_PERIOD_S = 0.25
#: Heading keys turn the command by this much (deg).
HEADING_KEY_STEP_DEG = 15.0
#: Follow camera's offset from the COM when a tab opens (m).
CAMERA_OFFSET_M = np.array([-2.0, -2.6, 1.0])
#: Errors of a step that restart the controller instead of stopping the thread.
STEP_ERRORS = (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError)


#: The box menu's entry for no box.
NO_BOX = "none"


@dataclass
class LiveSettings:
    """What the page sets that the simulation thread reads (plain values)."""

    paused: bool = False
    single_steps: int = 0
    speed: float = 1.0
    full_body: bool = True
    ghost: bool = True
    follow: bool = True


@dataclass
class LiveStats:
    """What the page shows and the tests read (copied out under the app's lock)."""

    time_s: float = 0.0
    steps: int = 0
    controller: str = ""
    clip: str = ""
    blend_weight: float | None = None
    blend_s: float = 0.0
    pending: str | None = None
    switches: int = 0
    terrain: str = ""
    com_pos_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    lin_vel_mps: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    heading_deg: float = 0.0
    command_deg: float | None = None
    steerable: bool = False
    realtime_factor: float = 0.0
    behind: bool = False
    srb_fps: float = 0.0
    body_fps: float = 0.0
    push_latency_ms: float | None = None
    push_effect_s: float | None = None
    push_effect_epoch_s: float | None = None
    push_dv_mps: list[float] | None = None
    push_force_n: list[float] | None = None
    falls: int = 0
    clients: int = 0
    messages: list[str] = field(default_factory=list)


class LiveApp:
    """The live page (module docstring).

    Args:
        host, port: where to serve (port 0: a free one).
        controller, terrain: what runs first.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        controller: str = "walk_steer",
        terrain: str = "flat",
    ):
        self.session = LiveSession(controller, terrain)
        self.settings = LiveSettings()
        self._stats = LiveStats()
        self._lock = threading.Lock()
        self._requests: queue.Queue[tuple[Callable[[], Any], viser.ClientHandle | None]] = (
            queue.Queue()
        )
        self._stop = threading.Event()
        self._push_asked_at: float | None = None
        self._push_from_mps: np.ndarray | None = None
        self._push_from_steps = 0  # the episode's step count when the push was applied
        self._srb_rate, self._body_rate = RateMeter(), RateMeter()
        self.pacer = Pacer(self.session.controller.base.simulation.policy_dt_s)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.scene = LiveScene(self.server)
        self.downloads = Downloads(self)
        self._build_gui()
        self._show_character()
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(lambda _client: self._count_clients())
        self._thread = threading.Thread(target=self._run, name="srb-live-sim", daemon=True)

    # ------------------------------------------------------------ lifecycle

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return (
            f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{self.server.get_port()}"
        )

    def start(self) -> LiveApp:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the simulation thread and the server."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self.server.stop()

    def stats(self) -> LiveStats:
        """A copy of the live figures."""
        with self._lock:
            return LiveStats(**{k: _copy(v) for k, v in vars(self._stats).items()})

    def request(self, action: Callable[[], Any], client: viser.ClientHandle | None = None):
        """Run ``action`` on the simulation thread before its next step; a
        :class:`LiveInputError` it raises is shown to ``client`` (all tabs when None)."""
        self._requests.put((action, client))

    def switch(self, controller: str) -> None:
        """Switch the controller (from any thread: queued for the simulation thread)."""
        self.request(lambda: self._switch(controller))

    def set_blend(self, blend_s: float) -> None:
        """Set the page's blend of the next switches (from any thread: the control's
        update queues it for the simulation thread)."""
        self._blend.value = blend_s

    def set_terrain(self, terrain: str) -> None:
        """Change the terrain (from any thread: queued for the simulation thread)."""
        self.request(lambda: self._set_terrain(terrain))

    # ------------------------------------------------------------ page

    def _build_gui(self) -> None:
        gui = self.server.gui
        self._status = gui.add_markdown("starting")
        with gui.add_folder("Controller"):
            self._controller = gui.add_dropdown(
                "Controller", live_controllers(), initial_value=self.session.controller.name
            )
            self._blend = gui.add_number(
                "Blend (s)", self.session.blend_s, min=0.0, max=MAX_BLEND_S, step=0.1
            )
            self._heading = gui.add_slider("Heading (deg)", -180.0, 180.0, 5.0, 0.0)
        with gui.add_folder("Push"):
            self._push_force = gui.add_number(
                "Force (N)", 200.0, min=0.0, max=MAX_PUSH_N, step=10.0
            )
            low, high = PUSH_DURATION_RANGE_S
            self._push_duration = gui.add_number("Duration (s)", 0.2, min=low, max=high, step=0.05)
            self._push_yaw = gui.add_slider(
                "Direction (deg from facing)", -180.0, 180.0, 15.0, 90.0
            )
            limit = MAX_PUSH_POINT_M
            self._push_point = gui.add_vector3(
                "Point (body, m)", (0.0, 0.0, 0.0), min=(-limit,) * 3, max=(limit,) * 3, step=0.05
            )
            self._push_button = gui.add_button("Push (P, or click the body)")
        with gui.add_folder("World"):
            self._terrain = gui.add_dropdown(
                "Terrain", list(TERRAINS), initial_value=self.session.terrain_name
            )
            self._box = gui.add_dropdown(
                "Box ahead (friction 0.5)", [NO_BOX, *(f"{m:g} kg" for m in BOX_MASSES_KG)]
            )
            self._pause = gui.add_checkbox("Pause (space)", False)
            self._step_button = gui.add_button("Single step (S)")
            self._speed = gui.add_slider("Speed (x real time)", 0.1, 2.0, 0.05, 1.0)
            self._full_body = gui.add_checkbox("Full body (MMIK)", True)
            self._ghost = gui.add_checkbox("Reference ghost", True)
            self._follow = gui.add_checkbox("Follow camera", True)
        with gui.add_folder("Record"):
            self._record_restart = gui.add_button("Record from now")
            self._download_rollout = gui.add_button("Download rollout (.npz)")
            self._download_full = gui.add_button("Download full body (.bvh, .mp4)")
        with gui.add_folder("Plots"):
            self._plots = _add_plots(gui)
        self._wire_gui()
        self._add_keys()

    def _wire_gui(self) -> None:
        self._controller.on_update(lambda e: self._ask(e, self._switch, self._controller.value))
        self._blend.on_update(lambda e: self._ask(e, self.session.set_blend, e.target.value))
        self._heading.on_update(lambda e: self._ask(e, self.session.set_heading, e.target.value))
        self._terrain.on_update(lambda e: self._ask(e, self._set_terrain, self._terrain.value))
        self._box.on_update(lambda e: self._ask(e, self._set_box, self._box.value))
        self._push_button.on_click(lambda e: self._ask_push(e.client))
        self._step_button.on_click(lambda _e: self._single_step())
        self._record_restart.on_click(lambda e: self._ask(e, self._restart_recording))
        self._download_rollout.on_click(lambda e: self.downloads.rollout(e.client))
        self._download_full.on_click(lambda e: self.downloads.full_body(e.client))
        for handle, name in (
            (self._pause, "paused"),
            (self._full_body, "full_body"),
            (self._ghost, "ghost"),
            (self._follow, "follow"),
        ):
            handle.on_update(lambda e, name=name: setattr(self.settings, name, e.target.value))
        self._speed.on_update(self._set_speed)

    def _add_keys(self) -> None:
        keys = (
            ("Turn left", "arrowleft", lambda: self._turn(HEADING_KEY_STEP_DEG)),
            ("Turn right", "arrowright", lambda: self._turn(-HEADING_KEY_STEP_DEG)),
            ("Push", "P", lambda: self._ask_push(None)),
            (
                "Pause / resume",
                "space",
                lambda: setattr(self._pause, "value", not self._pause.value),
            ),
            ("Single step", "S", self._single_step),
        )
        for label, key, action in keys:
            self.server.gui.add_command(label, hotkey=key).on_trigger(lambda _e, a=action: a())

    def _ask(self, event: Any, action: Callable[..., Any], *args: Any) -> None:
        self.request(lambda: action(*args), getattr(event, "client", None))

    def _restart_recording(self) -> None:
        self.session.controller.env.restart()

    def _turn(self, delta_deg: float) -> None:
        value = math.remainder(self._heading.value + delta_deg, 360.0)
        self._heading.value = round(value / 5.0) * 5.0  # its on_update sends the command

    def _single_step(self) -> None:
        self._pause.value = True
        self.settings.paused = True
        self.settings.single_steps += 1

    def _set_speed(self, event: Any) -> None:
        speed = event.target.value
        if not (isinstance(speed, int | float) and 0.1 <= speed <= 2.0):
            self._notify(f"speed {speed!r}: give 0.1 to 2", event.client)
            return
        self.settings.speed = float(speed)

    def _ask_push(self, client: viser.ClientHandle | None, point_body_m: Any = None) -> None:
        force, duration = self._push_force.value, self._push_duration.value
        relative_yaw = self._push_yaw.value
        point = self._push_point.value if point_body_m is None else point_body_m
        asked_at = time.perf_counter()

        def push() -> None:
            facing = math.degrees(heading_rad(self.session.snapshot().rot))
            yaw = facing + relative_yaw if _is_number(relative_yaw) else relative_yaw
            applied = self.session.push(force, duration, yaw, point)
            with self._lock:
                self._stats.push_force_n = applied.tolist()
            self._push_asked_at = asked_at
            before = self.session.snapshot()
            self._push_from_mps, self._push_from_steps = before.lin_vel_mps, before.steps

        self.request(push, client)

    def _switch(self, name: str) -> None:
        # the menu echoing a switch already made is a no-op in the session
        restarts = self.session.restarts
        note = self.session.switch(name)
        if note is not None:
            self._notify(note, None)
        self._controller.value = name
        if self.session.restarts != restarts:
            self._show_character()

    def _set_terrain(self, name: str) -> None:
        if name == self.session.terrain_name:
            return
        self.session.set_terrain(name)
        self._terrain.value = name
        self._show_character()

    def _set_box(self, choice: str) -> None:
        mass = None if choice == NO_BOX else float(choice.removesuffix(" kg"))
        if mass == self.session.box_mass_kg:
            return
        self.session.set_box(mass)
        self._show_character()

    def _show_character(self) -> None:
        base = self.session.controller.base
        body = base.simulation.body_params
        srb = self.scene.set_character(body.mass_kg, body.inertia_body_kgm2, base.motion.character)
        srb.on_click(self._clicked_body)
        snap = self.session.snapshot()
        self.scene.set_terrain(base.terrain, snap.com_pos_m[:2])
        self.scene.show_srb(snap, self.settings.ghost)
        self.scene.show_boxes(base.simulation.box_corners_m())

    def _clicked_body(self, event: Any) -> None:
        """A click on the SRB: push at the clicked point of its surface, along the view."""
        snap = self.session.snapshot()
        origin = np.asarray(event.ray_origin)
        direction = np.asarray(event.ray_direction)
        # the point on the ray nearest the COM stands in for the hit point
        along = float((snap.com_pos_m - origin) @ direction)
        point_body = snap.rot.T @ (origin + along * direction - snap.com_pos_m)
        point_body = np.clip(point_body, -MAX_PUSH_POINT_M, MAX_PUSH_POINT_M)
        view_yaw = math.degrees(math.atan2(direction[1], direction[0]))
        facing = math.degrees(heading_rad(snap.rot))
        self._push_yaw.value = round(math.remainder(view_yaw - facing, 360.0))
        self._ask_push(event.client, point_body.tolist())

    def _client_connected(self, client: viser.ClientHandle) -> None:
        snap = self.session.snapshot()
        client.camera.position = snap.com_pos_m + CAMERA_OFFSET_M
        client.camera.look_at = snap.com_pos_m
        count = self._count_clients()
        if count > 1:
            self._notify(
                f"{count} tabs are open: they show and drive the same character "
                "(the last control used wins).",
                None,
            )

    def _count_clients(self) -> int:
        count = len(self.server.get_clients())
        with self._lock:
            self._stats.clients = count
        return count

    def _notify(self, text: str, client: viser.ClientHandle | None, title: str = "srb-live"):
        with self._lock:
            self._stats.messages = [*self._stats.messages[-19:], text]
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for target in targets:
            target.add_notification(title, text, auto_close_seconds=6.0, color="yellow")

    # ------------------------------------------------------------ simulation thread

    def _run(self) -> None:
        last_status = 0.0
        while not self._stop.is_set():
            self._apply_requests()
            now = time.perf_counter()
            if now - last_status > STATUS_PERIOD_S:  # paused too: the page says so
                self._publish_status()
                last_status = now
            if self._hold():
                continue
            try:
                self._step_once()
            except Exception as err:  # noqa: BLE001 (the server outlives any failed step)
                self._notify(f"internal error in a step ({err!r}); the controller restarts", None)
                self.session.restart()
            if not self.settings.paused:
                self.pacer.wait(self.settings.speed)

    def _hold(self) -> bool:
        """Whether to wait instead of stepping (paused with no single step asked)."""
        settings = self.settings
        if settings.paused and settings.single_steps <= 0:
            self.pacer.restart()
            time.sleep(0.02)
            return True
        if settings.paused:
            settings.single_steps -= 1
        return False

    def _apply_requests(self) -> None:
        while True:
            try:
                action, client = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                action()
            except LiveInputError as err:
                self._notify(str(err), client, "input refused")

    def _step_once(self) -> None:
        session = self.session
        try:
            report = session.step()
        except STEP_ERRORS as err:
            self._notify(f"the step failed ({err}); {session.active} restarts", None)
            session.restart()
            return
        snap = report.snapshot
        if report.note is not None:
            self._notify(report.note, None)
        if report.fell is not None:
            self._notify(f"fell ({report.fell}): {session.active} restarts", None)
            with self._lock:
                self._stats.falls += 1
        # the full body and the cameras at the deltas' frame rate (30 fps), the SRB every step
        frame = snap.steps % max(1, round(session.retargeter.dt_s / self.pacer.dt_s)) == 0
        with self.server.atomic():
            self.scene.show_srb(snap, self.settings.ghost)
            if len(snap.box_center_m):
                self.scene.show_boxes(session.controller.base.simulation.box_corners_m())
            if self.settings.full_body and frame:
                self.scene.show_body(session.full_body(snap))
                self._body_rate.tick()
            elif not self.settings.full_body:
                self.scene.show_body(None)
            if self.settings.follow and frame:
                self._move_cameras(snap.com_pos_m)
        self.server.flush()
        self._srb_rate.tick()
        self._after_push(snap)

    def _after_push(self, snap: Any) -> None:
        """Note the latency from a push's request to the first drawn step it acts in,
        and the velocity change over the push (from the step before to the first after;
        none when the episode restarted in between, a fall: its velocities are another
        episode's)."""
        pushing = bool(np.any(snap.push_force_n))
        if self._push_asked_at is not None and pushing:
            now = time.perf_counter()
            with self._lock:
                self._stats.push_latency_ms = 1000.0 * (now - self._push_asked_at)
                self._stats.push_effect_s = now
                self._stats.push_effect_epoch_s = time.time()
            self._push_asked_at = None
        elif self._push_asked_at is None and self._push_from_mps is not None and not pushing:
            if snap.steps > self._push_from_steps:
                with self._lock:
                    self._stats.push_dv_mps = (snap.lin_vel_mps - self._push_from_mps).tolist()
            self._push_from_mps = None

    def _move_cameras(self, com_m: np.ndarray) -> None:
        """Move each tab's camera with the COM, keeping the tab's own view angle."""
        for client in list(self.server.get_clients().values()):
            camera = client.camera
            try:
                shift = com_m - np.asarray(camera.look_at)
            except AssertionError:  # the tab has not reported its camera yet
                continue
            if np.linalg.norm(shift) > 1e-3:
                with warnings.catch_warnings():  # a tab closing now: nothing to deliver
                    warnings.filterwarnings("ignore", "Queued a .* on a closed connection")
                    camera.position = np.asarray(camera.position) + shift

    def _publish_status(self) -> None:
        session, pacer = self.session, self.pacer
        snap = session.snapshot()
        c = session.controller
        command = session.heading_command_rad
        with self._lock:
            s = self._stats
            s.time_s, s.steps = snap.time_s, snap.steps
            s.controller, s.clip, s.switches = session.active, session.clip_name, session.switches
            s.blend_weight, s.blend_s, s.pending = (
                session.blend_weight,
                session.blend_s,
                session.pending,
            )
            s.terrain, s.steerable = session.terrain_name, c.steerable
            s.com_pos_m, s.lin_vel_mps = snap.com_pos_m.tolist(), snap.lin_vel_mps.tolist()
            s.heading_deg = math.degrees(heading_rad(snap.rot))
            s.command_deg = None if command is None else math.degrees(command)
            s.realtime_factor = pacer.realtime_factor()
            s.behind = pacer.behind(self.settings.speed)
            s.srb_fps, s.body_fps = self._srb_rate.rate_hz(), self._body_rate.rate_hz()
            stats = LiveStats(**vars(s))
        self._status.content = status_markdown(stats, self.settings)
        _update_plots(self._plots, session.history)


def status_markdown(s: LiveStats, settings: LiveSettings) -> str:
    """The page's status lines."""
    if settings.paused:
        timing = "**paused**"
    elif s.behind:
        timing = (
            f"**behind: {s.realtime_factor:.2f}x real time** (asked {settings.speed:g}x); "
            "this machine cannot keep up, so the simulation slows down (no physics step "
            "is dropped)"
        )
    else:
        timing = f"{s.realtime_factor:.2f}x real time"
    latency = "-" if s.push_latency_ms is None else f"{s.push_latency_ms:.0f} ms"
    steer = "" if s.steerable else " (follows its clip's heading; walk_steer steers)"
    blend = f"blend {s.blend_s:g} s" if s.blend_s > 0 else "hard switch"
    if s.blend_weight is not None:
        blend = f"**blending: weight {s.blend_weight:.2f}**"
    if s.pending is not None:
        blend += f"; {s.pending} next"
    return "\n\n".join(
        [
            f"**{s.controller}** ({s.clip}) on {s.terrain}{steer}; t = {s.time_s:.1f} s",
            f"switch: {blend}",
            f"{timing}; SRB {s.srb_fps:.0f} fps, full body {s.body_fps:.0f} fps",
            f"push: click to effect {latency}; falls {s.falls}; tabs {s.clients}",
        ]
    )


def _add_plots(gui: Any) -> list[Any]:
    from viser import uplot

    empty = (np.zeros(2), np.zeros(2))
    plots = []
    for title, names in (
        ("speed (m/s)", ["speed"]),
        ("heading vs command (deg)", ["heading", "command"]),
        ("phase (rad)", ["phase"]),
        ("blend weight (during a blend)", ["weight"]),
    ):
        series = [uplot.Series(label="t (s)")]
        colours = ["#1f77b4", "#d62728"]
        series += [uplot.Series(label=n, stroke=colours[i], width=2) for i, n in enumerate(names)]
        data = (empty[0], *[empty[1]] * len(names))
        plots.append(gui.add_uplot(data, tuple(series), title=title, aspect=2.0))
    return plots


def _update_plots(plots: list[Any], history: Any) -> None:
    if len(history) < 2:
        return
    h = np.array(history, dtype=float)
    t = h[:, 0]
    command = np.degrees(h[:, 3])
    plots[0].data = (t, h[:, 1])
    plots[1].data = (t, np.degrees(h[:, 2]), np.where(np.isfinite(command), command, np.nan))
    plots[2].data = (t, h[:, 4])
    plots[3].data = (t, h[:, 5])


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _copy(value: Any) -> Any:
    return list(value) if isinstance(value, list) else value
