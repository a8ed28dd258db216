"""score_selection: development flights on seeds no suite scores, the candidates scored as the monitor
scores them, and the stated rule applied."""
import math

import pytest

from headless_helpers import hovering_checkpoint, tiny_suite
from wm_monitor.evaluation import score_selection


def test_selection_scores_every_candidate_and_applies_the_rule(tmp_path):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    res = score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
    ages = score_selection.CANDIDATE_AGES
    assert set(res["auroc"]) == {f"k={k}" for k in ages} | {f"linear k={k}" for k in ages}
    assert res["fault_types"] == ["push"]
    for row in res["auroc"].values():
        assert 0.0 <= row["push"] <= 1.0 or math.isnan(row["push"])
    worst = {k: res["worst_case_ours"][f"k={k}"] for k in ages}
    best = max(worst.values())
    assert res["chosen_max_prediction_age"] == min(k for k in ages if worst[k] == best)


def test_development_seeds_must_not_overlap_any_suite(tmp_path, monkeypatch):
    ckpt = hovering_checkpoint(tmp_path / "hover.pt")
    monkeypatch.setattr(score_selection, "DEV_SEED_OFFSET", 0)  # the suite's own test seeds
    with pytest.raises(ValueError, match="overlap evaluation seeds"):
        score_selection.select(str(tiny_suite(tmp_path, ckpt)), nominal=2, episodes=1, workers=1)
