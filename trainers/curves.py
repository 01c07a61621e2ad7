"""``srb-curves``: learning curves of training runs and the samples they took to converge.

Convergence, defined once: a run has converged at the first evaluation from which every
later evaluation (``eval.csv``: seeded 10 s episodes on flat ground) has a survival of
at least ``SURVIVAL_TARGET`` and a COM tracking error no worse than ``PLATEAU_RATIO``
times the best one of the run (the error has plateaued).

    srb-curves runs/walk runs/run -o docs/img/learning_curves.png
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from matplotlib.figure import Figure

from srb_env.atomic import atomic_path
from trainers.eval_csv import read_eval_rows

SURVIVAL_TARGET = 0.95
PLATEAU_RATIO = 1.25


@dataclass(frozen=True)
class Curve:
    """One run's evaluations (parallel lists, in sample order)."""

    name: str
    samples: list[int]
    wall_s: list[float]
    survival: list[float]
    com_error_cm: list[float]

    @classmethod
    def read(cls, run_dir: Path) -> Curve:
        path = run_dir / "eval.csv"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no evaluations (was the run trained with srb-train?)")
        rows = read_eval_rows(path, numeric=("survival", "com_error_cm"))
        if not rows:
            raise ValueError(f"{path}: no rows")
        return cls(
            run_dir.name,
            [int(r["samples"]) for r in rows],
            [float(r["wall_s"]) for r in rows],
            [float(r["survival"]) for r in rows],
            [float(r["com_error_cm"]) for r in rows],
        )

    def converged_index(self) -> int | None:
        """Index of the evaluation at which the run converged (see module docs), or None."""
        best = min(self.com_error_cm)
        ok = [
            s >= SURVIVAL_TARGET and e <= PLATEAU_RATIO * best
            for s, e in zip(self.survival, self.com_error_cm, strict=True)
        ]
        index = None
        for i in range(len(ok) - 1, -1, -1):
            if not ok[i]:
                break
            index = i
        return index


def plot_curves(curves: list[Curve], path: Path) -> Path:
    """Survival and COM error against samples and against wall time (2 x 2 panels)."""
    fig = Figure(figsize=(10, 6.5))
    axes = fig.subplots(2, 2, sharey="row")
    for curve in curves:
        i = curve.converged_index()
        for col, x in enumerate((curve.samples, [w / 60 for w in curve.wall_s])):
            for row, y in enumerate((curve.survival, curve.com_error_cm)):
                (line,) = axes[row, col].plot(x, y, label=curve.name)
                if i is not None:
                    axes[row, col].plot(x[i], y[i], "o", color=line.get_color())
    for col, label in enumerate(("samples", "training wall time (min)")):
        axes[1, col].set_xlabel(label)
    axes[0, 0].set_ylabel("survival (10 s episodes)")
    axes[1, 0].set_ylabel("COM tracking error (cm, log)")
    axes[1, 0].set_yscale("log")  # body-anchored runs drift metres from the clip's path
    axes[0, 0].axhline(SURVIVAL_TARGET, color="gray", ls="--", lw=0.8)
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncols=3)
    fig.suptitle("Learning curves (dots: convergence)")
    fig.tight_layout(rect=(0, 0.045 * (1 + len(curves) // 3), 1, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return path
