"""Convergence as ``srb-curves`` defines it, and its plot."""

from __future__ import annotations

from trainers.cli import curves_main as main
from trainers.curves import Curve


def _curve(survival, error):
    n = len(survival)
    return Curve("run", list(range(1, n + 1)), [60.0 * i for i in range(n)], survival, error)


def test_converged_at_the_start_of_the_final_good_stretch():
    curve = _curve([0.1, 1.0, 0.8, 1.0, 1.0, 1.0], [30, 8, 9, 5.5, 5, 5.2])
    assert curve.converged_index() == 3
    # The error must have plateaued too: 8 cm > 1.25 x 5 cm.
    assert _curve([1.0, 1.0, 1.0], [8, 5, 5]).converged_index() == 1
    assert _curve([1.0, 1.0, 0.9], [5, 5, 5]).converged_index() is None


def test_command_prints_and_plots(tmp_path, capsys):
    run = tmp_path / "walk"
    run.mkdir()
    (run / "eval.csv").write_text(
        "samples,wall_s,survival,com_error_cm\n100,10,0.2,20\n200,20,1.0,5\n300,30,1.0,5\n"
    )
    assert main([str(run), "-o", str(tmp_path / "c.png")]) == 0
    assert "| walk | 200 | 0.3 | 1.00 | 5.0 |" in capsys.readouterr().out
    assert (tmp_path / "c.png").stat().st_size > 1000
    assert main([str(tmp_path / "none"), "-o", str(tmp_path / "d.png")]) == 2


def test_a_truncated_row_is_dropped_with_a_message(tmp_path, capsys):
    run = tmp_path / "walk"
    run.mkdir()
    (run / "eval.csv").write_text(
        "samples,wall_s,survival,com_error_cm\n100,10,1.0,5\n200,20,1.0,5\n300,30,1.\n"
    )
    assert main([str(run), "-o", str(tmp_path / "c.png")]) == 0
    captured = capsys.readouterr()
    assert "eval.csv: line 4 is incomplete" in captured.err
    assert "| walk | 100 | 0.2 | 1.00 | 5.0 |" in captured.out
