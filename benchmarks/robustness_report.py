"""Markdown tables for docs/robustness_benchmarks.md from the JSON of bench_monitor_load.py and
soak_flight.py (so the doc's numbers are the files' numbers, not retyped).

    python benchmarks/robustness_report.py --load runs/load_60s.json [--load runs/load_60s_tol025.json]
    python benchmarks/robustness_report.py --soak runs/soak_1h.json [--every 5] [--soak-summary docs/robustness_soak.json] [--fill docs/robustness_benchmarks.md]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, List

CONTROL_HZ = 30.0
PLACEHOLDER = "SOAK_RESULTS_PENDING"


def _f(v: Any, spec: str = ".1f") -> str:
    if v is None:
        return "-"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isinf(x):
        return "> 33 ms" if spec.endswith("ms") else "inf"
    if math.isnan(x):
        return "-"
    return format(x, spec.replace("ms", ""))


def load_tables(paths: List[Path]) -> str:
    out: List[str] = []
    for path in paths:
        r = json.loads(path.read_text())
        m = r["machine"]
        out.append(f"`{r['command']}` (commit {r['git_commit']}, "
                   f"{r['started_utc']}; load average {m['loadavg_start']} -> {m['loadavg_end']}; clock-spin probe: "
                   f"{100 * m['stalls']['windows_over_15ms']:.1f} % of 33 ms periods hold a gap > 15 ms)\n")
        if r.get("inproc"):
            out.append("| feed (in process, no DDS) | odom+imu pair p50 | p99 | the node's callbacks need |")
            out.append("|---|---|---|---|")
            for c in r["inproc"]:
                out.append(f"| {c['mode']} | {c['odom_imu_pair_ms_p50']:.3f} ms | {c['odom_imu_pair_ms_p99']:.2f} ms | "
                           f"{c['percent_of_one_core']:.1f} % of a core |")
            out.append("")
        out.append("| mode | msgs/s per topic | monitor CPU | on-grid latency p50 / p99 | no own score in 33 ms | "
                   "steps judged | on an off-grid state | scores wrong | missed / uncovered / off-grid / duplicates / "
                   "unpaired | RSS start / end / max (MiB) | verdict |")
        out.append("|" + "---|" * 11)
        for x in r["modes"]:
            d, lat = x["diagnostics"], x["latency_ms"]
            tol = "" if x.get("stamp_tolerance_override") is None else f" (tol {x['stamp_tolerance_override']:g})"
            out.append(
                f"| {x['mode']}{tol} | {x['rate_hz']:.0f} | {_f(x.get('cpu_percent_of_one_core'))} % | "
                f"{_f(lat['p50'], '.2fms')} / {_f(lat['p99'], '.2fms')} | {lat['missed']}/{lat['n']} | "
                f"{x['steps_judged']}/{x['steps_expected']} | {x['steps_judged_on_off_grid_state']} | "
                f"{x['wrong_scores']} (max {x['max_abs_score_error']:.3g}) | "
                f"{d.get('tracker.missed_steps')} / {d.get('tracker.uncovered_steps')} / {d.get('off_grid_stamps')} / "
                f"{d.get('tracker.duplicate_observations')} / {d.get('unpaired_dropped')} | "
                f"{x['rss_start_mib']:.1f} / {x['rss_end_mib']:.1f} / {max(x['rss_max_sampled_mib'], x['rss_peak_hwm_mib']):.1f} | "
                f"**{x['verdict']}** |")
        out.append("")
    return "\n".join(out)


def soak_tables(path: Path, every: int) -> str:
    r = json.loads(path.read_text())
    s = r["summary"]
    b = r["bridge_diagnostics"]
    d = r["monitor_diagnostics"]
    out = [f"`{r['command']}` (commit {r['git_commit']}, started {r['started_utc']}; load average "
           f"{r['machine']['loadavg_start']} at the start, {r['loadavg_end']} at the end)\n",
           f"- outcome: {r['outcome']}; reached {r['last_state_s']:.3f} sim s ({r['states_received']} states) in "
           f"{r.get('flight_wall_s', math.nan):.0f} wall s: **{r['steps_per_wall_s']:.1f} control steps per wall second** "
           f"({r['steps_per_wall_s'] / CONTROL_HZ:.2f} x real time)",
           f"- false stops: **{len(r['false_stops'])}**" + "".join(
               f"\n  - trip stamp {st.get('trip_time')} s (step {st.get('trip_step')}), smoothed score {_f(st.get('score'), '.3f')} "
               f"(raw {_f(st.get('raw_score'), '.3f')}): {st.get('reason')}" for st in r["false_stops"]),
           f"- bridge: emergency_stop {b.get('emergency_stop')} ({b.get('stop_reason') or 'no stop'}), "
           f"landed {b.get('landed')} (/sim/landed: {r['landed_at_state_s'] or 'never'}), command timeouts "
           f"{b.get('timeouts')}, prediction sync timeouts {b.get('prediction_sync_timeouts')}, collisions "
           f"{b.get('collisions')}",
           f"- monitor: {d.get('states')} states, {d.get('scores_published')} scores (received here "
           f"{r['scores_received']}), missed steps {d.get('tracker.missed_steps')}, uncovered "
           f"{d.get('tracker.uncovered_steps')}, late predictions {d.get('tracker.late_predictions')}, trips "
           f"{d.get('trips')}, resets {d.get('resets')}",
           "", "| process | RSS first sample (MiB) | end | max | growth (fit, MiB per sim-hour) | CPU in the flight (s) | % of one core |",
           "|---|---|---|---|---|---|---|"]
    for name, n in s["nodes"].items():
        out.append(f"| {name} | {_f(n['rss_first_mib'])} | {_f(n['rss_end_mib'])} | {_f(max(n['rss_max_mib'], n['peak_rss_mib']))} | "
                   f"{_f(n['rss_growth_mib_per_sim_hour'], '+.2f')} | {_f(n['cpu_s_flight'])} | "
                   f"{_f(n['cpu_percent_of_one_core_flight'])} |")
    out += ["", "| sim minute | odom -> /anomaly_score p50 | p99 | states scored | steps per wall s | max score | load (1 min) |",
            "|---|---|---|---|---|---|---|"]
    loads = {int(x["sim_s"] // 60): x["loadavg"][0] for x in r["samples"]}
    minutes = sorted(s["minutes"], key=lambda m: m["sim_minute"])  # (summaries written before the sort fix)
    for m in minutes:
        if m["sim_minute"] % every and m is not minutes[-1]:
            continue
        out.append(f"| {m['sim_minute']} | {_f(m['p50'], '.2f')} ms | {_f(m['p99'], '.2f')} ms | {m['n']} | "
                   f"{_f(m['steps_per_wall_s'])} | {_f(m['max_score'], '.3f')} | {_f(loads.get(m['sim_minute'] + 1), '.2f')} |")
    return "\n".join(out)


def main(argv: Any = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=Path, action="append", default=[])
    ap.add_argument("--soak", type=Path, default=None)
    ap.add_argument("--soak-summary", type=Path, default=None,
                    help="also write the soak JSON without the raw per-state latencies here (for docs/)")
    ap.add_argument("--fill", type=Path, default=None,
                    help="replace the line SOAK_RESULTS_PENDING in this Markdown file with the soak tables")
    ap.add_argument("--every", type=int, default=5, help="soak: one row every this many sim-minutes")
    args = ap.parse_args(argv)
    if args.load:
        print(load_tables(args.load))
    if args.soak:
        tables = soak_tables(args.soak, args.every)
        print(tables)
        if args.fill:
            text = args.fill.read_text(encoding="utf-8")
            if PLACEHOLDER not in text:
                print(f"{args.fill}: no line {PLACEHOLDER} to replace", file=sys.stderr)
                return 1
            args.fill.write_text(text.replace(PLACEHOLDER, tables), encoding="utf-8")
        if args.soak_summary:
            r = json.loads(args.soak.read_text())
            r.pop("latency_ms_by_minute", None)
            args.soak_summary.write_text(json.dumps(r, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
