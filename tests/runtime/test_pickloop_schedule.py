"""The pick loop's scheduling on a scripted cell: masked time on the cell clock, failures,
faults, Ctrl-C and a killed process (tests/runtime/scripted_cell.py)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pickalo.runtime.pick.loop import PickLoop
from pickalo.runtime.pick.runlog import RunLog, read_runlog
from pickalo.runtime.pick.worker import Worker

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import scripted_cell as sc  # noqa: E402


def run(tmp_path, masked, cost, script=(), minutes=1.0, fail_on=None, early=(), robot_kw=None, camera_fail=(),
        unreachable=(), stale=(), again=(), recheck_cost=0.0, carry=False, unvalidated=(), **cfg):
    clock, timer = sc.Clock(), sc.FakeTimer()
    robot, gripper, camera = sc.Robot(clock, **(robot_kw or {})), sc.Gripper(clock, list(script)), sc.Camera(set(camera_fail))
    step = sc.Step(timer, cost, fail_on, set(early), set(unvalidated), set(unreachable), set(stale), set(again), recheck_cost, carry)
    log = RunLog(tmp_path / "run")
    loop = PickLoop(camera, robot, gripper, sc.Views(), Worker(step, timer), log, sc.config(masked, minutes, **cfg))
    summary = loop.run()
    log.close()
    return summary, read_runlog(tmp_path / "run"), robot, step


def attempts(records):
    return [r for r in records if r["kind"] == "attempt"]


def test_masked_time_takes_compute_off_the_critical_path(tmp_path):
    """Compute (1 s a job) shorter than a pick: with masked time only the very first job is waited
    for and each attempt takes exactly its motions and gripper actions; without, every job is waited for."""
    cost = 1.0
    s_on, rec_on, robot_on, _ = run(tmp_path / "on", True, cost)
    s_off, rec_off, robot_off, step_off = run(tmp_path / "off", False, cost)
    assert robot_on.waits == pytest.approx([cost])  # the pipeline's first fill
    assert robot_off.waits == pytest.approx([cost] * step_off.frames)
    for rs, masked in ((rec_on, True), (rec_off, False)):
        att = attempts(rs)
        assert len(att) >= 5 and all(r["outcome"] == "picked" for r in att)
        for prev, r in zip(att, att[1:]):
            gap = r["t_start"] - prev["t"]  # between two picks: acquisition (0 s here) and any wait
            assert gap == pytest.approx(0.0 if masked else cost, abs=1e-9)
            assert r["wait_s"] == pytest.approx(0.0 if masked else cost, abs=1e-9)
            # The fingers open to the plan's width during the (longer) move to the pre-grasp.
            to_pre = r["phases"]["to_pregrasp"]
            assert to_pre[1] - to_pre[0] > sc.OPEN_S and r["phases"]["open"][1] == r["phases"]["open"][0]
            assert r["t"] - r["t_start"] == pytest.approx(r["motion_s"] + sc.CLOSE_S + sc.OPEN_S, abs=1e-9)
    # Same motions, less waiting: more picks in the same simulated minute.
    assert s_on["picks"] > s_off["picks"]
    assert s_on["robot_wait_s"] == pytest.approx(cost)


def test_a_release_on_the_move_takes_the_fingers_off_the_critical_path(tmp_path):
    """The arm leaves for the next viewpoint as the fingers open: an attempt takes its motions and the close only."""
    _, rec, _, _ = run(tmp_path, True, 1.0, release_on_the_move=True)
    att = attempts(rec)
    assert len(att) >= 5 and all(r["outcome"] == "picked" for r in att)
    for r in att:
        release, to_view = r["phases"]["release"], r["phases"]["to_view"]
        assert release[0] == release[1] == to_view[0]
        assert r["t"] - r["t_start"] == pytest.approx(r["motion_s"] + sc.CLOSE_S, abs=1e-9)


def test_compute_longer_than_a_pick_is_waited_for_only_beyond_the_motion(tmp_path):
    cost = 6.0
    _, rec, robot, _ = run(tmp_path, True, cost, minutes=1.5)
    att = attempts(rec)
    assert len(att) >= 4
    for prev, r in zip(att, att[1:]):
        # The job for r was submitted when prev started (the frame taken at the end of the release
        # before it) and cost 6 s; prev's execution covered (prev.t - prev.t_start) of it.
        assert r["wait_s"] == pytest.approx(cost - (prev["t"] - prev["t_start"]), abs=1e-9)
        assert r["t_start"] - prev["t"] == pytest.approx(r["wait_s"], abs=1e-9)


@pytest.mark.parametrize("recheck", [True, False])
def test_empty_and_slipping_grasps_retract_and_the_overlapped_plan_is_rechecked_or_discarded(tmp_path, recheck):
    """After a failed grasp the robot is back where the overlapped plan starts: with `recheck` that plan is checked
    against the frame taken there and runs without waiting; without, the job is discarded and a fresh frame waited for."""
    s, rec, robot, step = run(tmp_path, True, 1.0, script=["held", "empty", "held", "slip", "held"], recheck=recheck)
    att = attempts(rec)
    assert [r["outcome"] for r in att[:5]] == ["picked", "empty", "picked", "slip", "picked"]
    assert "nothing between them" in att[1]["reason"] and "during the lift" in att[3]["reason"]
    assert "to_place" not in att[1]["phases"] and "to_place" not in att[3]["phases"]  # retracted, not carried
    failed_tracks = {att[1]["track"], att[3]["track"]}
    told = {t for j in step.jobs for t, why in j.outcomes if why == "grasp_failed"}
    assert failed_tracks <= told  # the pose buffer heard of the failures
    if recheck:  # the overlapped job's plan (track: its seq), after one recheck job; only the first fill waited for
        assert att[2]["track"] == att[1]["track"] + 2 and att[4]["track"] == att[3]["track"] + 2
        assert robot.waits == pytest.approx([1.0])
    else:  # the overlapped job (seq track + 1) discarded, a fresh one's compute waited for
        assert att[2]["track"] == att[1]["track"] + 2 and att[2]["wait_s"] == pytest.approx(1.0)
        assert robot.waits == pytest.approx([1.0] * 3)
    assert s["sr"] == pytest.approx(sum(r["outcome"] == "picked" for r in att) / len(att))


def test_in_the_transport_a_part_that_turns_in_the_pads_is_carried_and_a_lost_one_is_a_slip(tmp_path):
    """The transport has only the position check: fingers that snap closer and stall on the part again (it turned)
    deliver it, fingers that shut lost it; both log their speed."""
    s, rec, robot, step = run(tmp_path, True, 1.0, script=["turns", "falls", "held"])
    att = attempts(rec)
    lift, transport = att[0]["phases"]["lift"], att[0]["phases"]["to_place"]
    assert lift[1] - att[0]["phases"]["close"][1] < sc.TRANSPORT_EVENT_S < transport[1] - att[0]["phases"]["close"][1]
    assert [r["outcome"] for r in att[:3]] == ["picked", "slip", "picked"]
    assert att[0]["finger_speed_max"] > 0.04 and att[0]["width_closed"] == pytest.approx(sc.WIDTH)
    assert "closed to 0.00 mm during the transport" in att[1]["reason"]
    assert "release" in att[1]["phases"] and "to_view" in att[1]["phases"]  # carried to the end: the tray, then on


def test_a_carry_is_judged_over_the_tray_a_part_that_turned_in_its_lift_arrives_and_a_lost_one_is_a_slip(tmp_path):
    """A lift blended into the transport ends over the tray, where only the position check can still change anything:
    fingers that snapped 6 mm closer in the lift and stalled on the part again (it turned: fast, a slip to the
    velocity check) deliver it; fingers that shut in the lift lost it."""
    s, rec, robot, step = run(tmp_path, True, 1.0, script=["jolts", "drops", "held"], carry=True)
    att = attempts(rec)
    ph = att[0]["phases"]
    assert ph["lift"][1] == ph["to_place"][0] and ph["lift"][1] - ph["close"][1] > sc.LIFT_EVENT_S  # one motion
    assert [r["outcome"] for r in att[:3]] == ["picked", "slip", "picked"]
    assert att[0]["finger_speed_max"] > 0.04 and att[0]["width_placed"] == pytest.approx(sc.WIDTH - 0.006)
    assert "closed to 0.00 mm during the carry" in att[1]["reason"] and att[1]["width_placed"] == 0.0
    assert "release" in att[1]["phases"] and "to_view" in att[1]["phases"]  # at the tray already, then on
    assert s["sr"] == pytest.approx((len(att) - 1) / len(att))


@pytest.mark.parametrize("masked", [False, True])
def test_early_exit_moves_on_and_counts(tmp_path, masked):
    s, rec, _, step = run(tmp_path, masked, 0.5, early={2, 3})
    ee = [r for r in rec if r["kind"] == "early_exit"]
    assert len(ee) == 2 and ee[0]["viewpoint"] != ee[1]["viewpoint"]
    assert s["early_exits"] == 2 and s["eer"] == pytest.approx(2 / (2 + s["attempts"]))


def test_a_view_whose_parts_none_validated_is_followed_by_a_second_look_from_its_aim(tmp_path):
    """The first frame's poses are new (a part is a target once two views estimated it): the robot looks again from the
    same aim, not the next aim's view the job planned its move to. Twice in a row: the next aim's, as after any."""
    _, rec, _, step = run(tmp_path / "once", False, 0.5, unvalidated={1})
    ee, frames = [r for r in rec if r["kind"] == "early_exit"], [j for j in step.jobs if j.frame is not None]
    assert len(ee) == 1 and ee[0]["reason"] == "no validated pose"
    assert frames[1].view.index != frames[0].view.index and frames[1].view.index % 2 == frames[0].view.index % 2
    assert frames[0].next_view.index % 2 != frames[0].view.index % 2  # where it would have gone
    _, rec, _, step = run(tmp_path / "twice", False, 0.5, unvalidated={1, 2})
    frames = [j for j in step.jobs if j.frame is not None]
    assert frames[1].view.index % 2 == frames[0].view.index % 2 and frames[2].view.index == frames[1].next_view.index


def test_worker_failure_stops_the_robot_at_rest_and_is_logged(tmp_path):
    # Jobs: 1 the move to the first viewpoint, 2 the first frame, 3 the overlapped one (raises).
    s, rec, robot, _ = run(tmp_path, True, 1.0, fail_on=3)
    fault = [r for r in rec if r["kind"] == "fault"]
    assert len(fault) == 1 and fault[0]["fault"] == "worker" and "singular matrix" in fault[0]["reason"]
    assert "Traceback" in fault[0]["reason"]
    assert rec[-1]["kind"] == "end" and "worker failure" in rec[-1]["reason"]
    # The pick under way when the job failed was finished (it did not depend on it); nothing after.
    assert len(attempts(rec)) == 1 and len(robot.executed) == 1 + 5
    assert s["stopped"].startswith("worker failure")


def test_collision_fault_stop_or_continue(tmp_path):
    # Motion 2 is the first pick's approach (0: to the first viewpoint, 1: to the pre-grasp).
    s, rec, robot, _ = run(tmp_path / "stop", True, 1.0, robot_kw={"collide_on": {2}})
    f = [r for r in rec if r["kind"] == "fault"]
    assert f[0]["fault"] == "collision" and "link4-bin" in f[0]["reason"] and f[0]["action"] == "stop"
    assert attempts(rec)[-1]["outcome"] == "collision" and s["collisions"] == 1 and len(robot.executed) == 3
    s, rec, _, _ = run(tmp_path / "go", True, 1.0, robot_kw={"collide_on": {2}},
                       on_fault={"collision": "continue", "planning_timeout": "continue", "camera": "continue"})
    assert s["collisions"] == 1 and s["picks"] >= 5 and rec[-1]["reason"].startswith("time")


def test_a_protective_stop_is_backed_out_of_in_a_few_tries_or_stops_the_run(tmp_path):
    """Motion 2 (the first approach) halts halfway; the fingers stay pressed for `stuck` more motions.
    Within recover_tries the arm backs out to where the approach began and picking goes on; beyond, the run stops."""
    go = {"collision": "continue", "planning_timeout": "continue", "camera": "continue"}
    s, rec, robot, step = run(tmp_path / "out", True, 1.0, robot_kw={"halt_on": {2}, "stuck": 2}, on_fault=go)
    first = attempts(rec)[0]
    # The scene hears of it once, with the next frame: where the arm stood (the scripted stop: at the pre-grasp) and the
    # grasp it was heading for, so that what stopped the fingers stays in their way.
    told = [(j.seq, b) for j in step.jobs for b in j.stops]
    assert len(told) == 1 and step.jobs[[j.seq for j in step.jobs].index(told[0][0])].frame is not None
    b = told[0][1]
    np.testing.assert_allclose(b.q, sc.PRE)
    np.testing.assert_array_equal(b.T_world_tcp, np.eye(4))
    assert b.opening == pytest.approx(sc.WIDTH + 0.004) and b.t == pytest.approx(robot.executed[2][0] + robot.executed[2][1])
    assert first["outcome"] == "collision" and "stopped the arm during approach" in first["reason"]
    stop = next(r for r in rec if r["kind"] == "fault")  # what pushed, and how the fingers stood
    assert [(p["link"], p["other"], p["force"]) for p in stop["pushed"]] == [("finger_left", "part:7", 180.0)]
    assert stop["collisions"] == [] and stop["width"] > 0
    assert [d for _, d, _ in robot.executed[3:5]] == [0.05, 0.05]  # two tries stopped at once, the third came out
    assert s["picks"] >= 5 and rec[-1]["reason"].startswith("time") and s["faults"] == {"collision": 1}
    s, rec, robot, _ = run(tmp_path / "stuck", True, 1.0, robot_kw={"halt_on": {2}, "stuck": 3}, on_fault=go)
    assert rec[-1]["reason"] == "the arm could not back out of a collision in 3 tries"
    assert [r["outcome"] for r in attempts(rec)] == ["collision"]  # the attempt is in the log all the same
    assert len(robot.executed) == 6 and s["picks"] == 0


def test_camera_fault_is_logged_and_the_next_viewpoint_used(tmp_path):
    s, rec, _, _ = run(tmp_path, True, 1.0, camera_fail={3})
    f = [r for r in rec if r["kind"] == "fault"]
    assert [x["fault"] for x in f] == ["camera"] and "frame timeout" in f[0]["reason"] and f[0]["action"] == "continue"
    assert s["picks"] >= 5 and s["faults"] == {"camera": 1}


def test_ctrl_c_leaves_the_robot_stopped_and_the_log_complete(tmp_path):
    s, rec, robot, _ = run(tmp_path, True, 1.0, robot_kw={"interrupt_on": 9})
    kinds = [r["kind"] for r in rec]
    assert kinds[0] == "start" and kinds[-3:] == ["aborted", "fault", "end"]
    assert rec[-2]["fault"] == "interrupted" and "Ctrl-C" in rec[-1]["reason"]
    assert len(robot.executed) == 9  # no motion after the interrupt
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["attempts"] == s["attempts"] == kinds.count("attempt") >= 1


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_sigterm_and_a_background_sigint_stop_the_run_like_ctrl_c(tmp_path, sig):
    """`kill` (or Ctrl-C reaching a run its shell started with SIGINT ignored) ends it cleanly: summary written."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(HERE)!r})
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a non-interactive shell starts a background job
        import scripted_cell as sc
        from pickalo.cli.run import stop_on_signals
        from pickalo.runtime.pick.loop import PickLoop
        from pickalo.runtime.pick.runlog import RunLog
        from pickalo.runtime.pick.worker import Worker
        stop_on_signals()
        class Robot(sc.Robot):
            def execute(self, w, speed=1.0):
                if len(self.executed) == 9:
                    os.kill(os.getpid(), signal.{sig})
                return super().execute(w, speed)
        clock, timer = sc.Clock(), sc.FakeTimer()
        PickLoop(sc.Camera(), Robot(clock), sc.Gripper(clock, []), sc.Views(), Worker(sc.Step(timer, 1.0), timer),
                 RunLog({str(tmp_path / 'run')!r}), sc.config(True, 5.0)).run()
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    rec = read_runlog(tmp_path / "run")
    assert [r["kind"] for r in rec][-2:] == ["fault", "end"] and rec[-2]["reason"] == sig
    assert rec[-1]["reason"].startswith(f"interrupted ({sig})")
    assert (tmp_path / "run" / "summary.json").is_file()


def test_a_killed_run_keeps_every_record_written(tmp_path):
    """SIGKILL in the middle of a motion: every record written before it is on disk and readable."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(HERE)!r})
        import scripted_cell as sc
        from pickalo.runtime.pick.loop import PickLoop
        from pickalo.runtime.pick.runlog import RunLog
        from pickalo.runtime.pick.worker import Worker
        class Robot(sc.Robot):
            def execute(self, w, speed=1.0):
                if len(self.executed) == 14:
                    os.kill(os.getpid(), signal.SIGKILL)
                return super().execute(w, speed)
        clock, timer = sc.Clock(), sc.FakeTimer()
        PickLoop(sc.Camera(), Robot(clock), sc.Gripper(clock, []), sc.Views(), Worker(sc.Step(timer, 1.0), timer),
                 RunLog({str(tmp_path / 'run')!r}), sc.config(True, 5.0)).run()
    """)
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr
    rec = read_runlog(tmp_path / "run")
    assert [r["kind"] for r in rec][:4] == ["start", "attempt", "recheck", "attempt"]
    assert not (tmp_path / "run" / "summary.json").exists()
    # 14 motions = the first move + 5 per pick: two whole picks and the third under way.
    assert len(attempts(rec)) == 2


def test_runlog_refuses_an_existing_run_and_skips_a_torn_last_line(tmp_path):
    log = RunLog(tmp_path)
    log.write({"kind": "start", "t": 0.0})
    log.write({"kind": "attempt", "t": 3.0, "outcome": "picked", "x": np.float32(0.5), "q": np.zeros(2)})
    log.close()
    with open(tmp_path / "run.jsonl", "a") as f:
        f.write('{"kind": "attempt", "t": 6.0, "outc')  # the kill came mid-write
    rec = read_runlog(tmp_path)
    assert [r["kind"] for r in rec] == ["start", "attempt"] and rec[1]["x"] == 0.5 and rec[1]["q"] == [0.0, 0.0]
    from pickalo.runtime.errors import InputError
    with pytest.raises(InputError, match="already holds a run"):
        RunLog(tmp_path)


def test_a_plan_for_a_neighbour_of_the_picked_part_is_made_again(tmp_path):
    """Every scripted target's centroid sits at the same place (their poses' origins lie 1 m apart: the
    loop measures from the centroid, as the worker does): each overlapped plan is dropped after the pick
    (it may have been pushed) and made again from a fresh frame, so every job is waited for."""
    cost = 1.0
    s, rec, robot, step = run(tmp_path, True, cost, disturb_radius=0.05)
    replans = [r for r in rec if r["kind"] == "replan"]
    assert len(replans) >= 3 and "from the part just picked" in replans[0]["reason"]
    assert all(not r["overlapped"] for r in attempts(rec))  # every pick planned from a frame taken after the last one
    assert sum(robot.waits) == pytest.approx(cost * len(attempts(rec)), abs=1e-9)


def test_an_overlapped_plan_is_rechecked_against_the_frame_after_the_pick_and_replaced_if_refuted(tmp_path):
    """Masked time: each plan made from a frame taken before the pick that ran meanwhile is checked (0.1 s, waited
    for: it is on the critical path) against the frame taken after that pick, and only then executed. The second
    recheck refutes its plan and plans again in that frame: the new pick runs at once. The fourth finds nothing
    feasible there: its plan is dropped unexecuted and made again from a fresh frame (waited for, 1 s)."""
    cost, check = 1.0, 0.1
    s, rec, robot, step = run(tmp_path, True, cost, again={2}, stale={4}, recheck_cost=check)
    att, checks = attempts(rec), [r for r in rec if r["kind"] == "recheck"]
    assert len(checks) == step.rechecks >= 6 and all(r["wait_s"] == pytest.approx(check) for r in checks)
    assert [r["outcome"] for r in checks[:5]] == ["held", "planned again", "held", "refuted", "held"]
    assert checks[1]["stale"] == "stage1: gripper in collision" and checks[0]["stale"] is None
    assert s["rechecks"] == {"held": len(checks) - 2, "planned again": 1, "refuted": 1}
    assert s["recheck_ms_p50"] == s["recheck_ms_p95"] == pytest.approx(check * 1e3)

    def after(r):  # the attempt that follows a record
        return next(a for a in att if a["t_start"] >= r["t"])

    # Planned again: the new plan (track: the recheck job's seq) runs with nothing more to wait for.
    replaced = after(checks[1])
    assert replaced["track"] != checks[1]["track"] and replaced["wait_s"] == 0.0 and replaced["t_start"] == checks[1]["t"]
    # Refuted: the dropped plan's track is never attempted; the next attempt waits for a fresh frame's plan.
    fresh = after(checks[3])
    assert checks[3]["track"] not in {a["track"] for a in att}
    assert not fresh["overlapped"] and fresh["wait_s"] == pytest.approx(cost)
    held = [after(r) for r in checks if r["outcome"] == "held"]
    assert all(a["overlapped"] and a["track"] == r["track"] for a, r in zip(held, (r for r in checks if r["outcome"] == "held")))
    assert sum(robot.waits) == pytest.approx(sum(r.get("wait_s", 0.0) for r in rec)) == pytest.approx(s["robot_wait_s"])
    # Without the recheck nothing is checked.
    _, rec_off, _, step_off = run(tmp_path / "off", True, cost, stale={2}, recheck_cost=check, recheck=False)
    assert step_off.rechecks == 0 and not [r for r in rec_off if r["kind"] == "recheck"]


@pytest.mark.parametrize("bad", ["faults.recover_speed=0", "faults.recover_speed=1.5", "faults.recover_tries=0"])
def test_out_of_range_recovery_settings_are_refused(bad):
    from pickalo.runtime.config import compose
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.pick.loop import LoopConfig

    assert LoopConfig.from_recipe(compose("run")).recover_tries == 3
    with pytest.raises(ConfigError, match="recover_speed"):
        LoopConfig.from_recipe(compose("run", [bad]))


@pytest.mark.parametrize("bad", ["recheck=maybe", "masked=2"])
def test_a_switch_that_is_not_true_or_false_is_refused(bad):
    from pickalo.runtime.config import compose
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.pick.loop import LoopConfig

    assert LoopConfig.from_recipe(compose("run", ["recheck=false"])).recheck is False
    with pytest.raises(ConfigError, match=bad.split("=")[0] + " is true or false"):
        LoopConfig.from_recipe(compose("run", [bad]))


@pytest.mark.parametrize("bad", ["segmenter=truth", "poses=exact"])
def test_an_unknown_segmenter_or_pose_source_is_refused_before_the_cell_is_built(bad):
    from pickalo.runtime.config import compose
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.pick.build import build

    key, value = bad.split("=")
    with pytest.raises(ConfigError, match=f"{key}='{value}': one of"):
        build(compose("run", [bad]))


@pytest.mark.parametrize("bad", ["0", "1.5"])
def test_an_oracle_overlap_outside_0_1_is_refused_before_the_cell_is_built(bad):
    from pickalo.runtime.config import compose
    from pickalo.runtime.errors import ConfigError
    from pickalo.runtime.pick.build import build

    with pytest.raises(ConfigError, match=r"oracle_min_overlap=.*in \(0, 1\]"):
        build(compose("run", [f"oracle_min_overlap={bad}"]))


def test_an_unreachable_viewpoint_is_skipped_and_none_reachable_stops_the_run(tmp_path):
    s, rec, _, _ = run(tmp_path / "one", True, 1.0, unreachable={0})  # the first viewpoint handed out
    skipped = [r for r in rec if r["kind"] == "unreachable"]
    assert len(skipped) == 1 and skipped[0]["viewpoint"] == 0
    assert s["picks"] >= 3 and s["stopped"].startswith("time")
    s, rec, _, _ = run(tmp_path / "none", True, 1.0, unreachable=set(range(len(sc.VIEWS))))
    assert [r["viewpoint"] for r in rec if r["kind"] == "unreachable"] == list(range(len(sc.VIEWS)))
    assert s["attempts"] == 0 and "no collision-free motion to any of the 5 viewpoints" in s["stopped"]


def test_early_exits_in_a_row_end_the_run_and_a_pick_between_resets_the_count(tmp_path):
    """max_early_exits_in_row is 5 (scripted_cell.config): frames 2-5 and 7-10 come up empty, frame 6 plans a
    pick between them, so no five are in a row; frames 2-6 are five in a row: nothing pickable is left."""
    s, rec, _, _ = run(tmp_path / "apart", False, 0.5, early={2, 3, 4, 5, 7, 8, 9, 10})
    assert s["early_exits"] == 8 and rec[-1]["reason"].startswith("time")
    s, rec, _, _ = run(tmp_path / "row", False, 0.5, early={2, 3, 4, 5, 6})
    assert s["early_exits"] == 5 and rec[-1]["reason"] == "5 early exits in a row: nothing pickable is left in the bin"
