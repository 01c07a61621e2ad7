"""The ``srb-ref`` command: summary, plot, flags and errors."""

from __future__ import annotations

from srb_env.commands.srb_ref import main
from tests.conftest import CMU_BVH


def test_prints_summary_and_writes_plot(tmp_path, capsys):
    assert main(["walk", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "walk: 39 frames at 30 fps, loop, 1.267 s per cycle" in out
    assert (tmp_path / "walk.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_contact_flags_change_the_detection(tmp_path, capsys):
    main(["walk", "--out-dir", str(tmp_path), "--height-threshold", "0.005"])
    strict = capsys.readouterr().out
    main(["walk", "--out-dir", str(tmp_path)])
    assert strict != capsys.readouterr().out


def test_reads_bvh(tmp_path, capsys):
    assert main([str(CMU_BVH), "--out-dir", str(tmp_path), "--loop", "open"]) == 0
    assert "1247 frames at 120 fps, open" in capsys.readouterr().out


def test_open_take_loops_a_stride_by_default_and_says_so(tmp_path, capsys):
    assert main([str(CMU_BVH), "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "starts and ends at rest: looping the stride of frames" in out
    assert "loop='open'" in out  # how to override
    assert "cmu_131_02_start_walk_stop-cycle:" in out
    assert ", loop," in out
    assert "flight 0.000 s" in out


def test_bad_input_is_reported_with_its_name(tmp_path, capsys):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    assert main([str(bad), "--out-dir", str(tmp_path)]) == 2
    assert str(bad) in capsys.readouterr().err
    assert main(["moonwalk", "--out-dir", str(tmp_path)]) == 2
    assert "moonwalk" in capsys.readouterr().err
