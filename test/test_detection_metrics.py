"""Detection metrics on hand-made traces with known delays, false alarms and AUROC."""
import math

import numpy as np
import pytest

from wm_monitor.evaluation.detection_metrics import (FlightTrace, alarm_onsets, auroc, auroc_from_traces, delay_stats,
                                          WeightedAuroc, evaluate_flight, group_errors, group_rise,
                                          paired_bootstrap_auroc, summarise)

DT = 0.1


def flight(steps, fault=None, alarms=(), score=None, alarm_runs=None):
    """fault=(start, end_exclusive) step range; alarms: steps where a one-step alarm sits."""
    t = np.arange(steps) * DT
    active = np.zeros(steps, bool)
    if fault:
        active[fault[0]:fault[1]] = True
    alarm = np.zeros(steps, bool)
    for k in alarms:
        alarm[k] = True
    for a, b in alarm_runs or ():
        alarm[a:b] = True
    return FlightTrace(t, np.zeros(steps) if score is None else score, alarm, active)


def test_known_delay_and_detection():
    tr = flight(100, fault=(40, 60), alarm_runs=[(43, 100)])  # latched alarm 3 steps after onset
    r = evaluate_flight(tr, grace_s=0.5)
    assert r.detected and r.delay_s == pytest.approx(0.3)
    assert r.false_alarms == 0 and r.onset_time == pytest.approx(4.0)
    assert r.nominal_hours == pytest.approx(40 * DT / 3600)


def test_alarm_in_grace_window_counts_and_after_it_is_false():
    assert evaluate_flight(flight(100, fault=(40, 50), alarms=[54]), grace_s=0.5).detected   # t=5.4 <= 4.9+0.5
    late = evaluate_flight(flight(100, fault=(40, 50), alarms=[56]), grace_s=0.5)
    assert not late.detected and late.false_alarms == 1 and late.false_alarms_before_onset == 0
    assert late.false_alarm_times == (pytest.approx(5.6),)


def test_alarm_raised_before_onset_is_a_false_alarm_not_a_detection():
    r = evaluate_flight(flight(100, fault=(40, 60), alarm_runs=[(20, 100)]), grace_s=0.5)
    assert not r.detected and r.false_alarms == 1 and r.false_alarms_before_onset == 1


def test_false_alarm_rate_per_flight_hour():
    nominal = [flight(36000, alarms=[100, 5000]), flight(36000)]  # 2 x 1 h at 10 Hz, 2 false alarms
    faulty = flight(1000, fault=(500, 600), alarms=[10, 520])     # 1 false alarm in 50 s before onset
    s = summarise(nominal + [faulty], grace_s=1.0)
    assert s.false_alarms == 3
    assert s.nominal_hours == pytest.approx(2.0 + 50.0 / 3600)
    assert s.false_alarms_per_hour == pytest.approx(3 / (2.0 + 50.0 / 3600))
    assert (s.faulty_flights, s.detected, s.detection_rate) == (1, 1, 1.0)
    assert s.delays.median_s == pytest.approx(2.0)


def test_alarm_onsets_edges():
    assert alarm_onsets(np.array([1, 1, 0, 1, 0, 0, 1], bool)).tolist() == [0, 3, 6]


def test_auroc_known_values_with_ties():
    assert auroc([0.0, 1.0], [2.0, 3.0]) == 1.0
    assert auroc([2.0, 3.0], [0.0, 1.0]) == 0.0
    # pairs (pos > neg): 1 vs [1, 2]: tie, lose -> 0.5 ; 2 vs [1, 2]: win, tie -> 1.5 ; 3: 2 -> total 4 / 6
    assert auroc([1.0, 2.0], [1.0, 2.0, 3.0]) == pytest.approx(4.0 / 6.0)
    assert auroc([5.0] * 4, [5.0] * 3) == 0.5
    assert math.isnan(auroc([], [1.0]))
    assert math.isnan(auroc([1.0, np.nan], [np.nan]))     # NaNs dropped, then a class is empty


def test_auroc_matches_pairwise_definition_on_random_ties():
    rng = np.random.default_rng(0)
    neg = rng.integers(0, 6, 200).astype(float)
    pos = rng.integers(2, 9, 150).astype(float)
    diff = pos[:, None] - neg[None, :]
    expected = ((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size
    assert auroc(neg, pos) == pytest.approx(expected)


def test_auroc_from_traces_excludes_grace_steps():
    score = np.zeros(30)
    score[10:20] = 1.0   # fault steps
    score[20:24] = 5.0   # recovery steps in the grace window: would lower AUROC if counted as negatives
    tr = flight(30, fault=(10, 20), score=score)
    assert auroc_from_traces([tr], grace_s=0.45) == 1.0
    assert auroc_from_traces([tr], grace_s=0.0) < 1.0


def test_delay_stats_median_p90():
    d = delay_stats([0.1, 0.2, 0.3, 0.4, 1.0])
    assert (d.count, d.median_s) == (5, pytest.approx(0.3))
    assert d.p90_s == pytest.approx(0.76)  # linear interpolation between 0.4 and 1.0
    assert math.isnan(delay_stats([]).median_s)


def test_group_rise_attributes_the_fault():
    T = 100
    per_var = np.ones((T, 4))
    per_var[60:, 2:] = 5.0  # variables of group "rates" rise 5x during the fault
    per_var[60:, 0] = 1.5
    active = np.zeros(T, bool)
    active[60:] = True
    g = group_errors(per_var, {"pos": [0, 1], "rates": [2, 3]})
    rise = group_rise(g, active)
    assert [r.group for r in rise] == ["rates", "pos"]
    assert rise[0].ratio == pytest.approx(5.0) and rise[1].ratio == pytest.approx(1.25)
    with pytest.raises(ValueError, match="no active step"):
        group_rise(g, np.zeros(T, bool))
    with pytest.raises(ValueError, match="out of range"):
        group_errors(per_var, {"bad": [4]})


def test_trace_validation_names_the_field():
    with pytest.raises(ValueError, match="alarm has 3 steps"):
        FlightTrace(np.arange(4.0), np.zeros(4), np.zeros(3, bool), np.zeros(4, bool))
    with pytest.raises(ValueError, match="strictly increasing"):
        FlightTrace(np.array([0.0, 0.0]), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))


def test_auroc_mid_ranks_match_a_pairwise_count_with_ties():
    rng = np.random.default_rng(0)
    neg = rng.integers(0, 5, 300).astype(float)   # many ties
    pos = rng.integers(2, 8, 200).astype(float)
    pairs = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    assert auroc(neg, pos) == pytest.approx(pairs, abs=1e-12)


def _flights(rng, shift, n_fault=12, n_nom=6):
    """(neg, pos) per flight: faulty flights carry positives shifted by ``shift``."""
    out = [(rng.normal(size=50), shift + rng.normal(size=20)) for _ in range(n_fault)]
    return out + [(rng.normal(size=100), np.empty(0)) for _ in range(n_nom)]


def test_paired_bootstrap_separates_a_better_detector_and_not_an_identical_one():
    rng = np.random.default_rng(1)
    ours = _flights(rng, 2.0)
    same = [(n.copy(), p.copy()) for n, p in ours]
    worse = [(n, p - 1.5) for n, p in ours]  # the same flights, positives less separated
    ci = paired_bootstrap_auroc({"ours": ours, "same": same, "worse": worse}, "ours", resamples=100)
    assert ci["same"] == (0.0, 0.0)
    assert ci["worse"][0] > 0.0  # ours is better on every resample of these flights
    lucky = _flights(np.random.default_rng(2), 2.0)  # other noise, same separation: not separable
    both = paired_bootstrap_auroc({"ours": ours, "other": lucky}, "ours", resamples=200)
    assert both["other"][0] < 0.0 < both["other"][1]
    with pytest.raises(ValueError, match="same flights"):
        paired_bootstrap_auroc({"ours": ours, "short": ours[:-1]}, "ours")


def test_weighted_auroc_equals_auroc_on_the_repeated_pool():
    rng = np.random.default_rng(3)
    flights = _flights(rng, 1.0, n_fault=5, n_nom=4)
    flights[0] = (np.round(flights[0][0]), np.round(flights[0][1]))  # ties across flights
    flights[1] = (np.append(flights[1][0], np.nan), flights[1][1])   # non-finite scores are dropped
    weights = np.array([2, 0, 1, 3, 1, 0, 1, 2, 1])
    pool_neg = np.concatenate([np.repeat(n[None], k, 0).ravel() for (n, _), k in zip(flights, weights)])
    pool_pos = np.concatenate([np.repeat(p[None], k, 0).ravel() for (_, p), k in zip(flights, weights)])
    assert WeightedAuroc(flights)(weights) == pytest.approx(auroc(pool_neg, pool_pos), abs=1e-12)
