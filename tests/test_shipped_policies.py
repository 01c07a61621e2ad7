"""The shipped policies do their job: seeded flat-ground episodes survive."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mmik.cli import main as mmik_main
from mmik.output import load_npz
from srb_env.locations import policies_dir
from srb_env.task.push import PUSH_POINTS_M
from trainers.cli import rollout_main
from trainers.evaluate import EvalSummary, evaluate
from trainers.policy import POLICY_DIR, Policy, resolve_policy, shipped_policies


def test_shipped_walk_survives_seeded_flat_episodes():
    assert {"walk", "run", "jump"} <= set(shipped_policies())
    stats = evaluate(Policy.load("walk"), "SRBTrack-Walk-v0", {"episode_s": 5.0}, 4, seed=30_000)
    summary = EvalSummary.of(stats)
    assert summary.survival == 1.0, stats
    assert summary.com_error_cm < 40


def test_shipped_run_survives_seeded_flat_episodes_on_its_training_env():
    policy = Policy.load("run")
    env_id, env_kwargs = policy.env_for(None, {"episode_s": 5.0})
    assert env_id == "SRBTrack-Run-v0"
    assert env_kwargs["reference_anchor"] == "body"
    summary = EvalSummary.of(evaluate(policy, env_id, env_kwargs, 4, seed=30_000))
    assert summary.survival == 1.0
    assert summary.velocity_error_mps < 1.0  # of the clip's 3.5 m/s


def test_shipped_walk_push_survives_pushes_that_fell_the_walk():
    survival = {}
    for name in ("walk", "walk_push"):
        policy = Policy.load(name)
        pushes = {"force_n": 200.0, "interval_s": 2.0}  # 4 pushes of 0.2 s an episode
        env_id, env_kwargs = policy.env_for(None, {"episode_s": 10.0, "pushes": pushes})
        stats = evaluate(policy, env_id, env_kwargs, 10, seed=20_000)
        survival[name] = EvalSummary.of(stats).survival
    assert survival["walk_push"] >= 0.8, survival  # figures: docs/robustness.md
    assert survival["walk_push"] >= survival["walk"] + 0.3, survival


def test_shipped_walk_env_climbs_stairs_that_fell_walk_push():
    """walk_env, trained on randomised terrains, loads from the packaged assets with its
    training env (randomisation on) and climbs 20 cm stairs, which walk_push, trained on
    flat ground, never does (docs/robustness.md: 1.0 against 0 over 20 episodes)."""
    assert "walk_env" in shipped_policies()
    assert resolve_policy("walk_env") == policies_dir() / "walk_env" / "policy.json"
    policy = Policy.load("walk_env")
    assert policy.trained_on[1]["randomize"]["level"] == 1.0
    stairs = {"kind": "stairs", "rise_m": 0.2, "run_m": 0.3}
    survival = {}
    for name in ("walk_env", "walk_push"):
        policy = Policy.load(name)
        conditions = {"episode_s": 8.0, "terrain": stairs, "pushes": None, "randomize": None}
        env_id, env_kwargs = policy.env_for(None, conditions)
        survival[name] = EvalSummary.of(evaluate(policy, env_id, env_kwargs, 4, seed=0)).survival
    assert survival["walk_env"] >= 0.75, survival
    assert survival["walk_push"] <= 0.25, survival


def test_shipped_walk_env_stands_1000_n_pushes_that_fell_walk_push():
    """walk_env steps with the capture-point landing term (its ``capture_gain``; and a
    bounded contact force) and stands 1000 N body pushes of 0.2 s every 2 s, which fell
    walk_push every time (docs/robustness.md: 1.0 against 0 over 20 episodes); without
    the term the same policy falls more often."""
    pushes = {"force_n": 1000.0, "duration_s": 0.2, "interval_s": 2.0}
    conditions = {"episode_s": 6.0, "terrain": "flat", "pushes": pushes, "randomize": None}
    survival = {}
    for name, extra in (("walk_env", {}), ("walk_push", {}), ("walk_env", {"capture_gain": 0})):
        policy = Policy.load(name)
        env_id, env_kwargs = policy.env_for(None, {**conditions, **extra})
        stats = evaluate(policy, env_id, env_kwargs, 4, seed=0)
        survival[name, bool(extra)] = EvalSummary.of(stats).survival
    assert Policy.load("walk_env").trained_on[1]["capture_gain"] > 0
    assert survival["walk_env", False] == 1.0, survival
    assert survival["walk_push", False] <= 0.25, survival
    assert survival["walk_env", True] <= 0.5, survival


def test_shipped_walk_env_stands_1000_n_arm_shoves_with_its_yaw_weight():
    """walk_env's contact QP weighs the yaw acceleration error less (``qp_yaw_weight``),
    so an off-centre shove spins it rather than tipping it: 1000 N at the arm for 0.2 s
    every 2 s on the sweep's seeds, it stands issue 13's 0.6 (docs/robustness.md,
    "Weighing the spin less": 0.75); with the supplement's cost it stands fewer."""
    assert Policy.load("walk_env").trained_on[1]["qp_yaw_weight"] < 1
    pushes = {"force_n": 1000.0, "duration_s": 0.2, "interval_s": 2.0}
    pushes["point_body_m"] = PUSH_POINTS_M["arm"]
    conditions = {"episode_s": 10.0, "terrain": "flat", "pushes": pushes, "randomize": None}
    survival = {}
    for extra in ({}, {"qp_yaw_weight": 1.0}):
        policy = Policy.load("walk_env")
        env_id, env_kwargs = policy.env_for(None, {**conditions, **extra})
        stats = evaluate(policy, env_id, env_kwargs, 20, seed=0)
        survival[bool(extra)] = EvalSummary.of(stats).survival
    assert survival[False] >= 0.7, survival
    assert survival[True] < survival[False] - 0.1, survival


def test_shipped_walk_env_keeps_to_the_clip_path():
    """walk_env steps with the body anchor and a bounded pull to the clip's path
    (``path_pull_m``): on flat ground its COM stays near the path (docs/robustness.md: 15.6
    cm over these 20 episodes, the world-anchored walk 12.8 cm, issue 13's bound 1.25x);
    without the pull the same policy drifts from it (47.4 cm)."""
    assert Policy.load("walk_env").trained_on[1]["path_pull_m"] > 0
    conditions = {"episode_s": 10.0, "terrain": "flat", "pushes": None, "randomize": None}
    com_error_cm = {}
    for pull in (None, 0.0):
        policy = Policy.load("walk_env")
        extra = {} if pull is None else {"path_pull_m": pull}
        env_id, env_kwargs = policy.env_for(None, {**conditions, **extra})
        summary = EvalSummary.of(evaluate(policy, env_id, env_kwargs, 20, seed=20_000))
        assert summary.survival == 1.0
        com_error_cm[pull] = summary.com_error_cm
    assert com_error_cm[None] < 1.25 * 12.8, com_error_cm
    assert com_error_cm[0.0] > 2 * com_error_cm[None], com_error_cm


@pytest.mark.parametrize(
    ("name", "turn_deg"), [("walk_steer", 90.0), ("run_steer", 45.0), ("jump_steer", 45.0)]
)
def test_shipped_steered_policy_turns_to_its_commands(name, turn_deg):
    """A steered policy turns ``turn_deg`` either way, back to back (issue 12's largest
    steps: the walk 90 deg, the run and the jump 45 deg): in most seeded episodes it
    stands, every turn comes within 10 deg of its command within 2.5 s, and the median
    turn within 2 s (docs/steering.md has the figures over issue 12's episodes)."""
    import gymnasium as gym

    from srb_env.spatial import heading_rad

    policy = Policy.load(name)
    env_id, kwargs = policy.env_for(None, {"heading_commands": None, "episode_s": 10.0})
    env = gym.make(env_id, **kwargs).unwrapped
    survived, settle_s = 0, []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        start = heading_rad(env.snapshot().rot)
        fell = False
        for turn in np.radians([turn_deg, 0.0, -turn_deg]):
            env.set_command(start + turn)
            errors = []
            for _ in range(150):  # 2.5 s
                obs, _, fell, _, _ = env.step(policy(obs, env.action_space.shape[0]))
                if fell:
                    break
                yaw = heading_rad(env.snapshot().rot)
                errors.append(abs(np.remainder(yaw - start - turn + np.pi, 2 * np.pi) - np.pi))
            if fell:
                break
            within = np.flatnonzero(np.array(errors) < np.radians(10.0))
            assert within.size, (seed, np.degrees(min(errors)))
            settle_s.append((within[0] + 1) / 60)
        survived += not fell
    assert survived >= 3, survived
    assert np.median(settle_s) <= 2.0, settle_s


def test_shipped_jump_noise_takes_in_the_walks_that_fell_the_jump():
    """walk_push -> jump -> walk_push (scripts/plans/walk_jump_walk.toml, switched at
    matched events, no training for it): the plan's seeds on which the clip-trained jump
    falls in its own segment stand with jump_noise (its capture gain going with it)."""
    from trainers.rollout import load_plan, record_plan

    plan = load_plan(Path(__file__).parents[1] / "scripts" / "plans" / "walk_jump_walk.toml")
    assert [s.controller for s in plan] == ["walk_push", "jump_noise", "walk_push"]
    clip_trained = [
        dataclasses.replace(s, controller="jump") if s.controller == "jump_noise" else s
        for s in plan
    ]
    given = {"pushes": None}
    for seed in (0, 13, 15):
        recorder, fell, _, controllers = record_plan(clip_trained, "walk_push", given, seed)
        assert fell == "com_too_low", seed  # the jump falls: the case is a real one
        assert recorder.rollout().controller[-1, 0] == 1  # in the jump's segment
        recorder, fell, _, controllers = record_plan(plan, "walk_push", given, seed)
        assert fell is None, seed
        assert [c.capture_gain for c in controllers] == [0.0, 1.0]  # each its own


def test_shipped_steer_run_walk_plan_runs_to_its_heading_under_run_steers_own_rule():
    """walk_steer -> run_steer -> walk_steer along headings (scripts/plans/steer_run_walk.toml,
    the demo's seed): it stands, run_steer runs under its own take-off yaw rule and
    walk_steer without it, and the run holds the commanded 40 deg (relative to the start)
    within a few degrees once it runs alone."""
    from srb_env.spatial import heading_rad, wrap_angle_one
    from trainers.rollout import load_plan, record_plan

    plan = load_plan(Path(__file__).parents[1] / "scripts" / "plans" / "steer_run_walk.toml")
    recorder, fell, _, controllers = record_plan(plan, "walk_steer", {}, 1)
    assert fell is None
    assert [c.takeoff_yaw_gain for c in controllers] == [0.0, 2.0]
    rollout = recorder.rollout()
    heading = np.array([heading_rad(rot) for rot in rollout.rot])
    alone = (rollout.time_s > 6.0) & (rollout.time_s < 8.0)
    assert (rollout.controller[alone, 0] == 1).all()
    assert (rollout.blend_weight[alone] == 0).all()
    target = heading[0] + np.radians(plan[1].heading_deg)
    error_deg = np.degrees([abs(wrap_angle_one(h - target)) for h in heading[alone]])
    assert error_deg.mean() < 5.0, error_deg.mean()


def _jump_steer_with_clock(tmp_path: Path, **clock: object) -> str:
    """A copy of the shipped jump_steer whose run-time ``phase_params`` change by
    ``clock``, after checking that the shipped file sets each of them otherwise."""
    from tests.conftest import copy_shipped_policy
    from trainers.policy_file import read_policy_file, write_run_kwargs

    path = copy_shipped_policy("jump_steer", tmp_path / "jump_steer_other_clock")
    run_kwargs = read_policy_file(path).run_kwargs
    for name, value in clock.items():
        assert run_kwargs["phase_params"][name] != value, name
        run_kwargs["phase_params"][name] = value
    write_run_kwargs(path, run_kwargs)
    return str(path.parent)


def _walk_jump_walk(jump: str, walk_s: float, seed: int):
    """walk_steer -> ``jump`` (4 s) -> walk_steer (4 s), switched at matched events: the
    episode of benchmarks/transitions.py's ``seed`` (its first segment ``walk_s``)."""
    from trainers.rollout import PlanSegment, record_plan

    plan = [
        PlanSegment(None, walk_s, "walk_steer"),
        PlanSegment(None, 4.0, jump, 0.0),
        PlanSegment(None, 4.0, "walk_steer", 0.0),
    ]
    recorder, fell, _, _ = record_plan(plan, "walk_steer", {"pushes": None}, seed)
    return fell, recorder.rollout()


def test_shipped_jump_steer_lands_the_walk_it_takes_in_on_its_ballistic_clock(tmp_path):
    """walk_steer -> jump_steer -> walk_steer, switched at matched events with no training
    for it (the episodes of benchmarks/transitions.py's seeds 6 and 114): the walk hands
    over above the jump's crouch, so the body leaves slower than the clip. On the signed
    stride clock alone the jump plays its flight slower than the body falls, and both feet
    are still in swing when it comes down; with the ballistic flight rule its policy file
    names, the reference lands with the body and the episode stands."""
    stride_clock = _jump_steer_with_clock(tmp_path, ballistic_flight=False)
    for seed, walk_s in ((6, 3.337), (114, 3.162)):
        for jump, falls in ((stride_clock, True), ("jump_steer", False)):
            fell, rollout = _walk_jump_walk(jump, walk_s, seed)
            assert (fell is not None) == falls, (seed, jump)
            if falls:  # in the first flight, both feet in swing
                assert rollout.controller[-1, 0] == 1
                assert not rollout.contact[-1].any()


def test_shipped_jump_steer_takes_off_before_the_walk_it_took_in_leaves_its_feet(tmp_path):
    """The same transitions, the benchmark's seeds 32 and 110: the jump lands the walk, but
    the body keeps the walk's speed through the standing stance after it. With the signed
    stride rule as it is, the stance lasts long enough for the feet to be left behind the
    COM, and a later take-off throws the body down (2.5 s or more after the switch);
    with the stance hurried by the gain its policy file names, the episodes stand."""
    plain_stance = _jump_steer_with_clock(tmp_path, stance_ahead_gain=1.0)
    for seed, walk_s in ((32, 3.878), (110, 3.488)):
        for jump, falls in ((plain_stance, True), ("jump_steer", False)):
            fell, rollout = _walk_jump_walk(jump, walk_s, seed)
            assert (fell is not None) == falls, (seed, jump)
            if falls:  # the jump's, after its first landing
                assert rollout.controller[-1, 0] == 1
                assert rollout.time_s[-1] > walk_s + 2.5


def test_walk_env_hands_over_to_run_env_with_its_own_contact_limits():
    """walk_env -> run_env -> walk_env, blended over 1 s (benchmarks/transitions.py's
    episode of seed 0, training randomisation off): walk_env was trained with a normal
    force cap of 850 N a point, a 0.5 m path pull and a yaw weight of 0.2; run with
    them, as it was before each controller's own travelled with it, the run fell in each
    of the benchmark's 20 episodes. Each controller now steps with its own (run_env: no
    cap, no pull, yaw weight 1), and the episode stands."""
    from trainers.rollout import PlanSegment, record_plan

    plan = [
        PlanSegment(None, 3.521, "walk_env"),
        PlanSegment(None, 4.0, "run_env", 1.0),
        PlanSegment(None, 4.0, "walk_env", 1.0),
    ]
    given = {"pushes": None, "randomize": None}
    recorder, fell, _, controllers = record_plan(plan, "walk_env", given, 0)
    assert fell is None
    assert [c.max_normal_force_n for c in controllers] == [850.0, None]
    held = {**given, "max_normal_force_n": 850.0, "path_pull_m": 0.5, "qp_yaw_weight": 0.2}
    recorder, fell, _, _ = record_plan(plan, "walk_env", held, 0)
    assert fell is not None
    assert recorder.rollout().controller[-1, 1] == 1  # with the run in force


#: Every shipped policy, each with its MMIK deltas (issue 11's targets for each).
SHIPPED = [
    "walk",
    "run",
    "jump",
    "walk_push",
    "walk_env",
    "run_env",
    "walk_steer",
    "run_steer",
    "jump_steer",
    "jump_noise",
]


def test_every_shipped_policy_is_checked_here():
    assert sorted(SHIPPED) == shipped_policies()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_rollouts_retarget_with_their_deltas(name, tmp_path):
    """Each policy's rollout, retargeted with its shipped deltas, keeps the full body's
    contact points on their targets, every frame converged, no knee or elbow bent backwards."""
    rollout, out = tmp_path / "r.npz", tmp_path / "full.npz"
    plain = '{"pushes": null, "heading_commands": null, "randomize": null}'
    no_pushes = ["--env-kwargs", plain]
    assert (
        rollout_main([name, "--seconds", "3", "--seed", "2", *no_pushes, "-o", str(rollout)]) == 0
    )
    deltas = POLICY_DIR / name / "deltas.npz"
    assert mmik_main(["retarget", str(rollout), "-o", str(out), "--deltas", str(deltas)]) == 0
    quality = load_npz(out)[2]["quality"]
    assert quality["contact_target_error_mean_cm"] < 5.0, quality
    assert quality["contact_target_error_max_cm"] < 20.0, quality
    assert quality["unconverged_frames"] == 0, quality
    assert quality["hyperextended_frames"] == 0, quality
