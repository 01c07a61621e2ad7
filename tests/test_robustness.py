"""``srb-robustness``: its sweep covers every condition the issue names, and it reports them."""

from __future__ import annotations

from trainers.cli import robustness_main as main
from trainers.robustness import default_cases


def test_sweep_covers_terrains_and_pushes():
    cases = default_cases()
    by_category = {c.category: [x.value for x in cases if x.category == c.category] for c in cases}
    assert set(by_category) == {
        "flat",
        "height field, 4 m features",
        "height field, 2 m features",
        "slope",
        "stairs up",
        "stairs down",
        "friction",
        "pushes at the body",
        "pushes at the head",
        "pushes at the arm",
        "pushes at the leg",
        "pushes on a 0.3 m height field",
    }
    assert all(len(v) >= 3 for k, v in by_category.items() if k != "flat")
    assert max(by_category["height field, 4 m features"]) == 1.0
    assert by_category["stairs down"] == [0.1, 0.15, 0.2, 0.25, 0.3]
    down = [c for c in cases if c.category == "stairs down"]
    assert all(c.env_kwargs["terrain"]["rise_m"] < 0 for c in down)
    pushes = [c for c in cases if c.category.startswith("pushes at")]
    assert all(c.env_kwargs["pushes"]["duration_s"] == 0.2 for c in pushes)
    assert max(c.value for c in pushes) == 1500.0
    # Every case sets the whole condition: a policy trained under pushes is evaluated
    # without them on the terrains, and on flat ground under the pushes.
    assert all(c.env_kwargs["pushes"] is None for c in cases if "pushes" not in c.category)
    assert all(c.env_kwargs["terrain"] == "flat" for c in pushes + cases[:1])
    assert all(c.env_kwargs["friction_mu"] == 1.0 for c in cases if c.category != "friction")


def test_report_and_plot(tmp_path, capsys):
    assert main(["zero", "--episodes", "1", "--episode-s", "0.1", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "robustness.md").read_text()
    assert report.count("\n| ") == len(default_cases()) + 2  # header, rule, a row per case
    assert (tmp_path / "robustness.png").stat().st_size > 1000
    assert "| stairs down | rise_m | 0.15 |" in capsys.readouterr().out
