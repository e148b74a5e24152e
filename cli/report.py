"""`pickalo report RUNDIR... [out=report.png] [window=5] [minutes=M[,M...]]`: compare pick runs.

Draws the paper's per-window violin plots (MPPH, SR, EER) across the runs into one PNG and
prints each run's summary side by side (e.g. the ablations: buffer off, raw depth, masked off),
with, for simulated runs, how many parts really left the bin. `minutes=M` tables each run's
first M simulated minutes only, so runs of different lengths compare like for like; several
(`minutes=5,10,30`) give the paper's ablation tables: MPPH, SR and EER of each run over its
first M minutes, for each M it reached.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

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
        raise InputError("usage: pickalo report RUNDIR [RUNDIR ...] [out=report.png] [window=5] [minutes=M[,M...]]")
    try:
        window = float(opts.get("window", 5))
        marks = [float(v) for v in opts["minutes"].split(",")] if "minutes" in opts else []
    except ValueError as e:
        raise InputError(f"window= and minutes= are minutes, numbers (minutes=5,10,30: several); got {opts}") from e
    out = Path(opts.get("out", "report.png"))
    console = Console(highlight=False, width=max(Console().width, 170))
    if len(marks) > 1:
        console.print(paper_table(runs, marks, window))
    else:
        console.print(summary_table(runs, marks[0] if marks else None, window))
    violin_figure(runs, out, window)
    console.print(f"per-window plots: {out}")
    return 0


def _onoff(v: Any) -> str:
    return "-" if v is None else ("on" if v else "off")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def _num(v: float | None, f: str = ".1f") -> str:
    return "-" if v is None else format(v, f)


def paper_table(runs: list[Path], marks: list[float], window: float) -> Table:
    """The paper's ablation tables: each run's MPPH, SR and EER over its first M minutes, for each M it reached."""
    t = Table(title=f"{len(runs)} run(s) over their first {', '.join(f'{m:g}' for m in marks)} simulated minutes")
    for col in ("minutes", "run", "depth", "buffer", "masked", "MPPH", "SR", "EER", "picks", "attempts", "collisions"):
        t.add_column(col, justify="left" if col == "run" else "right")
    logs = [(r, read_runlog(r)) for r in runs]
    for m in marks:
        for r, full in logs:
            if not any(x["t"] >= m * 60.0 for x in full):
                continue  # the run ended before M minutes: its figures would be of a shorter run
            start = next((x for x in full if x["kind"] == "start"), {})
            s = summary(first(full, m), 0.0, window * 60.0)
            t.add_row(f"{m:g}", r.name, str(start.get("depth", "-")), _onoff(start.get("buffer")), _onoff(start.get("masked")),
                      _num(s["mpph"], ".1f"), _pct(s["sr"]), _pct(s["eer"]), str(s["picks"]), str(s["attempts"]),
                      str(s["collisions"]))
        t.add_section()
    return t


def summary_table(runs: list[Path], upto: float | None, window: float) -> Table:
    """Each run's summary, whole or over its first `upto` minutes, with what only its summary.json has."""
    t = Table(title=f"{len(runs)} run(s)" + (f", their first {upto:g} simulated minutes" if upto else ""))
    for col in ("run", "segmenter", "depth", "buffer", "masked", "MPPH", "SR", "EER", "picks", "attempts", "delivered",
                "collisions", "sim min", "wall min", "plan p50 ms", "plan p95 ms", "plan CPU p50/p95", "stopped"):
        t.add_column(col, justify="left" if col in ("run", "stopped") else "right")
    for r in runs:
        full = read_runlog(r)
        records = first(full, upto)
        start = next((x for x in records if x["kind"] == "start"), {})
        s = summary(records, 0.0, window * 60.0)
        cut = upto is not None and any(x["t"] > upto * 60.0 for x in full)
        saved = {} if cut else _saved(r)  # whole-run figures do not describe a cut run
        delivered = (saved.get("sim_truth") or {}).get("left_the_bin")
        t.add_row(r.name, str(start.get("segmenter", "-")), str(start.get("depth", "-")), _onoff(start.get("buffer")),
                  _onoff(start.get("masked")), _num(s["mpph"], ".0f"), _pct(s["sr"]), _pct(s["eer"]), str(s["picks"]),
                  str(s["attempts"]), "-" if delivered is None else str(delivered), str(s["collisions"]),
                  _num(s["sim_minutes"]), _num(saved.get("wall_minutes")), _num(s["planning_ms_p50"]),
                  _num(s["planning_ms_p95"]), f"{_num(s['planning_cpu_ms_p50'])}/{_num(s['planning_cpu_ms_p95'])}", s["stopped"])
    return t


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
