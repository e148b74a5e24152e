"""Run-log metrics on hand-made records, the encoder checks' thresholds, and the report figure."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from pickalo.runtime.errors import ConfigError
from pickalo.runtime.pick.report import run_windows, violin_figure
from pickalo.runtime.files import write_json
from pickalo.runtime.pick.runlog import SUMMARY, RunLog, summary
from pickalo.runtime.pick.verify import Verification


def records(shift: float = 0.0, last_ok: bool = True):
    def a(t, outcome, ms):
        return {"kind": "attempt", "t": t + shift, "outcome": outcome, "planning_ms": ms, "compute_s": 1.0, "wait_s": 0.5,
                "motion_s": 2.0, "touches": 1}

    def e(t, ms):
        return {"kind": "early_exit", "t": t + shift, "planning_ms": ms, "compute_s": 1.0, "wait_s": 0.0}

    return [{"kind": "start", "t": 0.0}, a(10, "picked", 5), a(20, "empty", 7), e(30, 40), a(50, "picked", 6),
            a(70, "picked", 9), e(80, 50), e(90, 60), {"kind": "fault", "t": 95.0, "fault": "collision", "collisions": [{}]},
            a(130, "picked" if last_ok else "slip", 8), {"kind": "end", "t": 150.0, "reason": "time"}]


def test_summary_and_windows_by_hand():
    s = summary(records(), wall_s=600.0, window_s=60.0)
    assert (s["attempts"], s["picks"], s["early_exits"], s["iterations"]) == (5, 4, 3, 8)
    assert s["sr"] == pytest.approx(4 / 5) and s["eer"] == pytest.approx(3 / 8)
    assert s["mpph"] == pytest.approx(4 / (150 / 3600))
    assert s["sim_minutes"] == pytest.approx(2.5) and s["wall_minutes"] == pytest.approx(10.0)
    assert s["collisions"] == 1 and s["faults"] == {"collision": 1} and s["touches"] == 5
    assert s["outcomes"] == {"picked": 4, "empty": 1}
    assert s["planning_ms_p50"] == pytest.approx(np.percentile([5, 7, 40, 6, 9, 50, 60, 8], 50))
    assert s["planning_ms_p95"] == pytest.approx(np.percentile([5, 7, 40, 6, 9, 50, 60, 8], 95))
    assert s["robot_wait_s"] == pytest.approx(5 * 0.5) and s["motion_s"] == pytest.approx(5 * 2.0)
    w = s["windows"]
    assert [x["attempts"] for x in w] == [3, 1, 1] and [x["picks"] for x in w] == [2, 1, 1]
    assert [x["early_exits"] for x in w] == [1, 2, 0]
    assert w[0]["sr"] == pytest.approx(2 / 3) and w[1]["eer"] == pytest.approx(2 / 3) and w[2]["eer"] == 0.0
    assert [x["mpph"] for x in w] == pytest.approx([120.0, 60.0, 120.0])
    assert w[2]["minutes"] == pytest.approx(0.5)
    assert s["early_exit_blockers"] == {}  # no early exit said what blocked it


def test_early_exit_blockers_are_pooled_over_the_sampled_candidates():
    rs = records()
    rs[3]["blockers"] = {"sampled": 10, "voxels": 10, "targets": 4}
    rs[6]["blockers"] = {"sampled": 30, "voxels": 15, "static": 30}
    s = summary(rs, wall_s=600.0, window_s=60.0)
    assert s["early_exit_blockers"] == pytest.approx({"static": 30 / 40, "targets": 4 / 40, "voxels": 25 / 40})


def test_plan_failures_are_pooled_over_attempts_and_early_exits():
    rs = records()
    assert summary(rs, 1.0, 60.0)["plan_failures"] == {}  # no record said why
    rs[1].update(tried=3, failures={"stage1: gripper in collision": 2})
    rs[3].update(tried=4, failures={"stage1: gripper in collision": 2, "stage2: approach blocked": 2, "budget": 1})
    rs[4].update(tried=1, failures={})
    f = summary(rs, 1.0, 60.0)["plan_failures"]
    assert f == {"tried": 8, "stage1: gripper in collision": 4, "stage2: approach blocked": 2, "budget": 1}
    assert list(f)[:2] == ["tried", "stage1: gripper in collision"]  # most frequent first


def test_simulated_attempts_summarise_their_pose_error_per_outcome():
    rs = records()
    errors = iter([(0.5, 1.0, "tray", [1]), (6.0, 9.0, None, []), (1.5, 2.0, "table", []), (0.7, 0.5, None, [2]),
                   (1.0, 3.0, "tray", [1])])
    for r in rs:
        if r["kind"] == "attempt":
            te, re, landed, to_tray = next(errors)
            r["truth"] = {"part": 1, "te_mm": te, "re_deg": re, "left_bin": landed is not None, "landed": landed, "to_tray": to_tray}
    t = summary(rs, 1.0, 60.0)["truth"]
    assert t["empty"] == {"n": 1, "te_mm_p50": 6.0, "re_deg_p50": 9.0, "te_mm_p90": 6.0, "left_bin": 0, "on_tray": 0,
                          "other_to_tray": 0}
    assert t["picked"]["left_bin"] == 3 and t["picked"]["on_tray"] == 2  # one "picked" part is still in the bin, one fell on the table
    assert t["picked"]["other_to_tray"] == 1  # the one still in the bin: the fingers took part 2 instead
    assert t["picked"]["n"] == 4 and t["picked"]["te_mm_p50"] == pytest.approx(np.median([0.5, 1.5, 0.7, 1.0]))
    assert summary(records(), 1.0, 60.0)["truth"] == {}  # a real cell's log has none


def test_report_draws_the_windows_of_several_runs(tmp_path):
    dirs = []
    for k, ok in enumerate((True, False, True)):
        d = tmp_path / f"run{k}"
        log = RunLog(d)
        for r in records(shift=k, last_ok=ok):
            log.write(r)
        log.close()
        dirs.append(d)
    # 1-minute windows: the third (0.5 min) is too short to count (more than half a window counts).
    assert [x["picks"] for x in run_windows(dirs[0], 1.0)] == [2, 1]
    out = violin_figure(dirs, tmp_path / "report.png", window_minutes=1.0)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 400 and img.shape[1] > 400
    assert img.std() > 10  # something was drawn


def test_encoder_checks_at_the_papers_epsilon():
    v = Verification.from_recipe({"empty_width": 1e-4, "slip_speed": 1e-4, "slip_window": 0.1})
    assert v.after_close(0.00009) == "empty" and v.after_close(0.00011) is None
    t = np.arange(0.0, 1.0, 1 / 240)
    # Held: the width jitters by 0.1 mm back and forth (the solver while the arm accelerates): no slip.
    held = np.column_stack([t, 0.024 + 1e-4 * np.sin(2 * np.pi * 40 * t), np.zeros_like(t)])
    slip, vmax = v.while_carrying(held)
    assert slip is None and vmax < 1e-4
    # Creeping shut at 0.5 mm/s from t = 0.5 s: a slip, at the speed it creeps.
    creep = np.column_stack([t, 0.024 - 5e-4 * np.clip(t - 0.5, 0, None), np.zeros_like(t)])
    slip, vmax = v.while_carrying(creep)
    assert slip == "slip" and vmax == pytest.approx(5e-4, rel=1e-6)
    # A part turning in the pads pushes them 6 mm apart and they follow it back fast, but not past where they
    # gripped: held, no slip (the same closing 0.1 mm further is one).
    bump = 0.006 * np.clip(np.sin(np.pi * np.clip((t - 0.3) / 0.2, 0, 1)), 0, None)
    pushed = np.column_stack([t, 0.005 + bump, np.zeros_like(t)])
    assert v.while_carrying(pushed) == (None, 0.0)
    past = pushed.copy()
    past[t > 0.5, 1] -= 2e-4
    assert v.while_carrying(past)[0] == "slip"
    # Fingers that end a carry closed hold nothing, however slowly they got there.
    shut = np.column_stack([t, np.clip(0.024 - 0.03 * t, 0.0, None), np.zeros_like(t)])
    assert Verification(1e-4, 1.0, 0.1).while_carrying(shut)[0] == "slip"
    assert v.while_carrying(np.zeros((0, 3))) == (None, 0.0)
    with pytest.raises(ConfigError, match="positive"):
        Verification.from_recipe({"empty_width": 0.0, "slip_speed": 1e-4, "slip_window": 0.1})


def test_report_cli_tables_runs_and_draws(tmp_path, capsys):
    from pickalo.cli.main import main

    dirs = []
    for k in range(2):
        log = RunLog(tmp_path / f"run{k}")
        for r in records(shift=k):
            log.write({**r, "segmenter": "oracle"} if r["kind"] == "start" else r)
        log.close()
        dirs.append(str(tmp_path / f"run{k}"))
    write_json(tmp_path / "run1" / SUMMARY, {"wall_minutes": 12.5, "sim_truth": {"left_the_bin": 37}})
    assert main(["report", *dirs, f"out={tmp_path / 'cmp.png'}", "window=1"]) == 0
    out = capsys.readouterr().out
    assert "run0" in out and "run1" in out and "80.0%" in out  # SR 4/5 of each run
    assert "oracle" in out and re.search(r"│\s+37\s+│", out) and "12.5" in out  # from run1's summary.json
    assert main(["report", dirs[0], f"out={tmp_path / 'first.png'}", "minutes=1"]) == 0
    out = capsys.readouterr().out  # the first simulated minute: attempts at 10, 20, 50 s (2 picked), one early exit
    assert "66.7%" in out and "25.0%" in out and re.search(r"│\s+120\s+│", out) and "first 1 simulated minutes" in out
    # The paper's ablation tables: each run over its first 1 and 2 minutes; none over 3 (the runs end at 2.5).
    assert main(["report", *dirs, f"out={tmp_path / 'paper.png'}", "minutes=1,2,3"]) == 0
    out = capsys.readouterr().out
    for k in range(2):
        assert re.search(rf"│\s+1 │ run{k}\s+│.*│\s+120\.0 │\s+66\.7% │\s+25\.0% │", out)
        assert re.search(rf"│\s+2 │ run{k}\s+│.*│\s+90\.0 │\s+75\.0% │\s+42\.9% │", out)
    assert not re.search(r"│\s+3 │ run", out)
    assert cv2.imread(str(tmp_path / "cmp.png")) is not None


def test_run_cli_says_how_to_get_a_detector(tmp_path, capsys):
    from pickalo.cli.main import main

    bundle = tmp_path / "bundles" / "part_x"
    assert main(["run", f"bundle={bundle}", f"out={tmp_path / 'r'}"]) == 2
    assert "no bundle at" in capsys.readouterr().err
    assert main(["run", f"bundle={bundle}"]) == 2
    assert "out=DIR is required" in capsys.readouterr().err
