"""A benchmark run flown in parts and joined: a 20-hour suite that outlasts a working session.

    evaluate_detectors --long --jobs 0:300 --out docs/long_run/part_0000-0300.json --no-figures
    ...
    evaluate_detectors --long --merge docs/long_run/part_*.json --out docs/detection_results_long.json

A part flies a slice ``START:STOP`` of the suite's job list (``scenario_jobs``: the same list in every
run of the suite) and writes the usual result JSON, which is small (counts, delays, seeds), so each
part can be committed when it is done and the next part flown in another session, from a checkout of
the same commit. ``--merge`` checks that the parts are one run (the same clean commit, the same
inputs, byte for byte, and the suite file still the one they flew), that their slices tile the job
list, then joins them and judges the suite's targets on the whole.

What joins exactly: every count (flights, detections, false alarms and false stops, exposure hours,
terminations, attribution) adds up, and the seeds and times of each false alarm are kept. What a
part keeps whole: a faulted scenario must lie within one part (its delays, group rise medians and
figures come from there; the merge refuses a split one), and so must every scenario of a fault type
(its pooled row). A part keeps no per-step scores, so a fault type's AUROC is the one its part
computed: against the steps outside fault windows of that part's flights, which are the nominal
flights only where that part flew them too (``auroc_negatives`` in the merged info says which).
"""
from __future__ import annotations

import json
import reprlib
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from wm_monitor.common.provenance import DIRTY_SUFFIX, file_sha256, git_commit


class PartError(ValueError):
    """Parts that are not one run, or do not join into one."""


def parse_job_range(text: str) -> Tuple[int, int]:
    """``"START:STOP"`` -> (start, stop), 0 <= start < stop."""
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise PartError(f"--jobs wants START:STOP (two integers), got {text!r}") from None
    if not 0 <= a < b:
        raise PartError(f"--jobs {text}: need 0 <= START < STOP")
    return a, b


def job_groups(scenarios: Sequence[Any]) -> Dict[str, Optional[str]]:
    """Job key -> the group a part must hold whole: a faulted scenario's fault type (its twins' too),
    None for a nominal scenario (its flights may be shared between parts)."""
    out: Dict[str, Optional[str]] = {}
    for s in scenarios:
        out[s.name] = s.fault_type if s.fault is not None else None
        if s.twin:
            out[s.twin_key] = s.fault_type
    return out


def select_jobs(jobs: Sequence[Any], job_range: Optional[Tuple[int, int]],
                groups: Mapping[str, Optional[str]]) -> List[Any]:
    """The slice of a run's job list that a part flies (all of it without a range). Refused before
    anything flies: a slice that holds part of a fault type's flights (``groups``: :func:`job_groups`),
    which the merge could not join."""
    if job_range is None:
        return list(jobs)
    a, b = job_range
    if a >= len(jobs):
        raise PartError(f"--jobs {a}:{b}: the suite has {len(jobs)} jobs (0..{len(jobs) - 1})")
    spans: Dict[str, List[int]] = {}
    for i, j in enumerate(jobs):
        g = groups.get(j.key)
        if g is not None:
            spans.setdefault(g, []).append(i)
    for g, idx in spans.items():
        inside = sum(a <= i < b for i in idx)
        if 0 < inside < len(idx):
            raise PartError(f"--jobs {a}:{b} holds {inside} of the {len(idx)} flights of fault type {g!r} "
                            f"(jobs {idx[0]}..{idx[-1]}): a part holds a fault type whole; cut at one of "
                            + ", ".join(str(x) for x in _cuts(jobs, groups)) + " or among the nominal flights")
    return list(jobs[a:b])


def _cuts(jobs: Sequence[Any], groups: Mapping[str, Optional[str]]) -> List[int]:
    """Job indices where a part may start or stop (no fault type on both sides), nominal runs elided."""
    out = [0]
    for i in range(1, len(jobs) + 1):
        left = groups.get(jobs[i - 1].key)
        right = groups.get(jobs[i].key) if i < len(jobs) else None
        if left is None or left != right:
            if left is None and right is None and i < len(jobs):
                continue  # inside nominal flights: any index
            out.append(i)
    return out


# Identity of a run: what must be equal in every part (info fields, then the inputs' digests).
SAME_IN_EVERY_PART = ("git_commit", "suite_name", "model", "model_commit", "grace_s", "monitor_config",
                      "detector_calibration", "course_envelope", "inputs_sha256")
ROW_COUNTS = ("faulty_flights", "detected", "false_alarms", "nominal_hours")


def _identity(doc: Mapping[str, Any]) -> Dict[str, Any]:
    """What makes a part's run that run: SAME_IN_EVERY_PART of its info, and the thresholds it scored."""
    return {**{k: doc["info"].get(k) for k in SAME_IN_EVERY_PART}, "thresholds": doc.get("thresholds")}


def _check_one_run(parts: Sequence[Tuple[str, Mapping[str, Any]]], suite_path: Path) -> Tuple[int, List[str]]:
    """Refuse parts that are not slices of one clean run of ``suite_path``; returns (jobs, notes)."""
    for name, doc in parts:
        info = doc.get("info", {})
        if "jobs" not in info:
            raise PartError(f"{name} is a whole run, not a part (no info.jobs): nothing to merge")
        if not info.get("clean_tree") or str(info.get("git_commit", "")).endswith(DIRTY_SUFFIX):
            raise PartError(f"{name} was flown on a tree with uncommitted changes ({info.get('git_commit')})")
    first_name, first = parts[0][0], parts[0][1]["info"]
    want = _identity(parts[0][1])
    for name, doc in parts[1:]:
        for key, got in _identity(doc).items():
            if got != want[key]:
                raise PartError(f"{name} and {first_name} are not one run: {key} "
                                f"{reprlib.repr(got)} != {reprlib.repr(want[key])}")
    if file_sha256(suite_path) != first["inputs_sha256"].get("suite"):
        raise PartError(f"{suite_path} is not the suite file the parts flew (sha256 differs): merge at the "
                        f"parts' commit {first['git_commit']}")
    total = {doc["info"]["jobs"]["total"] for _, doc in parts}
    if len(total) != 1:
        raise PartError(f"parts of job lists of different lengths: {sorted(total)}")
    n = total.pop()
    spans = sorted((doc["info"]["jobs"]["start"], doc["info"]["jobs"]["stop"], name) for name, doc in parts)
    at = 0
    for a, b, name in spans:
        if a != at:
            raise PartError(f"jobs {at}:{a} are in no part" if a > at else f"{name} overlaps jobs {a}:{at}")
        at = b
    if at != n:
        raise PartError(f"jobs {at}:{n} are in no part")
    return n, [f"{a}:{b} {name}" for a, b, name in spans]


def _flown_in(parts: Sequence[Tuple[str, Mapping[str, Any]]], scenario: str) -> List[int]:
    return [i for i, (_, doc) in enumerate(parts) if doc["info"]["scenario_flights"].get(scenario, 0) > 0]


def _sum_rows(rows: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """A nominal scenario's row from its parts' rows: counts add, seeds and times are kept in order."""
    out = json.loads(json.dumps(rows[0]))
    out["terminated"] = sum(r["terminated"] for r in rows)
    out["terminated_flights"] = sorted((f for r in rows for f in r["terminated_flights"]), key=lambda f: f["index"])
    for det in out["detectors"]:
        vs = [r["detectors"][det] for r in rows]
        d = out["detectors"][det]
        for k in ROW_COUNTS:
            d[k] = sum(v[k] for v in vs)
        d["detection_rate"] = d["detected"] / d["faulty_flights"] if d["faulty_flights"] else None
        d["false_alarms_per_hour"] = d["false_alarms"] / d["nominal_hours"] if d["nominal_hours"] > 0 else None
        d["false_alarm_seeds"] = [s for v in vs for s in v["false_alarm_seeds"]]
        d["false_alarm_times_s"] = [t for v in vs for t in v["false_alarm_times_s"]]
        if any(v.get("delay_median_s") is not None for v in vs):
            raise PartError("a nominal scenario with detections: its delays cannot be joined")
    return out


def _sum_overall(parts: Sequence[Tuple[str, Mapping[str, Any]]]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for det in parts[0][1]["metrics"]["overall"]:
        vs = [doc["metrics"]["overall"][det] for _, doc in parts]
        row = {k: sum(v[k] for v in vs) for k in ("false_alarms", "nominal_exposure_hours", "nominal_flights",
                                                   "nominal_flight_hours", "false_stops_in_nominal_flights")}
        hours = row["nominal_exposure_hours"]
        row["false_alarms_per_hour"] = row["false_alarms"] / hours if hours > 0 else None
        out[det] = row
    return out


def merge_parts(parts: Sequence[Tuple[str, Mapping[str, Any]]], suite: Any, command: str) -> Dict[str, Any]:
    """One result (metrics, targets judged, info, thresholds) from the parts of a run of ``suite``.

    ``parts``: (name, result JSON) each. Raises PartError naming what keeps them from joining."""
    from wm_monitor.evaluation.detection_benchmark import check_targets

    if not parts:
        raise PartError("no parts to merge")
    jobs, spans = _check_one_run(parts, Path(suite.path))
    metrics: Dict[str, Any] = {"scenarios": {}, "fault_types": {}, "overall": _sum_overall(parts), "roc": {},
                               "delays": {det: {} for det in parts[0][1]["metrics"]["delays"]}}
    for sc in suite.scenarios:
        where = _flown_in(parts, sc.name)
        flown = sum(doc["info"]["scenario_flights"].get(sc.name, 0) for _, doc in parts)
        if flown != sc.episodes:
            raise PartError(f"scenario {sc.name!r}: {flown} flights in the parts, the suite has {sc.episodes}")
        if sc.fault is None:
            metrics["scenarios"][sc.name] = _sum_rows([parts[i][1]["metrics"]["scenarios"][sc.name] for i in where])
            continue
        if len(where) != 1:
            raise PartError(f"faulted scenario {sc.name!r} is split over parts "
                            f"{', '.join(parts[i][0] for i in where)}: cut parts at scenario boundaries")
        doc = parts[where[0]][1]["metrics"]
        metrics["scenarios"][sc.name] = doc["scenarios"][sc.name]
        for det, per in doc["delays"].items():
            if sc.name in per:
                metrics["delays"][det][sc.name] = per[sc.name]
    negatives: Dict[str, str] = {}
    for ft in suite.fault_types:
        names = [s.name for s in suite.faulty if s.fault_type == ft]
        holders = sorted({i for n in names for i in _flown_in(parts, n)})
        if len(holders) != 1:
            raise PartError(f"fault type {ft!r} is flown in {len(holders)} parts: its scenarios must share one part")
        name, doc = parts[holders[0]]
        metrics["fault_types"][ft] = doc["metrics"]["fault_types"][ft]
        metrics["roc"][ft] = doc["metrics"]["roc"].get(ft, {})
        nominal = sum(doc["info"]["scenario_flights"].get(s.name, 0) for s in suite.nominal)
        negatives[ft] = f"{name}: its faulted flights' steps outside fault windows and {nominal} nominal flights"
    targets = check_targets(metrics, suite)
    first = parts[0][1]["info"]
    info = {k: first[k] for k in SAME_IN_EVERY_PART if k in first}
    merged_at = git_commit()  # the code that joined them (the parts' own commit is git_commit)
    info.update({
        "clean_tree": not merged_at.endswith(DIRTY_SUFFIX), "merge_git_commit": merged_at, "suite": first["suite"],
        "command": command, "workers": first["workers"],
        "flights": sum(doc["info"]["flights"] for _, doc in parts),
        "flight_hours": sum(doc["info"]["flight_hours"] for _, doc in parts),
        "nominal_flight_hours": sum(doc["info"]["nominal_flight_hours"] for _, doc in parts),
        # the parts' own wall times, added: each flew alone on its machine
        "wall_s": sum(doc["info"]["wall_s"] for _, doc in parts), "after_trip": first["after_trip"],
        "parts": spans, "jobs": {"total": jobs, "merged": True}, "auroc_negatives": negatives,
        "scenario_flights": {s.name: s.episodes for s in suite.scenarios}})
    return {"metrics": metrics, "targets": targets, "info": info, "thresholds": parts[0][1]["thresholds"]}


def load_parts(paths: Sequence[str]) -> List[Tuple[str, Dict[str, Any]]]:
    """Part result files, read (a missing or non-JSON file: PartError naming it)."""
    out = []
    for p in paths:
        try:
            doc = json.loads(Path(p).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise PartError(f"part {p}: {exc}") from None
        missing = [k for k in ("info", "metrics", "thresholds") if not isinstance(doc, dict) or k not in doc]
        if missing:
            raise PartError(f"part {p} is not an evaluate_detectors result (no {', '.join(missing)})")
        out.append((str(p), doc))
    return out


__all__ = ["PartError", "load_parts", "merge_parts", "parse_job_range", "select_jobs"]
