"""evaluate_detectors --jobs / --merge: a run flown in parts joins into the whole run's numbers, and
parts that are not one run, or do not tile it, are refused with what is wrong."""
from __future__ import annotations

import json

import pytest
import yaml

from headless_helpers import hovering_checkpoint, tiny_suite
from wm_monitor.common import provenance
from wm_monitor.evaluation import detection_benchmark as db
from wm_monitor.evaluation.benchmark_parts import PartError, job_groups, parse_job_range, select_jobs
from wm_monitor.evaluation.detection_suite import LONG_SUITE, load_suite, scenario_jobs
from wm_monitor.tools import calibrate


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The tiny suite (2 nominal flights, then 2 push flights: jobs 0..3) flown whole and in parts
    (0:1 + 1:4, and the push flights alone)."""
    tmp = tmp_path_factory.mktemp("parts")
    ckpt = hovering_checkpoint(tmp / "hover.pt")
    suite = tiny_suite(tmp, ckpt, flights=2, holdout_flights=1)
    doc = yaml.safe_load(suite.read_text())
    doc["scenarios"][0]["episodes"] = 2  # a nominal scenario that two parts share
    suite.write_text(yaml.safe_dump(doc))
    assert calibrate.main(["--suite", str(suite)]) == 0
    mp = pytest.MonkeyPatch()
    mp.setattr(provenance, "git_commit", lambda *a: "c0ffee")  # a clean tree at one commit
    base = ["--suite", str(suite), "--workers", "1", "--no-figures"]
    out = {}
    try:
        for name, jobs in (("whole", None), ("a", "0:1"), ("b", "1:4"), ("faulted", "2:4")):
            path = tmp / f"{name}.json"
            assert db.main(base + ["--out", str(path)] + (["--jobs", jobs] if jobs else [])) == 0
            out[name] = path
        with pytest.raises(SystemExit):  # refused before it flies (the message: the test below)
            db.main(base + ["--out", str(tmp / "x.json"), "--jobs", "0:3"])
        assert not (tmp / "x.json").exists()
    finally:
        mp.undo()
    return suite, out, tmp


def _merge_args(suite, tmp, *paths):
    return ["--suite", str(suite), "--out", str(tmp / "merged.json"), "--merge", *map(str, paths)]


def _merge(suite, tmp, *paths):
    assert db.main(_merge_args(suite, tmp, *paths)) == 0
    return json.loads((tmp / "merged.json").read_text())


def _refusal(capsys, argv) -> str:
    """evaluate_detectors' error for ``argv``: exit status 2, the problem named on stderr."""
    with pytest.raises(SystemExit) as exc:
        db.main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_parts_join_into_the_numbers_of_the_whole_run(flown):
    suite, out, tmp = flown
    whole = json.loads(out["whole"].read_text())
    a, b = (json.loads(out[k].read_text()) for k in "ab")
    assert a["info"]["jobs"] == {"start": 0, "stop": 1, "total": 4} and a["targets"] == []
    assert a["info"]["scenario_flights"] == {"nominal": 1}
    assert b["info"]["scenario_flights"] == {"nominal": 1, "push": 2}
    merged = _merge(suite, tmp, out["b"], out["a"])  # any order
    assert merged["info"]["flights"] == 4 and merged["info"]["parts"][0].startswith("0:1")
    # joined by the code of this checkout: its commit is recorded, and a dirty one marks the result
    assert merged["info"]["merge_git_commit"] == provenance.git_commit()
    assert merged["info"]["clean_tree"] == (not provenance.git_commit().endswith("-dirty"))
    assert set(merged["metrics"]["overall"]) == set(whole["metrics"]["overall"])
    for det, v in whole["metrics"]["overall"].items():
        assert merged["metrics"]["overall"][det] == pytest.approx(v), det
    w_nom, m_nom = whole["metrics"]["scenarios"]["nominal"], merged["metrics"]["scenarios"]["nominal"]
    for det, v in w_nom["detectors"].items():
        assert m_nom["detectors"][det] == pytest.approx(v), det
    # the push row is part b's own; only its AUROC differs (b's negatives hold one nominal flight, not two)
    w_push, m_push = whole["metrics"]["scenarios"]["push"], merged["metrics"]["scenarios"]["push"]
    for det, v in w_push["detectors"].items():
        assert {k: x for k, x in m_push["detectors"][det].items() if k != "auroc"} == \
               pytest.approx({k: x for k, x in v.items() if k != "auroc"}), det
    assert m_push["attribution"] == w_push["attribution"]
    assert [t["target"] for t in merged["targets"]] == [t["target"] for t in whole["targets"]]
    false_stops = [t for t in merged["targets"] if "false stop" in t["target"]]
    assert false_stops == [t for t in whole["targets"] if "false stop" in t["target"]]
    assert merged["info"]["auroc_negatives"]["push"].startswith(str(out["b"])) and \
        "and 1 nominal flights" in merged["info"]["auroc_negatives"]["push"]
    md = (tmp / "merged.md").read_text()
    assert "joined from 2 parts" in md and "## Targets" in md
    assert "AUROC as each fault type's part scored it" in md
    assert "a part of a run" in out["a"].with_suffix(".md").read_text()
    assert "AUROC against nominal steps" in out["b"].with_suffix(".md").read_text()  # b flew a nominal flight
    assert "this part flew no nominal flight" in out["faulted"].with_suffix(".md").read_text()


def _edited(tmp, path, name, change):
    doc = json.loads(path.read_text())
    change(doc)
    out = tmp / name
    out.write_text(json.dumps(doc))
    return out


def test_parts_that_do_not_tile_the_run_are_refused(flown, capsys):
    suite, out, tmp = flown
    assert "jobs 1:4 are in no part" in _refusal(capsys, _merge_args(suite, tmp, out["a"]))
    from_0 = _edited(tmp, out["b"], "from0.json", lambda d: d["info"]["jobs"].update(start=0))
    assert "overlaps jobs 0:1" in _refusal(capsys, _merge_args(suite, tmp, out["a"], from_0))
    assert "whole run, not a part" in _refusal(capsys, _merge_args(suite, tmp, out["whole"]))
    (tmp / "not_a_result.json").write_text('{"flights": []}')
    err = _refusal(capsys, _merge_args(suite, tmp, out["a"], tmp / "not_a_result.json"))
    assert "not an evaluate_detectors result (no info, metrics, thresholds)" in err
    assert "missing.json" in _refusal(capsys, _merge_args(suite, tmp, out["a"], tmp / "missing.json"))
    # hand-made parts that split a faulted scenario (evaluate_detectors --jobs refuses to fly one)
    b1 = _edited(tmp, out["b"], "b1.json", lambda d: (d["info"]["jobs"].update(stop=3),
                                                      d["info"]["scenario_flights"].update(push=1)))
    b2 = _edited(tmp, out["b"], "b2.json", lambda d: (d["info"]["jobs"].update(start=3),
                                                      d["info"]["scenario_flights"].update(nominal=0, push=1)))
    assert "faulted scenario 'push' is split" in _refusal(capsys, _merge_args(suite, tmp, out["a"], b1, b2))


@pytest.mark.parametrize("change, message", [
    (lambda d: d["info"].update(git_commit="beef"), "not one run: git_commit"),
    (lambda d: d["info"].update(git_commit="c0ffee-dirty", clean_tree=False), "uncommitted changes"),
    (lambda d: d["info"]["inputs_sha256"].update(model="0" * 64), "not one run: inputs_sha256"),
    (lambda d: d["thresholds"]["early"].update(error_threshold=1.0), "not one run: thresholds"),
])
def test_parts_of_different_runs_are_refused(flown, change, message, capsys):
    suite, out, tmp = flown
    other = _edited(tmp, out["b"], "other.json", change)
    assert message in _refusal(capsys, _merge_args(suite, tmp, out["a"], other))


def test_a_suite_file_changed_since_the_parts_flew_is_refused(flown, tmp_path, capsys):
    suite, out, _ = flown
    changed = tmp_path / "suite.yaml"
    changed.write_text(suite.read_text() + "# edited\n")
    err = _refusal(capsys, _merge_args(changed, tmp_path, out["a"], out["b"]))
    assert "not the suite file the parts flew" in err


@pytest.mark.parametrize("text", ["3", "a:b", "4:2", "-1:3", "2:2"])
def test_a_bad_job_range_names_the_problem(text):
    with pytest.raises(PartError, match="--jobs"):
        parse_job_range(text)


def test_a_part_that_would_split_a_fault_type_is_refused_before_it_flies():
    suite = load_suite(LONG_SUITE)
    jobs, groups = scenario_jobs(suite.scenarios), job_groups(suite.scenarios)
    nominal = sum(s.episodes for s in suite.nominal)
    assert len(select_jobs(jobs, (100, 700), groups)) == 600  # inside the nominal flights: anywhere
    assert {j.key for j in select_jobs(jobs, (nominal, len(jobs)), groups)} == {s.name for s in suite.faulty}
    with pytest.raises(PartError, match="fault type 'push'.*cut at one of 0, 1200, 1280"):
        select_jobs(jobs, (nominal, nominal + 60), groups)  # push_0.5 and half of push_1.0
    with pytest.raises(PartError, match="the suite has 1680 jobs"):
        select_jobs(jobs, (1680, 1700), groups)


def test_a_slice_through_a_fault_type_is_refused_on_the_command_line(flown, capsys):
    suite, _, tmp = flown
    err = _refusal(capsys, ["--suite", str(suite), "--out", str(tmp / "x.json"), "--jobs", "0:3"])
    assert "holds 1 of the 2 flights of fault type 'push'" in err and "cut at one of 0, 2, 4" in err
    assert "--jobs wants START:STOP" in _refusal(capsys, ["--suite", str(suite), "--out", str(tmp / "x.json"),
                                                          "--jobs", "3"])
