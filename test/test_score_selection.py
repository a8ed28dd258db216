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
# The constructed score of every candidate (by its label) per fault type: +1 on fault-active steps
# (0 elsewhere, and 0 on nominal flights) gives AUROC 1 and a detection (the threshold is the nominal
# peak, 0); 0 gives AUROC 0.5 (all tie) and no detection; -1 gives AUROC 0 and no detection.
# Candidates not listed: -1 on both.
OURS = {"k=1 mean ema(0.3)": {"push": +1, "sensor": -1}, "k=2 mean ema(0.3)": {"push": 0, "sensor": 0},
        "k=4 mean ema(0.3)": {"push": +1, "sensor": 0}, "k=8 mean ema(0.3)": {"push": 0, "sensor": +1},
        "k=16 mean ema(0.3)": {"push": -1, "sensor": +1}, "k=1 max ema(0.3)": {"push": +1, "sensor": 0},
        "k=4 mean cusum(2)": {"push": +1, "sensor": +1}, "k=1 max cusum(4)": {"push": +1, "sensor": +1}}
LINEAR = {k: {"push": +1 if k == 16 else -1, "sensor": +1 if k == 16 else -1} for k in (1, 2, 4, 8, 16)}
AUROC_OF = {+1: 1.0, 0: 0.5, -1: 0.0}
DETECTED = {+1: 1.0, 0: 0.0, -1: 0.0}


def _two_type_suite(tmp_path, ckpt):
    path = tiny_suite(tmp_path, ckpt)
    doc = yaml.safe_load(path.read_text())
    doc["scenarios"].append({"name": "sensor", "fault": {"type": "sensor", "field": "linear_velocity",
                                                         "bias": [0.5, 0.0, 0.0], "duration": 1.0},
                             "start": 1.0, "episodes": 2, "seed_base": 420000, "episode_seconds": 3.0})
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_the_rule_picks_the_best_worst_case_candidate_on_constructed_scores(tmp_path, monkeypatch):
    """Flights and scores constructed so each candidate's AUROC and detections per fault type are
    known: two candidates detect every fault type ("k=4 mean cusum(2)" and the later "k=1 max
    cusum(4)", same delays), so the rule (highest worst-case detection rate; ties: mean rate, delay,
    then the earlier candidate) must pick the first, where a tie to the later one, the highest
    single AUROC, or the linear baseline's best would each pick another."""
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
        if ft is None:
            c = 0
        elif who == "ours":
            c = OURS.get(score_selection.candidate_label(config), {"push": -1, "sensor": -1})[ft]
        else:
            assert config.accumulate == "ema" and config.combine == "mean"
            c = LINEAR[k][ft]
        return None, np.where(active, float(c), 0.0)

    monkeypatch.setattr(score_selection, "run_flights", fake_run_flights)
    monkeypatch.setattr(score_selection, "replay_errors", fake_replay_errors)
    monkeypatch.setattr(score_selection, "score_error_trace", fake_score)
    res = score_selection.select(str(suite), nominal=2, episodes=2, workers=1)
    assert res["fault_types"] == ["push", "sensor"]
    labels = list(score_selection.candidate_configs(score_selection.load_monitor_params(
        str(score_selection.repo_path(score_selection.load_suite(str(suite)).settings.monitor_config))).tracker))
    # the EMA of the mean at 5 ages, then 9 statistics at 2 ages (none of them the first five)
    assert len(labels) == len(set(labels)) == 5 + len(score_selection.CANDIDATE_STATISTICS) * 2
    for label in labels:
        want = OURS.get(label, {"push": -1, "sensor": -1})
        assert res["auroc"][label] == {ft: AUROC_OF[c] for ft, c in want.items()}, label
        assert res["detected"][label] == {ft: DETECTED[c] for ft, c in want.items()}, label
        assert res["worst_case_ours"][label] == min(DETECTED[c] for c in want.values()), label
        assert res["threshold"][label] == 0.0  # the nominal flights' score is 0 throughout
    for k in score_selection.CANDIDATE_AGES:
        assert res["auroc"][f"linear k={k}"] == {ft: AUROC_OF[c] for ft, c in LINEAR[k].items()}, k
    # a detection is the 3rd step over the threshold (persistence 3): 2 steps after the onset
    assert res["median_delay_s"]["k=4 mean cusum(2)"] == pytest.approx(2 / 30.0)
    assert res["chosen"] == "k=4 mean cusum(2)"
    assert res["chosen_settings"] == {"max_prediction_age": 4, "combine": "mean", "accumulate": "cusum",
                                      "cusum_allowance": 2.0, "ema_alpha": res["chosen_settings"]["ema_alpha"]}


def test_selection_flies_and_scores_every_candidate(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    res = score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
    ages = score_selection.CANDIDATE_AGES
    ours = {label for label in res["auroc"] if not label.startswith("linear")}
    assert {f"linear k={k}" for k in ages} <= set(res["auroc"])
    assert {f"k={k} mean ema(0.3)" for k in ages} | {"k=1 max cusum(4)", "k=4 mean ema(0.03)"} <= ours
    assert res["fault_types"] == ["push"]
    # both classes are present (3 push-active steps after the warm-up, nominal steps): defined
    for name, row in res["auroc"].items():
        assert math.isfinite(row["push"]) and 0.0 <= row["push"] <= 1.0, name
    assert res["chosen"] in ours
    assert res["nominal_seeds"] == [200000, 200001] and res["fault_seed_offset"] == score_selection.DEV_SEED_OFFSET


def test_development_seeds_must_not_overlap_any_suite(tmp_path, monkeypatch):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    monkeypatch.setattr(score_selection, "DEV_SEED_OFFSET", 0)  # the suite's own test seeds
    with pytest.raises(ValueError, match="overlap evaluation seeds"):
        score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
