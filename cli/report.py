"""`pickalo report RUNDIR... [out=report.png] [window=5] [minutes=M]`: compare pick runs.

Draws the paper's per-window violin plots (MPPH, SR, EER) across the runs into one PNG and
prints each run's summary side by side (e.g. the ablations: buffer off, raw depth, masked off),
with, for simulated runs, how many parts really left the bin. `minutes=M` tables each run's
first M simulated minutes only, so runs of different lengths compare like for like.
"""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.table import Table

from pickalo.runtime.errors import InputError
from pickalo.runtime.pick.report import violin_figure
from pickalo.runtime.files import read_json
from pickalo.runtime.pick.runlog import SUMMARY, read_runlog, summary


def main(args: list[str]) -> int:
    runs, opts = [], {}
    for a in args:
        key, sep, value = a.partition("=")
        if sep and key in ("out", "window", "minutes"):
            opts[key] = value
        else:
            runs.append(Path(a))
    if not runs:
        raise InputError("usage: pickalo report RUNDIR [RUNDIR ...] [out=report.png] [window=5] [minutes=M]")
    try:
        window = float(opts.get("window", 5))
        upto = float(opts["minutes"]) if "minutes" in opts else None
    except ValueError as e:
        raise InputError(f"window= and minutes= are minutes, numbers; got {opts}") from e
    out = Path(opts.get("out", "report.png"))
    console = Console(highlight=False, width=max(Console().width, 170))
    t = Table(title=f"{len(runs)} run(s)" + (f", their first {upto:g} simulated minutes" if upto else ""))
    for col in ("run", "segmenter", "depth", "buffer", "masked", "MPPH", "SR", "EER", "picks", "attempts", "delivered",
                "collisions", "sim min", "wall min", "plan p50 ms", "plan p95 ms", "plan CPU p50/p95", "stopped"):
        t.add_column(col, justify="left" if col in ("run", "stopped") else "right")
    pct = lambda v: "-" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    num = lambda v, f=".1f": "-" if v is None else format(v, f)  # noqa: E731
    for r in runs:
        full = read_runlog(r)
        records = first(full, upto)
        start = next((x for x in records if x["kind"] == "start"), {})
        s = summary(records, 0.0, window * 60.0)
        onoff = lambda v: "-" if v is None else ("on" if v else "off")  # noqa: E731
        cut = upto is not None and any(x["t"] > upto * 60.0 for x in full)
        saved = {} if cut else _saved(r)  # whole-run figures do not describe a cut run
        delivered = (saved.get("sim_truth") or {}).get("left_the_bin")
        t.add_row(r.name, str(start.get("segmenter", "-")), str(start.get("depth", "-")), onoff(start.get("buffer")),
                  onoff(start.get("masked")), num(s["mpph"], ".0f"), pct(s["sr"]), pct(s["eer"]), str(s["picks"]),
                  str(s["attempts"]), "-" if delivered is None else str(delivered), str(s["collisions"]),
                  num(s["sim_minutes"]), num(saved.get("wall_minutes")), num(s["planning_ms_p50"]),
                  num(s["planning_ms_p95"]), f"{num(s['planning_cpu_ms_p50'])}/{num(s['planning_cpu_ms_p95'])}", s["stopped"])
    console.print(t)
    violin_figure(runs, out, window)
    console.print(f"per-window plots: {out}")
    return 0


def first(records: list[dict], minutes: float | None) -> list[dict]:
    """A run's records up to `minutes` of the cell clock, ending there (all of them: None)."""
    if minutes is None:
        return records
    cut = minutes * 60.0
    kept = [r for r in records if r["t"] <= cut and r["kind"] != "end"]
    ends = [r for r in records if r["kind"] == "end" and r["t"] <= cut]
    past = any(r["t"] > cut for r in records)
    return kept + (ends[-1:] or [{"kind": "end", "t": cut if past else max((r["t"] for r in kept), default=0.0),
                                   "reason": f"first {minutes:g} simulated minutes" if past else "no end record (killed, or still running)"}])


def _saved(run: Path) -> dict:
    """What only the run's summary.json has (wall minutes; in simulation, the parts that really left
    the bin, which a part dropped on the way to the tray does not); {} without one (a killed run)."""
    p = (run if run.is_dir() else run.parent) / SUMMARY
    return read_json(p) if p.is_file() else {}
