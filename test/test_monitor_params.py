"""monitor.yaml schema (params.py): one table drives reading, writing and the node's declarations;
the strict-config reader every config shares."""
import dataclasses
import os
import shutil

import pytest
import yaml

from wm_monitor.common.strict_config import REQUIRED, read_key, reject_unknown, strict_dataclass
from wm_monitor.monitor import params as mp
from wm_monitor.monitor.error_tracker import DecisionConfig, TrackerConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(REPO, "config", "monitor.yaml")


def shipped_params():
    with open(SHIPPED) as fh:
        return yaml.safe_load(fh)["monitor"]["ros__parameters"]


def dotted(d, prefix=""):
    for k, v in d.items():
        yield from dotted(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]


def test_shipped_file_round_trips_identically(tmp_path):
    path = str(tmp_path / "monitor.yaml")
    shutil.copy(SHIPPED, path)
    mp.Calibration.load(SHIPPED).save(path)
    with open(SHIPPED) as a, open(path) as b:
        assert a.read() == b.read(), "saving the loaded calibration rewrites the file byte for byte"
    params = mp.load_monitor_params(SHIPPED)
    assert mp.monitor_params_to_params(params) == shipped_params()
    assert mp.monitor_params_from_dict(mp.monitor_params_to_params(params)) == params


def test_file_parameters_cover_every_key_the_reader_accepts():
    declared = mp.file_parameters()
    # consistency.offset is written only when it is not 0 (its absence reads as 0), so that a file
    # calibrated without one round-trips as written
    added_since = {"consistency.offset"}
    shipped = set(dotted(shipped_params()))
    assert shipped <= set(declared) and set(declared) - shipped <= added_since, "the shipped file uses every key"
    assert all(declared[k][0] is not None for k in added_since), "a key a file may lack has a default"
    assert set(declared) == {p.name for p in mp.PARAMETERS}
    # Defaults are the configs' defaults; thresholds and the record have none.
    assert declared["horizon"][0] == TrackerConfig().horizon
    assert declared["decision.persistence_steps"][0] == DecisionConfig(0.0, 1.0).persistence_steps
    assert declared["decision.error_threshold"][0] is None
    assert declared["calibration.seeds"][0] is None and declared["calibration.calibrated"][0] is False
    assert all(description for _, description in declared.values())
    # Every TrackerConfig / DecisionConfig field has its key.
    tracker = {f.name for f in dataclasses.fields(TrackerConfig)}
    assert tracker <= {n.split(".")[-1] for n in declared if n.count(".") <= 1 and not n.startswith("decision")}
    assert {f"decision.{f.name}" for f in dataclasses.fields(DecisionConfig)} <= set(declared)


def test_dotted_and_nested_read_the_same():
    nested = shipped_params()
    flat = dict(zip(dotted(nested), _leaves(nested)))
    assert mp.monitor_params_from_dict(flat) == mp.monitor_params_from_dict(nested)


def _leaves(d):
    for v in d.values():
        yield from _leaves(v) if isinstance(v, dict) else [v]


@pytest.mark.parametrize("section", ["score", "decision", "calibration", "normaliser"])
def test_an_unknown_key_in_each_section_is_rejected_naming_it(section):
    p = shipped_params()
    p[section]["colour"] = "red"
    with pytest.raises(mp.CalibrationError, match=rf"unknown key\(s\) in config section '{section}': \['colour'\]"):
        mp.monitor_params_from_dict(p)
    with pytest.raises(mp.CalibrationError, match="colour"):  # inside a section: never an extra
        mp.monitor_params_from_dict(p, strict=False)


def test_unknown_top_level_key_is_an_error_when_strict_and_an_extra_otherwise():
    p = shipped_params()
    p["topics"] = {"odom": "/x"}
    with pytest.raises(mp.CalibrationError, match=r"unknown monitor parameter\(s\).*\['topics'\]"):
        mp.monitor_params_from_dict(p)
    assert mp.monitor_params_from_dict(p, strict=False).extra == {"topics": {"odom": "/x"}}


@pytest.mark.parametrize("name, value, message", [
    ("horizon", 2.5, "horizon must be an integer, got 2.5"),
    ("score.combine", 3, "score.combine must be a string"),
    ("decision.latch", "yes", "decision.latch must be a bool"),
    ("decision.state_timeout_s", "soon", "decision.state_timeout_s must be a number"),
    ("calibration.seeds", [1, 2.5], r"calibration.seeds\[1\] must be an integer"),
    ("normaliser.center", "zero", "normaliser.center must be a list"),
    ("monitored_groups", [1], r"monitored_groups\[0\] must be a string"),
])
def test_wrong_types_name_the_key(name, value, message):
    p = shipped_params()
    section, _, key = name.rpartition(".")
    (p[section] if section else p)[key] = value
    with pytest.raises(mp.CalibrationError, match=message):
        mp.monitor_params_from_dict(p)


def test_defaults_fill_what_the_file_leaves_out_and_required_keys_are_named():
    minimal = {"decision": {"warn_threshold": 1.0, "error_threshold": 2.0}}
    params = mp.monitor_params_from_dict(minimal)
    assert params.tracker == TrackerConfig() and params.decision == DecisionConfig(1.0, 2.0)
    assert params.calibration is None and params.normaliser is None
    with pytest.raises(mp.CalibrationError, match="missing field 'decision.warn_threshold'"):
        mp.monitor_params_from_dict({"decision": {"error_threshold": 2.0}})
    p = shipped_params()
    del p["calibration"]["control_hz"]  # the record's keys are required once calibrated
    with pytest.raises(mp.CalibrationError, match="missing field 'calibration.control_hz'"):
        mp.monitor_params_from_dict(p)


# ------------------------------------------------------------------------------- strict_config
@dataclasses.dataclass(frozen=True)
class Example:
    count: int = 1
    ratio: float = 0.5
    label: str = "a"
    flag: bool = False
    limit: "float | None" = None


def test_strict_dataclass_checks_types_and_keys():
    assert strict_dataclass(Example, {"count": 2, "ratio": 1, "limit": 3}, "ex") == Example(2, 1.0, "a", False, 3.0)
    assert isinstance(strict_dataclass(Example, {"ratio": 1}, "ex").ratio, float)
    for data, message in [({"cuont": 2}, r"unknown key\(s\) in config section 'ex': \['cuont'\]"),
                          ({"count": 1.5}, "ex.count must be an integer, got 1.5"),
                          ({"count": True}, "ex.count must be a number"),
                          ({"label": 1}, "ex.label must be a string"),
                          ({"flag": 1}, "ex.flag must be a bool"),
                          ({"limit": "x"}, "ex.limit must be a number")]:
        with pytest.raises(ValueError, match=message):
            strict_dataclass(Example, data, "ex")
    with pytest.raises(ValueError, match="ex.ratio must be a finite number"):
        strict_dataclass(Example, {"ratio": float("inf")}, "ex", finite=True)


def test_readers_raise_the_callers_error_class():
    class MyError(ValueError):
        pass

    with pytest.raises(MyError, match=r"unknown section\(s\) in top: \['b'\]"):
        reject_unknown({"a": 1, "b": 2}, ("a",), "top", what="section", error=MyError)
    with pytest.raises(MyError, match="missing field 's.k'"):
        read_key({}, "k", int, "s", REQUIRED, error=MyError)
    assert read_key({}, "k", int, "s", 7) == 7
    assert read_key({"k": [1, 2]}, "k", tuple, "s", item=float) == (1.0, 2.0)


def test_declare_monitor_params_declares_every_key_once_and_reads_what_the_node_got():
    given = dict(zip(dotted(shipped_params()), _leaves(shipped_params())))
    declared = []

    def declare(name, default, description):  # what rclpy does: the file's value, else the default
        declared.append(name)
        return given.get(name, default)

    assert mp.declare_monitor_params(declare) == mp.load_monitor_params(SHIPPED)
    assert declared == [p.name for p in mp.PARAMETERS]
    given["decision.error_threshold"] = "high"
    with pytest.raises(mp.CalibrationError, match="parameters: decision.error_threshold must be a number"):
        mp.declare_monitor_params(declare)
