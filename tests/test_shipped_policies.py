"""The shipped policies do their job: seeded flat-ground episodes survive."""

from __future__ import annotations

from trainers.evaluate import EvalSummary, evaluate
from trainers.policy import Policy, shipped_policies


def test_shipped_walk_survives_seeded_flat_episodes():
    assert "walk" in shipped_policies()
    stats = evaluate(Policy.load("walk"), "SRBTrack-Walk-v0", {"episode_s": 5.0}, 4, seed=30_000)
    summary = EvalSummary.of(stats)
    assert summary.survival == 1.0, stats
    assert summary.com_error_cm < 40
