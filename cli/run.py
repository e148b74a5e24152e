"""`pickalo run [cell=sim] [bundle=...] [minutes=M] [parts=N] [buffer=on|off] [depth=raw|sgbm] [masked=on|off] [recheck=on|off]
[segmenter=maskrcnn|oracle] [poses=estimator|oracle] out=DIR`.

Runs the pick loop (recipes/run.yaml) with a live status line, then writes DIR/run.jsonl,
DIR/summary.json, DIR/run.yaml (the resolved recipe) and DIR/report.png.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

from omegaconf import OmegaConf
from rich.console import Console
from rich.table import Table

from pickalo.runtime.config import compose
from pickalo.runtime.errors import InputError
from pickalo.runtime.files import read_json, write_json
from pickalo.runtime.pick.build import build
from pickalo.runtime.pick.loop import LoopConfig, PickLoop
from pickalo.runtime.pick.report import violin_figure
from pickalo.runtime.pick.runlog import RUNLOG, SUMMARY, RunLog

SWITCHES = ("buffer", "masked", "recheck")


def _switch(arg: str) -> str:
    """buffer=on / masked=off as the recipe's booleans."""
    key, _, value = arg.partition("=")
    if key in SWITCHES and value in ("on", "off"):
        return f"{key}={'true' if value == 'on' else 'false'}"
    return arg


def _line(s: dict) -> str:
    pct = lambda v: "  -  " if v is None else f"{100 * v:5.1f}%"  # noqa: E731
    return (f"sim {s['t'] / 60:5.1f} min | wall {s['wall'] / 60:5.1f} min | picks {s['picks']:4d}/{s['attempts']:<4d} "
            f"SR {pct(s['sr'])} | EER {pct(s['eer'])} | MPPH {s['mpph']:6.0f} | last: {s['last']}")


def stop_on_signals() -> None:
    """SIGTERM (a service manager, `kill`) stops a run as Ctrl-C does: robot stopped, log and summary
    complete; so does SIGINT where a shell started the run in the background with SIGINT ignored."""

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt)


def main(args: list[str]) -> int:
    stop_on_signals()
    console = Console(highlight=False, width=max(Console().width, 170))
    cfg = compose("run", [_switch(a) for a in args])
    if not cfg.out:
        raise InputError("out=DIR is required: the run directory for run.jsonl, summary.json and report.png")
    out = Path(cfg.out)
    if (out / RUNLOG).exists():
        raise InputError(f"{out / RUNLOG} already holds a run; choose another out= directory or delete it")
    loop_cfg = LoopConfig.from_recipe(cfg)
    t = time.perf_counter()
    console.print(f"[bold]pickalo run[/] cell={cfg.cell.name} bundle={cfg.bundle} segmenter={cfg.segmenter} poses={cfg.poses} depth={cfg.depth} "
                  f"buffer={'on' if cfg.buffer else 'off'} masked={'on' if cfg.masked else 'off'} "
                  f"recheck={'on' if cfg.recheck else 'off'} minutes={cfg.minutes} -> {out}/")
    with console.status("building the cell (a full simulated bin settles in a minute or two) ..."):
        run = build(cfg)
    try:
        info = {"bundle": run.bundle.name, "segmenter": cfg.segmenter, "poses": cfg.poses, "depth": cfg.depth, "buffer": bool(cfg.buffer),
                "compute_clock": cfg.compute_clock,
                "cell": cfg.cell.name}
        if run.sim is not None:
            w = run.sim.world
            info["sim"] = {"parts": len(w.parts), "seed": w.seed}
        console.print(f"cell ready in {time.perf_counter() - t:.0f} s: {info.get('sim', {}).get('parts', '?')} parts in the bin, "
                      f"{len(run.views)} viewpoints")
        out.mkdir(parents=True, exist_ok=True)
        (out / "run.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
        with RunLog(out) as log, console.status("starting ...") as status:
            loop = PickLoop(run.camera, run.robot, run.gripper, run.views, run.worker(), log, loop_cfg,
                            status=lambda s: status.update(_line(s)), info=info, truth=run.truth,
                            landed=run.landed)
            summary = loop.run()
        if run.sim is not None:  # ground truth, for the reader only: how many parts really left the bin
            w = run.sim.world
            summary["sim_truth"] = {"parts_at_start": info["sim"]["parts"], "left_the_bin": len(w.removed), "in_the_bin": len(w.parts)}
            write_json(out / SUMMARY, summary)
    finally:
        run.close()
    violin_figure([out], out / "report.png", float(cfg.window_minutes), title=f"{out.name}: {cfg.window_minutes}-minute windows")
    print_summary(console, read_json(out / SUMMARY), out)
    stopped = summary["stopped"]
    return 130 if stopped.startswith("interrupted") else 1 if stopped.startswith("worker failure") else 0


def print_summary(console: Console, s: dict, out: Path) -> None:
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    num = lambda v, f=".1f": "-" if v is None else format(v, f)  # noqa: E731
    t = Table(title=f"{out}: {s['stopped']}")
    for col in ("MPPH", "SR", "EER", "picks", "attempts", "early exits", "collisions", "sim min", "wall min",
                "planning p50 ms", "planning p95 ms", "planning CPU p50/p95 ms", "robot waited s"):
        t.add_column(col, justify="right")
    t.add_row(num(s["mpph"], ".0f"), pct(s["sr"]), pct(s["eer"]), str(s["picks"]), str(s["attempts"]), str(s["early_exits"]),
              str(s["collisions"]), num(s["sim_minutes"]), num(s["wall_minutes"]), num(s["planning_ms_p50"]),
              num(s["planning_ms_p95"]), f"{num(s['planning_cpu_ms_p50'])}/{num(s['planning_cpu_ms_p95'])}",
              num(s["robot_wait_s"]))
    console.print(t)
    if s.get("outcomes"):
        console.print("outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items())))
    if s.get("early_exit_blockers"):
        console.print("early exits, every candidate blocked: by " + ", ".join(
            f"{k} {v:.0%}" for k, v in s["early_exit_blockers"].items()) + " of those sampled")
    if s.get("sim_truth"):
        g = s["sim_truth"]
        console.print(f"simulator (ground truth): {g['left_the_bin']} of {g['parts_at_start']} parts left the bin, {g['in_the_bin']} remain")
    for outcome, e in (s.get("truth") or {}).items():
        console.print(f"  {outcome}: {e['n']} attempts, target pose error median {e['te_mm_p50']:.1f} mm / {e['re_deg_p50']:.1f} deg "
                      f"(90%: {e['te_mm_p90']:.1f} mm) against the simulator; {e.get('left_bin', 0)} of their parts left the bin, "
                      f"{e.get('on_tray', 0)} onto the tray" + (f"; {e['other_to_tray']} brought another part to the tray"
                                                                if e.get("other_to_tray") else ""))
    console.print(f"{out}/: {RUNLOG}, {SUMMARY}, run.yaml, report.png   (pickalo report {out} ... compares runs)")
