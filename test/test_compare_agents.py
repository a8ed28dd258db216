"""Per-episode accuracy in ``evaluate_agent`` and the paired comparison of models (``compare_agents``)."""
import copy
import json

import numpy as np
import pytest
import torch

from wm_monitor.agent.agent import Agent
from wm_monitor.agent.presets import preset
from wm_monitor.task.flight_env import FlightEnv
from wm_monitor.evaluation.compare_agents import compare, main
from wm_monitor.evaluation.evaluate_agent import evaluate
from wm_monitor.task.observation import ActionScaling, default_layout


def test_the_episodes_eq1_weighted_by_their_bases_is_the_result_eq1():
    torch.manual_seed(0)
    agent = Agent(preset("tiny", actor_obs_input=True), default_layout(), ActionScaling())
    result = evaluate(agent, lambda: FlightEnv(episode_seconds=1.5), episodes=2, seed_base=7, horizons=(1,),
                      n=4, given_actions=True)
    eps = result["per_episode"]
    bases = np.array([ep["bases"] for ep in eps], dtype=float)
    assert bases.sum() == result["bases"]
    for key, total in (("eq1_mean", result["eq1_mean"]), ("given_eq1_mean", result["given_actions"]["eq1_mean"])):
        values = np.array([ep[key] for ep in eps])
        assert values[0] != values[1]
        assert (values * bases).sum() / bases.sum() == pytest.approx(total, rel=1e-9)


def _result(values, bases=(10, 10, 10, 10), seeds=(1, 2, 3, 4), crashed=()):
    return {"per_episode": [{"seed": s, "bases": b, "eq1_mean": v, "completed": s not in crashed,
                             "termination": "crash" if s in crashed else None}
                            for s, b, v in zip(seeds, bases, values)]}


def test_paired_comparison_against_the_reference():
    ref = _result([0.10, 0.20, 0.30, 0.40], bases=(10, 10, 10, 30))
    better = _result([0.09, 0.19, 0.29, 0.39], bases=(10, 10, 10, 30), crashed=(2,))
    mixed = _result([0.05, 0.25, 0.25, 0.45], bases=(10, 10, 10, 30))
    out = compare([ref, better, mixed], ["ref", "better", "mixed"])
    rows = {row["name"]: row for row in out["models"]}
    assert rows["ref"]["eq1_mean"] == pytest.approx((1 + 2 + 3 + 12) / 60)  # weighted by the bases
    assert rows["better"]["minus_reference"] == pytest.approx(-0.01)
    # every flight 0.01 better: every resample says so
    assert rows["better"]["interval"] == pytest.approx([-0.01, -0.01])
    assert (rows["better"]["completed"], rows["better"]["crashes"]) == (3, 1)
    low, high = rows["mixed"]["interval"]
    assert low < 0 < high and low <= rows["mixed"]["minus_reference"] <= high  # flights disagree
    # a flight that ended early has fewer bases: each model's mean weights its own flights
    shorter = compare([ref, _result([0.10, 0.20, 0.30, 0.40], bases=(10, 10, 10, 10))], ["ref", "short"])
    assert shorter["models"][1]["eq1_mean"] == pytest.approx(0.25)
    assert shorter["models"][1]["minus_reference"] == pytest.approx(0.25 - 18 / 60)
    with pytest.raises(ValueError, match="not the seeds of ref"):
        compare([ref, _result([0.1] * 4, seeds=(1, 2, 3, 5))], ["ref", "other"])
    with pytest.raises(ValueError, match="no per-episode 'given_eq1_mean'.*--given-actions"):
        compare([ref, better], ["ref", "better"], key="given_eq1_mean")


def test_compare_cli_writes_the_comparison(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_result([0.1, 0.2, 0.3, 0.4])))
    b.write_text(json.dumps(_result([0.1, 0.2, 0.3, 0.3])))
    assert main([str(a), str(b), "--json", str(tmp_path / "out.json")]) == 0
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["models"][1]["minus_reference"] == pytest.approx(-0.025) and out["evaluations"] == [str(a), str(b)]
    assert "b " in capsys.readouterr().out
    old = copy.deepcopy(_result([0.1] * 4))
    for ep in old["per_episode"]:
        del ep["eq1_mean"]
    b.write_text(json.dumps(old))
    assert main([str(a), str(b)]) == 2
    assert "b: no per-episode 'eq1_mean'" in capsys.readouterr().err
