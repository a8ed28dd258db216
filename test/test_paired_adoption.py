"""paired_adoption: the adoption rule of a candidate design against the shipped one, criterion by criterion."""
import copy

import pytest

from wm_monitor.evaluation.paired_adoption import verdict, worst_margin


def _results(detected=12, false_alarms=0, auroc_ours=0.99, model="models/m.pt", seed=4810000):
    def det(auroc, detected_=detected):
        return {"detected": detected_, "false_alarms": 0, "auroc": auroc}

    scen = {"nominal": {"fault_type": "nominal", "episodes": 60, "seed_base": 4800000,
                        "detectors": {"early": {"detected": 0, "false_alarms": false_alarms},
                                      "linear": {"detected": 0, "false_alarms": 3}}},
            "wind_0.03N": {"fault_type": "wind", "episodes": 12, "seed_base": seed,
                           "detectors": {"early": det(auroc_ours), "linear": det(0.98)}},
            "wind_0.06N": {"fault_type": "wind", "episodes": 12, "seed_base": seed + 1000,
                           "detectors": {"early": det(auroc_ours), "linear": det(0.98)}}}
    types = {"wind": {"scenarios": ["wind_0.03N", "wind_0.06N"], "largest": "wind_0.06N",
                      "detectors": {"early": {"auroc": auroc_ours}, "linear": {"auroc": 0.98},
                                    "paper_horizon": {"auroc": 0.70}, "attitude_px4": {"auroc": None}}}}
    return {"info": {"model": model}, "metrics": {"scenarios": scen, "fault_types": types}}


def _saved(saved=5, model="models/m.pt"):
    return {"info": {"model": model},
            "summary": {"scenarios": {"wind_0.06N": {"crashing": 7, "saved": {"early": saved, "linear": 1}}}}}


def test_candidate_better_everywhere_is_adopted():
    v = verdict(_results(), _results(auroc_ours=0.995), _saved(), _saved())
    assert v["adopt"] and all(v["criteria"].values())
    assert v["worst_margin"][1]["margin"] == pytest.approx(0.015)


@pytest.mark.parametrize("change, criterion", [
    ({"detected": 10}, "detected_at_larger_magnitude"),   # two fewer flights detected
    ({"false_alarms": 1}, "no_more_false_stops"),
    ({"auroc_ours": 0.9905}, "higher_worst_margin"),      # within the tie
])
def test_each_criterion_can_refuse(change, criterion):
    v = verdict(_results(), _results(**{"auroc_ours": 0.995, **change}), _saved(), _saved())
    assert not v["criteria"][criterion] and not v["adopt"]


def test_one_flight_less_is_allowed_two_are_not():
    assert verdict(_results(), _results(detected=11, auroc_ours=0.995), _saved(), _saved(4))["adopt"]
    assert not verdict(_results(), _results(auroc_ours=0.995), _saved(), _saved(3))["criteria"]["flights_saved"]


def test_unpaired_or_mismatched_inputs_are_refused():
    with pytest.raises(SystemExit, match="same seeds"):
        verdict(_results(), _results(seed=4410000), _saved(), _saved())
    with pytest.raises(SystemExit, match="different models"):
        verdict(_results(), _results(model="models/other.pt"), _saved(), _saved())
    with pytest.raises(SystemExit, match="candidate flights saved"):
        verdict(_results(), _results(), _saved(), _saved(model="models/other.pt"))
    old = _results()
    for s in old["metrics"]["scenarios"].values():
        del s["seed_base"]
    with pytest.raises(SystemExit, match="do not record it"):
        verdict(old, copy.deepcopy(old), _saved(), _saved())


def test_worst_margin_is_against_the_best_baseline():
    m = worst_margin(_results(auroc_ours=0.95))
    assert m["fault_type"] == "wind" and m["margin"] == pytest.approx(-0.03)
