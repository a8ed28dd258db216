"""A run's finished flights on disk, so that a long run stopped part way goes on where it stopped.

``run_flights(..., store=FlightStore(...))`` saves each flight's reduced result the moment it comes
back and, started again on the same folder, flies only the flights the folder lacks. A 20-hour suite
on a 2-core machine outlasts a working session; a machine shut down mid-run loses at most the
flights in flight.

The folder holds ``manifest.json`` (what the run is: the caller's fingerprint, the reduce function
and every job) and one pickle per finished flight. A folder is only resumed by the same run: a
different fingerprint (code commit, suite, model, calibration) or job list is refused with the
fields that differ, so flights of two runs are never mixed into one result. Pickle is safe here for
the same reason: the store reads only what this code wrote for this run on this machine.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pickle
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

MANIFEST = "manifest.json"
FLIGHTS = "flights"
SUFFIX = ".pkl"
FORMAT = 1  # manifest layout; a store of another layout is refused


def _flight_file(root: Path, k: int) -> Path:
    return root / FLIGHTS / f"{k:06d}{SUFFIX}"


def _job_row(job: Any) -> Dict[str, Any]:
    # JSON-compatible and order-stable: a resumed run compares these rows with the stored ones
    return json.loads(json.dumps(dataclasses.asdict(job), sort_keys=True, default=list))


class FlightStore:
    """Finished flights of one run in ``root`` (created if missing).

    ``fingerprint``: what makes the run this run (str -> str; the caller's inputs, e.g. the git
    commit and file digests). ``jobs`` and ``reduce_name`` complete it. Opening a folder that holds
    another run raises ValueError naming what differs. ``resume_refused``: why this run may start a
    store but not resume one (e.g. a tree with uncommitted changes: its code cannot be told from the
    code that flew the stored flights); opening a folder with a manifest then raises ValueError.
    """

    def __init__(self, root: Path, fingerprint: Mapping[str, str], jobs: Sequence[Any], reduce_name: str,
                 resume_refused: Optional[str] = None) -> None:
        self.root = Path(root)
        self.jobs = list(jobs)
        manifest = {"format": FORMAT, "fingerprint": dict(sorted(fingerprint.items())), "reduce": reduce_name,
                    "jobs": [_job_row(j) for j in self.jobs]}
        path = self.root / MANIFEST
        (self.root / FLIGHTS).mkdir(parents=True, exist_ok=True)
        if path.exists():
            if resume_refused:
                raise ValueError(f"flight store {self.root} holds a started run, and {resume_refused}")
            try:
                stored = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise ValueError(f"flight store {self.root}: {MANIFEST} is not JSON ({exc})") from None
            differs = self._differences(stored, manifest)
            if differs:
                raise ValueError(f"flight store {self.root} holds another run ({'; '.join(differs)}): "
                                 "give a new folder, or delete this one to fly again")
        else:
            self._write_atomic(path, (json.dumps(manifest, indent=1) + "\n").encode("utf-8"))

    @staticmethod
    def _differences(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> List[str]:
        out: List[str] = []
        if stored.get("format") != wanted["format"]:
            return [f"format {stored.get('format')!r}, this code writes {wanted['format']!r}"]
        fs, fw = stored.get("fingerprint", {}), wanted["fingerprint"]
        for k in sorted(set(fs) | set(fw)):
            if fs.get(k) != fw.get(k):
                out.append(f"{k}: stored {fs.get(k)!r}, this run {fw.get(k)!r}")
        if stored.get("reduce") != wanted["reduce"]:
            out.append(f"reduce: stored {stored.get('reduce')!r}, this run {wanted['reduce']!r}")
        sj, wj = stored.get("jobs", []), wanted["jobs"]
        if sj != wj:
            first = next((i for i, (a, b) in enumerate(zip(sj, wj)) if a != b), min(len(sj), len(wj)))
            out.append(f"jobs: {len(sj)} stored, {len(wj)} in this run, first difference at job {first}")
        return out

    @staticmethod
    def _write_atomic(path: Path, data: bytes) -> None:
        # write then rename: a file in the store is whole or absent, whenever the machine stops
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)

    def _flight_path(self, k: int) -> Path:
        return _flight_file(self.root, k)

    def save(self, k: int, result: Any) -> None:
        """Keep job ``k``'s reduced result."""
        if not 0 <= k < len(self.jobs):
            raise IndexError(f"job index {k} outside 0..{len(self.jobs) - 1}")
        self._write_atomic(self._flight_path(k), pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))

    def finished(self) -> List[int]:
        """Indices of the jobs the store holds (nothing is read)."""
        return [k for k in range(len(self.jobs)) if self._flight_path(k).exists()]

    def load(self) -> Dict[int, Any]:
        """The finished flights: job index -> reduced result."""
        out: Dict[int, Any] = {}
        for k in self.finished():
            with open(self._flight_path(k), "rb") as fh:
                out[k] = pickle.load(fh)
        return out


def read_store(root: Path) -> Tuple[Dict[str, Any], Dict[int, Any]]:
    """A store's manifest and finished flights (job index -> reduced result), read only: for looking
    at a finished run's flights afterwards. ValueError when ``root`` is not a store of this layout."""
    root = Path(root)
    try:
        manifest = json.loads((root / MANIFEST).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{root}: no readable {MANIFEST} ({exc.strerror}): not a --checkpoint-dir folder") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{root}: {MANIFEST} is not JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{root}: {MANIFEST} format {manifest.get('format') if isinstance(manifest, dict) else None!r}, "
                         f"this code reads {FORMAT!r}")
    flights: Dict[int, Any] = {}
    for k in range(len(manifest.get("jobs", []))):
        path = _flight_file(root, k)
        if path.exists():
            with open(path, "rb") as fh:
                flights[k] = pickle.load(fh)
    return manifest, flights


def open_run_store(folder: Optional[Path], jobs: Sequence[Any], reduce_name: str,
                   inputs: Mapping[str, "str | os.PathLike[str]"]) -> Optional[FlightStore]:
    """The store of a command's run in ``folder`` (None: no store), fingerprinted by the code's git
    commit and the sha256 of each input file (name -> path). A tree with uncommitted changes may start
    a store but not resume one: its code cannot be told from the code that flew the stored flights."""
    if folder is None:
        return None
    from wm_monitor.common import provenance

    commit = provenance.git_commit()
    fingerprint = {"git_commit": commit, **{k: provenance.file_sha256(p) for k, p in inputs.items()}}
    dirty = commit.endswith(provenance.DIRTY_SUFFIX)
    return FlightStore(folder, fingerprint, jobs, reduce_name,
                       resume_refused="the tree has uncommitted changes (commit them, or give a new folder)"
                       if dirty else None)


def resumed_count(store: Optional[FlightStore]) -> Tuple[int, str]:
    """How many of the run's flights ``store`` already holds, and the clause a command's start-up line
    adds for it (empty without a store)."""
    if store is None:
        return 0, ""
    done = len(store.finished())
    return done, f", {done} already flown in {store.root}"


def add_checkpoint_argument(ap: Any) -> None:
    """``--checkpoint-dir DIR`` of the commands that fly many flights."""
    ap.add_argument("--checkpoint-dir", type=Path, metavar="DIR",
                    help="keep each finished flight in DIR; the same command again (same commit and inputs) "
                         "flies only the flights DIR lacks, so a run stopped part way goes on; "
                         "DIR of another run is refused")


__all__ = ["FlightStore", "add_checkpoint_argument", "open_run_store", "read_store", "resumed_count"]
