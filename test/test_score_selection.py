"""score_selection: development flights on seeds no suite scores, the candidates scored as the monitor
scores them, and the stated rule applied."""
import math

import numpy as np
import pytest
import yaml

from headless_helpers import hovering_checkpoint, tiny_suite
from wm_monitor.evaluation import score_selection
from wm_monitor.task.observation import default_layout

STEPS, FAULT = 90, slice(40, 50)  # 3-s constructed flights at 30 Hz, the fault over steps 40..49
# The constructed score of every candidate k (its config's max_prediction_age = k % 16) per fault
# type: +1 on fault-active steps (0 elsewhere) gives AUROC 1, 0 gives 0.5 (all tie), -1 gives 0.
OURS = {1: {"push": +1, "sensor": -1}, 2: {"push": 0, "sensor": 0}, 4: {"push": +1, "sensor": 0},
        8: {"push": 0, "sensor": +1}, 16: {"push": -1, "sensor": +1}}
LINEAR = {k: {"push": +1 if k == 16 else -1, "sensor": +1 if k == 16 else -1} for k in OURS}
AUROC_OF = {+1: 1.0, 0: 0.5, -1: 0.0}


def _two_type_suite(tmp_path, ckpt):
    path = tiny_suite(tmp_path, ckpt)
    doc = yaml.safe_load(path.read_text())
    doc["scenarios"].append({"name": "sensor", "fault": {"type": "sensor", "field": "linear_velocity",
                                                         "bias": [0.5, 0.0, 0.0], "duration": 1.0},
                             "start": 1.0, "episodes": 2, "seed_base": 420000, "episode_seconds": 3.0})
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_the_rule_picks_the_best_worst_case_k_on_constructed_scores(tmp_path, monkeypatch):
    """Flights and scores constructed so each candidate's AUROC per fault type is known: the worst
    cases are k=1: 0, k=2: 0.5, k=4: 0.5, k=8: 0.5, k=16: 0, so the rule (highest worst case, ties:
    the smaller k) must pick 2, where the highest mean (k=4, 8), the highest single AUROC (k=1), a
    tie to the larger k (8) or the linear baseline's best (k=16) would each pick another."""
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    suite = _two_type_suite(tmp_path, ckpt)
    rng = np.random.default_rng(0)
    dim = default_layout().size
    owner = {}  # id(error trace) -> (predictor, fault type or None, fault_active)
    flight_of = {}  # a flight's observations (bytes) -> (fault type or None, fault_active)

    def fake_run_flights(setup, jobs, reduce, workers, progress=None, ray_address=None):
        flights = []
        for job in jobs:
            active = np.zeros(STEPS, bool)
            if job.faults:
                active[FAULT] = True
            ft = job.faults[0]["type"] if job.faults else None
            f = {"key": job.key, "seed": job.seed, "time": np.arange(STEPS) / 30.0,
                 "obs": rng.normal(size=(STEPS, dim)).astype(np.float32),
                 "actions": rng.uniform(-1, 1, (STEPS, 4)).astype(np.float32),
                 "abs_errors": rng.uniform(0.5, 1.5, (STEPS, 16, 12)), "fault_active": active}
            f["actions"][-1] = np.nan
            owner[id(f["abs_errors"])] = ("ours", ft, active)
            flight_of[f["obs"].tobytes()] = (ft, active)
            flights.append(f)
        return flights

    def fake_replay_errors(detector, obs, actions, rewards=None):  # the linear baseline's errors
        errors = rng.uniform(0.5, 1.5, (STEPS, 16, 12))
        owner[id(errors)] = ("linear", *flight_of[obs.astype(np.float32).tobytes()])
        return errors, np.zeros(STEPS)

    def fake_score(errors, normaliser, config, steps=None):
        who, ft, active = owner[id(errors)]
        k = config.max_prediction_age or 16  # k = 16 is age 16 % horizon = 0: every prediction
        c = 0 if ft is None else (OURS if who == "ours" else LINEAR)[k][ft]
        return None, np.where(active, float(c), 0.0)

    monkeypatch.setattr(score_selection, "run_flights", fake_run_flights)
    monkeypatch.setattr(score_selection, "replay_errors", fake_replay_errors)
    monkeypatch.setattr(score_selection, "score_error_trace", fake_score)
    res = score_selection.select(str(suite), nominal=2, episodes=2, workers=1)
    assert res["fault_types"] == ["push", "sensor"]
    for k in score_selection.CANDIDATE_AGES:
        assert res["auroc"][f"k={k}"] == {ft: AUROC_OF[c] for ft, c in OURS[k].items()}, k
        assert res["auroc"][f"linear k={k}"] == {ft: AUROC_OF[c] for ft, c in LINEAR[k].items()}, k
    assert res["worst_case_ours"] == {"k=1": 0.0, "k=2": 0.5, "k=4": 0.5, "k=8": 0.5, "k=16": 0.0}
    assert res["chosen_max_prediction_age"] == 2


def test_selection_flies_and_scores_every_candidate(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    res = score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
    ages = score_selection.CANDIDATE_AGES
    assert set(res["auroc"]) == {f"k={k}" for k in ages} | {f"linear k={k}" for k in ages}
    assert res["fault_types"] == ["push"]
    # both classes are present (3 push-active steps after the warm-up, nominal steps): defined
    for name, row in res["auroc"].items():
        assert math.isfinite(row["push"]) and 0.0 <= row["push"] <= 1.0, name
    assert res["chosen_max_prediction_age"] in ages
    assert res["nominal_seeds"] == [200000, 200001] and res["fault_seed_offset"] == score_selection.DEV_SEED_OFFSET


def test_development_seeds_must_not_overlap_any_suite(tmp_path, monkeypatch):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    monkeypatch.setattr(score_selection, "DEV_SEED_OFFSET", 0)  # the suite's own test seeds
    with pytest.raises(ValueError, match="overlap evaluation seeds"):
        score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
