"""``srb-robustness``: a policy, zero-shot, on terrains and pushes it was not trained on.

For each case, K seeded episodes (10 s by default) through ``srb-eval``'s episode loop;
prints a markdown table and writes it with a plot of survival per parameter::

    srb-robustness walk --episodes 10 --out docs/robustness

Pushes start every 2 s of episode time; since every episode starts at a random phase,
they land at random points of the gait cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from srb_env.atomic import atomic_path


@dataclass(frozen=True)
class Case:
    """One evaluation condition: a category, the swept parameter's value and the env
    keywords that set it (always both ``terrain`` and ``pushes``, so that a policy trained
    under pushes or on a terrain is not also pushed, or on that terrain, in other rows)."""

    category: str
    parameter: str
    value: float
    env_kwargs: dict[str, Any]


def _condition(terrain: str | dict[str, Any] = "flat", pushes: dict | None = None) -> dict:
    return {"terrain": terrain, "pushes": pushes}


def default_cases() -> list[Case]:
    """Height fields, slopes, stairs and pushes of increasing difficulty."""
    cases = [Case("flat", "-", 0.0, _condition())]
    cases += [
        Case(
            "height field",
            "amplitude_m",
            a,
            _condition({"kind": "heightfield", "amplitude_m": a}),
        )
        for a in (0.05, 0.1, 0.2, 0.3)
    ]
    cases += [
        Case("slope", "angle_deg", a, _condition({"kind": "slope", "angle_deg": a}))
        for a in (-10.0, -5.0, 5.0, 10.0, 15.0)
    ]
    cases += [
        Case("stairs", "rise_m", r, _condition({"kind": "stairs", "rise_m": r, "run_m": 0.3}))
        for r in (0.05, 0.1, 0.15)
    ]
    cases += [
        Case(
            "pushes",
            "force_n",
            f,
            _condition(pushes={"force_n": f, "duration_s": 0.2, "interval_s": 2.0}),
        )
        for f in (100.0, 200.0, 300.0, 400.0, 600.0)
    ]
    return cases


def plot_robustness(rows: list[dict[str, Any]], title: str, path: Path) -> Path:
    """Survival against the swept parameter, one panel per category (flat as a line)."""
    categories = [c for c in dict.fromkeys(r["category"] for r in rows) if c != "flat"]
    flat = [r["survival"] for r in rows if r["category"] == "flat"]
    fig = Figure(figsize=(3.2 * len(categories), 3.2))
    axes = fig.subplots(1, len(categories), sharey=True, squeeze=False)[0]
    for ax, category in zip(axes, categories, strict=True):
        sel = [r for r in rows if r["category"] == category]
        ax.plot([r["value"] for r in sel], [r["survival"] for r in sel], "o-")
        if flat:
            ax.axhline(flat[0], color="gray", ls="--", lw=0.8, label="flat")
        ax.set_xlabel(sel[0]["parameter"])
        ax.set_title(category)
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("survival")
    axes[0].legend(loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return path
