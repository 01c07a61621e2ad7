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
from srb_env.task.push import PUSH_POINTS_M


@dataclass(frozen=True)
class Case:
    """One evaluation condition: a category, the swept parameter's value and the env
    keywords that set it (always ``terrain`` and ``pushes``, so that a policy trained
    under pushes or on a terrain is not also pushed, or on that terrain, in other rows,
    and ``randomize`` off, so that a policy trained with episode randomisation meets
    the case's condition, not a draw)."""

    category: str
    parameter: str
    value: float
    env_kwargs: dict[str, Any]


def _condition(
    terrain: str | dict[str, Any] = "flat", pushes: dict | None = None, friction_mu: float = 1.0
) -> dict:
    return {"terrain": terrain, "pushes": pushes, "friction_mu": friction_mu, "randomize": None}


def _pushes(force_n: float, point: str) -> dict[str, Any]:
    """0.2 s pushes every 2 s at ``point`` (a key of ``PUSH_POINTS_M``)."""
    return {
        "force_n": force_n,
        "duration_s": 0.2,
        "interval_s": 2.0,
        "point_body_m": PUSH_POINTS_M[point],
    }


def default_cases() -> list[Case]:
    """The sweep of issue 13: height fields of 0.1-1 m at 4 m and 2 m features, slopes
    of -25 to 25 degrees, stairs of 10-30 cm up and down, friction 0.3-1, pushes of
    200-1500 N at the body, head, arm and leg, and pushes on a height field."""
    cases = [Case("flat", "-", 0.0, _condition())]
    for feature in (4.0, 2.0):
        cases += [
            Case(
                f"height field, {feature:g} m features",
                "amplitude_m",
                a,
                _condition({"kind": "heightfield", "amplitude_m": a, "feature_size_m": feature}),
            )
            for a in (0.1, 0.3, 0.5, 1.0)
        ]
    cases += [
        Case("slope", "angle_deg", a, _condition({"kind": "slope", "angle_deg": a}))
        for a in (-25.0, -15.0, -10.0, -5.0, 5.0, 10.0, 15.0, 25.0)
    ]
    for way, sign in (("up", 1.0), ("down", -1.0)):
        cases += [
            Case(
                f"stairs {way}",
                "rise_m",
                r,
                _condition({"kind": "stairs", "rise_m": sign * r, "run_m": 0.3}),
            )
            for r in (0.1, 0.15, 0.2, 0.25, 0.3)
        ]
    cases += [
        Case("friction", "friction_mu", mu, _condition(friction_mu=mu)) for mu in (0.3, 0.5, 0.7)
    ]
    for point in PUSH_POINTS_M:
        cases += [
            Case(f"pushes at the {point}", "force_n", f, _condition(pushes=_pushes(f, point)))
            for f in (200.0, 400.0, 600.0, 1000.0, 1500.0)
        ]
    rough = {"kind": "heightfield", "amplitude_m": 0.3, "feature_size_m": 4.0}
    cases += [
        Case(
            "pushes on a 0.3 m height field",
            "force_n",
            f,
            _condition(rough, _pushes(f, "body")),
        )
        for f in (200.0, 400.0, 600.0)
    ]
    return cases


#: Panels per row of the robustness plot.
PLOT_COLUMNS = 4


def plot_robustness(rows: list[dict[str, Any]], title: str, path: Path) -> Path:
    """Survival against the swept parameter, one panel per category (flat as a line)."""
    categories = [c for c in dict.fromkeys(r["category"] for r in rows) if c != "flat"]
    flat = [r["survival"] for r in rows if r["category"] == "flat"]
    cols = min(PLOT_COLUMNS, len(categories))
    rows_n = -(-len(categories) // cols)
    fig = Figure(figsize=(3.2 * cols, 3.0 * rows_n))
    axes = fig.subplots(rows_n, cols, sharey=True, squeeze=False).ravel()
    for ax in axes[len(categories) :]:
        ax.set_visible(False)
    for ax, category in zip(axes, categories, strict=False):
        sel = [r for r in rows if r["category"] == category]
        ax.plot([r["value"] for r in sel], [r["survival"] for r in sel], "o-")
        if flat:
            ax.axhline(flat[0], color="gray", ls="--", lw=0.8, label="flat")
        ax.set_xlabel(sel[0]["parameter"])
        ax.set_title(category, fontsize=9)
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("survival")
    axes[0].legend(loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return path
