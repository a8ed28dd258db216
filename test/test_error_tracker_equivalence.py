"""The vectorised ErrorTracker gives the same outputs, bit for bit, as the per-prediction loop it
replaced (kept in ``reference_error_tracker.py``), on random streams with losses, duplicates,
out-of-order and too-old states, late, future and duplicate predictions, non-finite values,
missing rewards and resets; and MonitorRuntime with the reference trackers swapped in publishes
the same. "Bit for bit": floats compare by their IEEE bits (NaN as NaN, so -0.0 != 0.0), arrays
by shape, dtype and bits."""
from __future__ import annotations

import math
import struct
from typing import Any, List, Optional

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reference_error_tracker import ReferenceErrorTracker, reference_early_score
from wm_monitor.monitor.error_tracker import (ErrorTracker, HorizonError, Normaliser, StepUpdate, TrackerConfig,
                                              _nanmean_1d, early_score)

SETTINGS = settings(max_examples=250, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ---------------------------------------------------------------------- bitwise comparison
def _bits(v: float) -> bytes:
    return struct.pack("<d", math.nan if math.isnan(v) else v)


def same(a: Any, b: Any, where: str = "") -> None:
    """Assert a and b are the same output, floats and arrays by their bits."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.shape == b.shape and a.dtype == b.dtype, f"{where}: {a.shape} {a.dtype} vs {b.shape} {b.dtype}"
        if a.dtype.kind == "f":
            a, b = np.where(np.isnan(a), np.nan, a), np.where(np.isnan(b), np.nan, b)
        assert a.tobytes() == b.tobytes(), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, float) or isinstance(b, float):
        assert type(a) is type(b), f"{where}: {type(a)} vs {type(b)}"
        assert _bits(a) == _bits(b), f"{where}: {a!r} != {b!r}"
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {a!r} vs {b!r}"
        for k, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{k}]")
    elif isinstance(a, (StepUpdate, HorizonError)):
        assert type(a) is type(b), where
        for name in a.__dataclass_fields__:
            same(getattr(a, name), getattr(b, name), f"{where}.{name}")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def same_state(new: ErrorTracker, ref: ReferenceErrorTracker, where: str) -> None:
    same(new.counters.as_dict(), ref.counters.as_dict(), f"{where} counters")
    same(new.smoothed, ref.smoothed, f"{where} smoothed")
    same(new.last_step, ref.last_step, f"{where} last_step")
    assert list(new._pending) == list(ref._pending), where          # the same bases, in the same order
    assert list(new._obs_ring) == list(ref._obs_ring), where


# ---------------------------------------------------------------------- random streams
def _values(rng: np.random.Generator, shape, p_bad: float) -> np.ndarray:
    v = rng.normal(0.0, 1.0, size=shape) * rng.choice([1e-3, 1.0, 10.0])
    if p_bad:
        bad = rng.random(shape) < p_bad
        v[bad] = rng.choice([np.nan, np.inf, -np.inf], size=int(bad.sum()))
    return v


def make_pair(n: int, m: int, dim: int, rng: np.random.Generator):
    """A reference and a new tracker with the same random configuration."""
    contiguous = rng.random() < 0.5
    if contiguous:
        start = int(rng.integers(0, dim - m + 1))
        idx = list(range(start, start + m))
    else:
        idx = sorted(rng.choice(dim, size=m, replace=False).tolist())
        if rng.random() < 0.5:
            idx = idx[::-1]
    names = [f"v{i}" for i in idx]
    age = int(rng.integers(0, n + 1)) if rng.random() < 0.7 else 0
    config = TrackerConfig(horizon=n, ema_alpha=float(rng.choice([1.0, 0.3, 0.05])),
                           combine=str(rng.choice(["mean", "max"])),
                           min_predictions=int(rng.integers(1, (age or n) + 1)), max_prediction_age=age,
                           warmup_steps=int(rng.integers(0, 4)))
    kind = rng.integers(0, 4)
    if kind == 0:
        nz = None                                                   # identity
    elif kind == 1:
        nz = Normaliser(tuple(names), rng.random(m), rng.random(m) + 0.05)
    elif kind == 2:
        nz = Normaliser(tuple(names), rng.random((n, m)), rng.random((n, m)) + 0.05)
    else:
        nz = Normaliser.identity(names)
    return (ErrorTracker(idx, names, config, nz), ReferenceErrorTracker(idx, names, config, nz))


def run_stream(seed: int, events: int, n: Optional[int] = None, m: Optional[int] = None) -> int:
    """Feed one random stream to both trackers, comparing after every call. Returns the number of
    horizon errors compared (so a test can check the streams reach them)."""
    rng = np.random.default_rng(seed)
    n = n if n is not None else int(rng.choice([1, 2, 3, 4, 5, 8, 16]))
    m = m if m is not None else int(rng.choice([1, 1, 2, 3, 12]))
    dim = m + int(rng.integers(0, 4))
    new, ref = make_pair(n, m, dim, rng)
    p_bad = float(rng.choice([0.0, 0.0, 0.02, 0.3]))
    with_rewards = rng.random() < 0.6
    step, emitted = 0, 0
    for k in range(events):
        where = f"seed {seed} event {k}"
        u = rng.random()
        if u < 0.02:
            new.reset()
            ref.reset()
            step = int(rng.integers(-5, 5))
        elif u < 0.55:  # a state: mostly the next, sometimes after losses, late, a duplicate or too old
            v = rng.random()
            s = (step + 1 if v < 0.7 else step + int(rng.integers(2, n + 3)) if v < 0.8
                 else step - int(rng.integers(0, 2 * n + 2)))
            step = max(step, s)
            x = _values(rng, dim, p_bad)
            r = None if not with_rewards or rng.random() < 0.1 else float(_values(rng, 1, p_bad / 3)[0])
            a, b = new.add_observation(s, x.copy(), r), ref.add_observation(s, x.copy(), r)
            same(a, b, where)
            emitted += len(a.horizon)
        else:  # a prediction: mostly of the newest state, sometimes late, ahead, or a repeat
            v = rng.random()
            base = (step if v < 0.7 else step - int(rng.integers(1, 2 * n + 3)) if v < 0.9
                    else step + int(rng.integers(1, 2 * n + 2)))
            pred = _values(rng, (n, dim), p_bad)
            rp = _values(rng, n, p_bad / 3) if with_rewards and rng.random() < 0.9 else None
            new.add_prediction(base, pred.copy(), None if rp is None else rp.copy())
            ref.add_prediction(base, pred.copy(), None if rp is None else rp.copy())
        same_state(new, ref, where)
    return emitted


@pytest.mark.parametrize("seed", range(150))
def test_random_streams_give_the_reference_outputs_bit_for_bit(seed):
    assert run_stream(seed, 400) >= 0


def test_the_runtime_shapes_over_long_streams():
    """The monitor's (16 x 12, contiguous columns) and the reward tracker's (16 x 1) shapes, long."""
    total = 0
    for seed in range(1000, 1012):
        total += run_stream(seed, 3000, n=16, m=int(np.random.default_rng(seed).choice([1, 12])))
    assert total > 1000  # the streams complete horizon errors, so those were compared too


@SETTINGS
@given(seed=st.integers(0, 2 ** 32 - 1), events=st.integers(1, 120),
       n=st.sampled_from([1, 2, 3, 4, 7, 16]), m=st.sampled_from([1, 2, 3, 12]))
def test_hypothesis_streams_give_the_reference_outputs(seed, events, n, m):
    run_stream(seed, events, n, m)


@SETTINGS
@given(data=st.data(), n=st.integers(1, 16), m=st.integers(1, 13))
def test_early_score_is_the_reference_one(data, n, m):
    """The offline early_score (calibration, re-scoring) gives the reference's results too."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2 ** 32 - 1)))
    err = np.abs(_values(rng, (n, m), data.draw(st.sampled_from([0.0, 0.2, 0.7, 1.0]))))
    err[rng.random(n) < data.draw(st.floats(0.0, 1.0))] = np.nan    # rows without a prediction
    names = tuple(f"v{i}" for i in range(m))
    shape = data.draw(st.sampled_from([(m,), (n, m)]))
    nz = Normaliser(names, rng.normal(size=shape), rng.random(shape) + 1e-3)
    age = data.draw(st.integers(0, n))
    config = TrackerConfig(horizon=n, combine=data.draw(st.sampled_from(["mean", "max"])), max_prediction_age=age,
                           min_predictions=data.draw(st.integers(1, age or n)))
    same(early_score(err, nz, config), reference_early_score(err, nz, config))


@SETTINGS
@given(values=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=False, width=64),
                                 st.floats(-1e3, 1e3)), min_size=1, max_size=40))
def test_nanmean_1d_is_numpys_nanmean(values):
    v = np.array(values, dtype=np.float64)
    if np.isnan(v).all():
        return  # nanmean warns and gives NaN; the tracker never asks (an all-empty base is skipped)
    with np.errstate(over="ignore", invalid="ignore"):
        same(_nanmean_1d(v), float(np.nanmean(v)))


# ---------------------------------------------------------------------- through MonitorRuntime
def test_monitor_runtime_publishes_the_same_with_the_reference_trackers():
    """Two MonitorRuntimes on one message schedule (losses, reordering, late and dropped
    predictions, rewards), one with the reference trackers swapped in: the same results and rows."""
    from test_monitor_runtime import PARAMS, exact_prediction, readings, stamp
    from wm_monitor.monitor.params import monitor_params_from_dict
    from wm_monitor.runtime.monitor import REWARD_VARIABLE, MonitorNodeConfig, MonitorRuntime

    params = monitor_params_from_dict({**PARAMS, "score.max_prediction_age": 1, "score.ema_alpha": 0.3})
    new, ref = MonitorRuntime(params, MonitorNodeConfig()), MonitorRuntime(params, MonitorNodeConfig())
    ref.tracker = ReferenceErrorTracker(ref.layout.monitored_indices, ref.names, params.tracker, params.normaliser)
    ref.reward_tracker = ReferenceErrorTracker([0], (REWARD_VARIABLE,), TrackerConfig(horizon=ref.horizon,
                                                                                      warmup_steps=0))
    rng = np.random.default_rng(7)
    schedule: List[tuple] = []
    for step in range(600):
        if rng.random() < 0.05:
            continue  # the state is lost
        offset = 10.0 if 300 <= step < 330 else float(rng.normal(0, 0.01))
        state = ("state", step, offset)
        pred = ("prediction", step, rng.normal(0, 0.02, size=exact_prediction(step).shape),
                rng.normal(0, 0.1, size=16))
        reward = ("reward", step, float(np.sin(step / 10)))
        items = [state, pred, reward]
        if rng.random() < 0.1:
            items = [state, reward, pred] if rng.random() < 0.5 else [pred, state, reward]
        schedule += items
        if rng.random() < 0.03:
            schedule.append(state)  # a re-send
    for k in range(len(schedule) - 1):
        if rng.random() < 0.05:
            schedule[k], schedule[k + 1] = schedule[k + 1], schedule[k]
    for k, item in enumerate(schedule):
        where = f"item {k} {item[0]} {item[1]}"
        if item[0] == "state":
            odom, imu = readings(item[1], item[2])
            a, b = (rt.add_state(stamp(item[1]), odom, imu, wall_s=k * 0.01) for rt in (new, ref))
            same(a.update, b.update, where)
            assert (a.step, a.score, a.stop, a.verdict, a.logs) == (b.step, b.score, b.stop, b.verdict, b.logs), where
        elif item[0] == "prediction":
            obs = exact_prediction(item[1]) + item[2]
            assert new.add_prediction(stamp(item[1]), obs, item[3]) == ref.add_prediction(stamp(item[1]), obs, item[3])
        else:
            assert new.add_reward(stamp(item[1]), item[2]) == ref.add_reward(stamp(item[1]), item[2])
        rows_new, rows_ref = new.flush_rows(), ref.flush_rows()
        assert len(rows_new) == len(rows_ref), where
        for ra, rb in zip(rows_new, rows_ref):
            for name in ra.__dataclass_fields__:
                same(getattr(ra, name), getattr(rb, name), f"{where} row {ra.base_step}.{name}")
    assert new.report(new.poll(100.0, 100.0)) == ref.report(ref.poll(100.0, 100.0))
    assert new.counters.error_rows_published > 400 and new.counters.trips == 1
