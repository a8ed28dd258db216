"""Bad input never crashes and never lies (issue 10, part 5): property-based tests (hypothesis) of
the pure runtimes and the decoders. The DDS sample: test_bad_input_dds.py.

The monitor fuzz flies a constructed flight whose predictions are exact (every judged score is 0)
and, between its messages, feeds up to two bad inputs per step, drawn from the kinds below. Rules
(fixed before the first run):
- nothing raises; every published score is finite; a verdict that comes without a score is never OK;
- every bad input that carries wrong data is counted by some drop counter the moment it arrives;
- the good messages are judged as without the bad ones: every valid state from the warm-up on is
  judged with score 0, and nothing trips (bad input is dropped, not believed). Two bad inputs per
  step stay below the three consecutive states that confirm a stamp jump, by design.
At the end, the number of bad inputs generated per kind is printed and each kind must have been
generated at least ``MIN_PER_KIND`` times.
"""
from __future__ import annotations

import collections
import math
from typing import Any, Callable, List, Optional, Tuple

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import TwistStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from test_monitor_runtime import CFG, N, PARAMS, WARMUP, exact_prediction, readings, stamp
from wm_monitor.monitor.params import monitor_params_from_dict
from wm_monitor.ros import conversions as rc
from wm_monitor.ros import wire_formats as wf
from wm_monitor.runtime.monitor import MonitorRuntime, StateResult
from wm_monitor.runtime.stamps import StampOrder
from wm_monitor.task.sensed_state import ImuReading, OdometryReading, sensed_state

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
START = 100                 # first step: 3.3 s, so a "wildly old" stamp can be far from 0 and from now
STEPS = 45
JUMP_STEPS = int(CFG.max_stamp_jump_s * CFG.control_hz)  # 30: beyond this a stamp is a jump
MIN_PER_KIND = 20
SCORE_ZERO = 1e-6           # exact predictions: the score is 0 up to float rounding of ~3 m positions
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
GENERATED: "collections.Counter[str]" = collections.Counter()

DROP_COUNTERS = ("invalid_states", "off_grid_stamps", "suspect_stamps", "rejected_predictions",
                 "implausible_stamps", "rejected_task_states")
TRACKER_DROPS = ("duplicate_observations", "duplicate_predictions", "out_of_order_observations",
                 "dropped_old_observations", "dropped_old_predictions")


def drops(rt: MonitorRuntime) -> int:
    """Every counter of something dropped, refused or not used for the verdict."""
    c, t = rt.counters, rt.tracker.counters
    return sum(getattr(c, n) for n in DROP_COUNTERS) + sum(getattr(t, n) for n in TRACKER_DROPS)


# ------------------------------------------------------------------------------ messages
def prediction_message(base: int, names: Tuple[str, ...], points: int = N, reward: bool = True) -> JointTrajectory:
    """The exact prediction of ``base`` on the wire (monitored variables + reward 0)."""
    obs = exact_prediction(base)[:points] if points <= N else np.vstack(
        [exact_prediction(base), np.repeat(exact_prediction(base)[-1:], points - N, axis=0)])
    rew = np.zeros(len(obs))
    msg = wf.prediction_message(obs, rew, names, rc.stamp_from_nanoseconds(stamp(base)), "odom",
                                int(round(CFG.period_ns)))
    if not reward:
        msg.joint_names = list(msg.joint_names[:-1])
        for p in msg.points:
            p.positions = list(p.positions[:-1])
    return msg


def task_state(step: int, reward: float = 0.0, with_reward: bool = True) -> JointState:
    msg = JointState(name=[wf.REWARD_NAME] if with_reward else ["waypoint_1.x"], position=[reward])
    msg.header.stamp = rc.stamp_from_nanoseconds(stamp(step))
    return msg


# ---------------------------------------------------------------------------- bad inputs
BadInput = Tuple[str, Callable[[MonitorRuntime, "Feeder", int, int], Any]]
"""(kind, feed(runtime, feeder, step, newest judged step))."""


class Feeder:
    """Feeds a runtime as the node does (decoder included) and checks every outcome."""

    def __init__(self, rt: MonitorRuntime) -> None:
        self.rt = rt
        self.decoder = wf.PredictionDecoder(rt.names, rt.horizon, CFG.period_ns, CFG.stamp_tolerance)
        self.valid_scores: List[Tuple[int, Optional[float]]] = []

    def check(self, result: Optional[StateResult]) -> Optional[StateResult]:
        if result is None:
            return None
        if result.score is not None:
            assert math.isfinite(result.score), f"a NaN score published: {result}"
        if result.verdict is not None and result.score is None:
            assert result.verdict.state.name != "OK", f"OK without a judged score: {result.verdict}"
        return result

    def state(self, stamp_ns: int, odom: OdometryReading, imu: ImuReading, halves: bool = False,
              now_s: float = 0.0) -> Optional[StateResult]:
        """One state (or its two halves, IMU first); ``now_s``: node clock = wall clock here."""
        if halves:
            self.check(self.rt.add_imu(stamp_ns, imu, now_s, now_s))
            return self.check(self.rt.add_odometry(stamp_ns, odom, now_s, now_s))
        return self.check(self.rt.add_state(stamp_ns, odom, imu, now_s, now_s))

    def prediction(self, msg: JointTrajectory) -> None:
        stamp_ns = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            obs, reward = self.decoder.decode(msg)
        except wf.PredictionError as exc:
            self.rt.reject_prediction(stamp_ns, exc)
            return
        assert np.all(np.isfinite(obs)) and (reward is None or np.all(np.isfinite(reward)))
        self.rt.add_prediction(stamp_ns, obs, reward)

    def task_state(self, msg: JointState) -> None:
        stamp_ns = rc.stamp_to_nanoseconds(msg.header.stamp)
        try:
            reward = wf.reward_from_task_state(msg)
        except wf.WireFormatError as exc:
            self.rt.reject_task_state(stamp_ns, str(exc))
            return
        self.rt.add_reward(stamp_ns, reward)


def _with(reading: Any, field: str, values: np.ndarray) -> Any:
    return type(reading)(**{**reading.__dict__, field: values})


@st.composite
def bad_state(draw) -> BadInput:
    kind = draw(st.sampled_from(["state_non_finite", "state_bad_quaternion", "state_duplicate",
                                 "state_out_of_order", "state_future", "state_wildly_old", "state_off_grid"]))
    field = draw(st.sampled_from(["odometry.position", "odometry.orientation", "odometry.body_velocity",
                                  "odometry.angular_velocity", "imu.orientation", "imu.angular_velocity",
                                  "imu.specific_force"]))
    index, bad_value = draw(st.integers(0, 3)), draw(NON_FINITE)
    scale = draw(st.one_of(st.floats(0.0, 0.98), st.floats(1.02, 1e6)))
    ahead = draw(st.integers(JUMP_STEPS + 1, 10 ** 8))
    back = draw(st.integers(1, N))
    old = draw(st.floats(0.0, 1.0))
    off = draw(st.floats(CFG.stamp_tolerance + 0.01, 1.0 - CFG.stamp_tolerance - 0.01))
    halves = draw(st.booleans())

    def feed(rt: MonitorRuntime, f: Feeder, step: int, newest: int) -> None:
        odom, imu = readings(step)
        if kind == "state_non_finite":
            source, name = field.split(".")
            reading = odom if source == "odometry" else imu
            values = np.array(getattr(reading, name), dtype=np.float64)
            values[index % values.size] = bad_value
            odom, imu = (_with(odom, name, values), imu) if source == "odometry" else (odom, _with(imu, name, values))
            f.state(stamp(step), odom, imu, halves)
        elif kind == "state_bad_quaternion":
            f.state(stamp(step), _with(odom, "orientation", odom.orientation * scale), imu, halves)
        elif kind == "state_duplicate":
            f.state(stamp(newest), *readings(newest), halves)
        elif kind == "state_out_of_order":
            f.state(stamp(newest - back), *readings(newest - back))
        elif kind == "state_future":
            f.state(stamp(step + ahead), *readings(step + ahead), halves)
        elif kind == "state_wildly_old":  # far from now and from the start of time (not a restart)
            target = JUMP_STEPS + 1 + int(old * (step - 2 * JUMP_STEPS - 2))
            f.state(stamp(target), *readings(target), halves)
        else:
            f.state(stamp(step) + int(off * CFG.period_ns), odom, imu, halves)
    return kind, feed


@st.composite
def bad_prediction(draw) -> BadInput:
    kind = draw(st.sampled_from(["prediction_non_finite", "prediction_missing_joint", "prediction_renamed_joint",
                                 "prediction_duplicate_joint", "prediction_too_few_points",
                                 "prediction_wrong_width", "prediction_off_grid_time", "prediction_future",
                                 "prediction_wildly_old", "prediction_extra_joint", "prediction_extra_points"]))
    row, col, bad_value = draw(st.integers(0, N - 1)), draw(st.integers(0, 100)), draw(NON_FINITE)
    points = draw(st.integers(0, N - 1))
    ahead = draw(st.integers(JUMP_STEPS + 1, 10 ** 8))

    def feed(rt: MonitorRuntime, f: Feeder, step: int, newest: int) -> None:
        names = rt.names
        base = step
        msg = prediction_message(base, names)
        if kind == "prediction_non_finite":
            values = list(msg.points[row].positions)
            values[col % len(values)] = bad_value
            msg.points[row].positions = values
        elif kind == "prediction_missing_joint":
            k = col % len(names)
            msg.joint_names = [n for i, n in enumerate(msg.joint_names) if i != k]
            for p in msg.points:
                p.positions = [v for i, v in enumerate(p.positions) if i != k]
        elif kind == "prediction_renamed_joint":
            msg.joint_names[col % len(names)] = "renamed.x"
        elif kind == "prediction_duplicate_joint":
            msg.joint_names[col % len(names)] = msg.joint_names[(col + 1) % len(names)]
        elif kind == "prediction_too_few_points":
            msg.points = msg.points[:points]
        elif kind == "prediction_wrong_width":
            msg.points[row].positions = list(msg.points[row].positions) + [0.0]
        elif kind == "prediction_off_grid_time":
            msg.points[row].time_from_start = Duration(sec=0, nanosec=int((row + 1.5) * CFG.period_ns))
        elif kind == "prediction_future":
            msg.header.stamp = rc.stamp_from_nanoseconds(stamp(step + ahead))
        elif kind == "prediction_wildly_old":
            msg = prediction_message(step - 2 * N - 1, names)
        elif kind == "prediction_extra_joint":  # allowed: columns are found by name (right values)
            msg.joint_names = list(msg.joint_names) + ["extra.x"]
            for p in msg.points:
                p.positions = list(p.positions) + [123.0]
        else:  # extra points beyond the horizon are allowed (the first n rows are the same)
            msg = prediction_message(base, names, points=N + 1 + points)
        f.prediction(msg)
    return kind, feed


@st.composite
def bad_task_state(draw) -> BadInput:
    kind = draw(st.sampled_from(["task_state_non_finite_reward", "task_state_no_reward", "task_state_future",
                                 "task_state_mismatched_arrays"]))
    bad_value = draw(NON_FINITE)
    ahead = draw(st.integers(JUMP_STEPS + 1, 10 ** 8))

    def feed(rt: MonitorRuntime, f: Feeder, step: int, newest: int) -> None:
        if kind == "task_state_non_finite_reward":
            f.task_state(task_state(step, bad_value))
        elif kind == "task_state_no_reward":
            f.task_state(task_state(step, with_reward=False))
        elif kind == "task_state_future":
            f.task_state(task_state(step + ahead))
        else:
            msg = task_state(step)
            msg.position = [0.0, 1.0]
            f.task_state(msg)
    return kind, feed


ALLOWED = {"prediction_extra_joint", "prediction_extra_points"}  # valid variants: used, not dropped
BAD = st.one_of(bad_state(), bad_prediction(), bad_task_state())


@SETTINGS
@given(plan=st.lists(st.lists(BAD, max_size=2), min_size=STEPS, max_size=STEPS),
       positions=st.lists(st.integers(0, 2), min_size=STEPS, max_size=STEPS))
def test_monitor_runtime_drops_and_counts_bad_input_and_judges_the_rest(plan, positions):
    rt = MonitorRuntime(monitor_params_from_dict(PARAMS), CFG)
    f = Feeder(rt)
    for k, (bads, where) in enumerate(zip(plan, positions)):
        step = START + k
        # where: 0 = before the state, 1 = after the state, 2 = after the prediction (none before
        # the first state: a "duplicate" of nothing would be the flight's first state)
        if where == 0 and k > 0:
            feed_bad(rt, f, bads, step, step - 1)
        result = f.state(stamp(step), *readings(step))
        assert result is not None and result.step == step
        if k >= WARMUP:
            assert result.score is not None and result.score < SCORE_ZERO, (k, result)
        if where == 1 or (where == 0 and k == 0):
            feed_bad(rt, f, bads, step, step)
        f.prediction(prediction_message(step, rt.names))
        if where == 2:
            feed_bad(rt, f, bads, step, step)
        f.task_state(task_state(step))
    assert not rt.tripped, rt.trip_reason
    assert rt.counters.new_flights == 0 and rt.counters.stamp_jumps == 0


def feed_bad(rt: MonitorRuntime, f: Feeder, bads: List[BadInput], step: int, newest: int) -> None:
    for kind, feed in bads:
        GENERATED[kind] += 1
        before = drops(rt)
        feed(rt, f, step, newest)
        if kind not in ALLOWED:
            assert drops(rt) > before, f"{kind} at step {step} was not counted"


# ------------------------------------------------------------------------ stale never fails open
@SETTINGS
@given(values=st.lists(NON_FINITE, min_size=1, max_size=5), stamps=st.lists(st.integers(-10 ** 12, 10 ** 12),
                                                                              min_size=40, max_size=80))
def test_a_sensor_sending_only_invalid_states_trips_stale_whatever_their_stamps(values, stamps):
    """After a judged flight, only invalid states arrive at the control rate (any stamps: glitchy,
    frozen, far off) while the node clock runs and the node polls: the verdict is never OK, and the
    stop trips "stale" once ``stale_trip_s`` of node-clock time has passed without a valid state.
    (The stale clock of the invalid states' own stamps never jumps: a glitch cannot trip it early.)"""
    rt = MonitorRuntime(monitor_params_from_dict(PARAMS), CFG)
    f = Feeder(rt)
    for step in range(START, START + WARMUP + 2):
        f.state(stamp(step), *readings(step), now_s=stamp(step) / 1e9)
        f.prediction(prediction_message(step, rt.names))
    last_valid_s = stamp(START + WARMUP + 1) / 1e9
    limit = rt.params.decision.stale_trip_s
    for i, s in enumerate(stamps):
        now_s = last_valid_s + (i + 1) / CFG.control_hz
        odom, imu = readings(START)
        bad = np.array(odom.position)
        bad[i % 3] = values[i % len(values)]
        res = f.state(abs(s), _with(odom, "position", bad), imu, now_s=now_s)
        assert res.verdict is not None and res.verdict.state.name in ("STALE", "ERROR"), res
        verdict, _, _ = rt.poll_stop(now_s, now_s)
        assert verdict.state.name in ("STALE", "ERROR"), verdict
        if now_s - last_valid_s > limit + 1e-9:
            assert rt.tripped and "stale" in rt.trip_reason, (i, now_s - last_valid_s, rt.trip_reason)
    GENERATED["stale_only_invalid_states"] += len(stamps)


# ------------------------------------------------------------------------------- stamp order
@SETTINGS
@given(glitches=st.lists(st.tuples(st.integers(0, 40), st.integers(-10 ** 12, 10 ** 12)), max_size=30))
def test_stamp_order_never_adopts_an_isolated_glitch(glitches):
    """A steady stream with glitch stamps inserted (at most two between stream stamps): the stream
    is never left, and every glitch far from it is SUSPECT."""
    jump = 10 ** 9
    order = StampOrder(jump, 3)
    at = collections.defaultdict(list)
    for k, g in glitches:
        if len(at[k]) < 2:
            at[k].append(g)
    period = 33_333_333
    for k in range(41):
        s = 5 * jump + k * period
        assert order.classify(s) == StampOrder.NEW
        for g in at[k]:
            kind = order.classify(g)
            if abs(g - s) > jump and g > jump:
                assert kind == StampOrder.SUSPECT, (g, s, kind)
            elif g <= jump:
                assert kind == StampOrder.RESTART  # back at the start of time: a restart by the convention
                order.classify(s)  # the stream comes back: a confirmed backward... see below
                order.last = s     # (a restart is believed at once; put the stream back for the test)
        GENERATED["stamp_glitch"] += len(at[k])


def test_stamp_order_believes_a_confirmed_jump_and_a_restart():
    order = StampOrder(10 ** 9, 3)
    for s in (5e9, 5.1e9):
        assert order.classify(int(s)) == StampOrder.NEW
    assert [order.classify(int(s)) for s in (50e9, 50.1e9, 50.2e9)] == ["suspect", "suspect", "jump"]
    assert [order.classify(int(s)) for s in (20e9, 20.1e9, 20.2e9)] == ["suspect", "suspect", "restart"]
    assert order.classify(int(20.2e9)) == "duplicate" and order.classify(int(20.1e9)) == "out_of_order"
    assert order.classify(0) == "restart"


# ---------------------------------------------------------------------------------- decoders
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-3, 3).map(float))
FINITE = st.floats(-1e3, 1e3)
NAME_POOL = ("position.x", "position.y", "velocity.x", wf.REWARD_NAME, "other", "")


@st.composite
def corrupted(draw, size: int, unit_quaternions: Tuple[slice, ...] = ()) -> np.ndarray:
    """``size`` plausible values (unit quaternions where asked), often with a few replaced by
    anything (NaN, inf, huge, zero): both the accept and the refuse paths get exercised."""
    v = np.array(draw(st.lists(FINITE, min_size=size, max_size=size)))
    for q in unit_quaternions:
        norm = np.linalg.norm(v[q])
        v[q] = v[q] / norm if norm > 1e-6 else np.array([0.0, 0.0, 0.0, 1.0])
    for index, value in draw(st.lists(st.tuples(st.integers(0, size - 1), st.one_of(NON_FINITE, FLOATS)),
                                      max_size=2)):
        v[index] = value
    return v


@st.composite
def trajectories(draw) -> JointTrajectory:
    """Often a valid prediction of horizon 3 (maybe with one cell replaced by anything), else any
    names from a pool, any rows and any times."""
    if draw(st.booleans()):
        names = ["position.x", "position.y", wf.REWARD_NAME]
        rows = [list(draw(corrupted(3))) for _ in range(draw(st.integers(3, 5)))]
        times = [(i + 1) * 10 ** 8 for i in range(len(rows))]
    else:
        names = draw(st.lists(st.sampled_from(NAME_POOL), max_size=6))
        rows = draw(st.lists(st.lists(FLOATS, max_size=7), max_size=5))
        times = draw(st.lists(st.integers(0, 3 * 10 ** 8), min_size=len(rows), max_size=len(rows)))
    msg = JointTrajectory(joint_names=names)
    for row, t in zip(rows, times):
        msg.points.append(JointTrajectoryPoint(positions=[float(v) for v in row],
                                               time_from_start=Duration(sec=t // 10 ** 9, nanosec=t % 10 ** 9)))
    return msg


@SETTINGS
@given(msg=trajectories())
def test_prediction_decoder_returns_finite_arrays_or_raises_prediction_error(msg):
    decoder = wf.PredictionDecoder(("position.x", "position.y"), 3, 1e8, 0.25)
    try:
        obs, reward = decoder.decode(msg)
    except wf.PredictionError:
        GENERATED["decoder_refused"] += 1
        return
    GENERATED["decoder_accepted"] += 1
    assert obs.shape == (3, 2) and np.all(np.isfinite(obs))
    assert reward is None or (reward.shape == (3,) and np.all(np.isfinite(reward)))


@SETTINGS
@given(names=st.one_of(st.just([wf.REWARD_NAME, "other"]), st.lists(st.sampled_from(NAME_POOL), max_size=5)),
       values=st.one_of(st.lists(FINITE, min_size=2, max_size=2), st.lists(FLOATS, max_size=5)))
def test_task_state_reward_is_finite_or_refused(names, values):
    try:
        reward = wf.reward_from_task_state(JointState(name=names, position=values))
    except wf.WireFormatError:
        GENERATED["reward_decoder_refused"] += 1
        return
    GENERATED["reward_decoder_accepted"] += 1
    assert math.isfinite(reward)


@SETTINGS
@given(v=corrupted(6), unused_zero=st.booleans())
def test_command_is_finite_or_refused(v, unused_zero):
    msg = TwistStamped()
    t = msg.twist
    if unused_zero:
        v[3:5] = 0.0
    t.angular.x, t.angular.y, t.angular.z, t.linear.x, t.linear.y, t.linear.z = (float(x) for x in v)
    try:
        command = rc.twist_to_command(msg)
    except rc.CommandError:
        GENERATED["command_refused"] += 1
        return
    GENERATED["command_accepted"] += 1
    assert command.shape == (4,) and np.all(np.isfinite(command))


@SETTINGS
@given(v=corrupted(23, (slice(3, 7), slice(13, 17))), forced=st.one_of(st.none(), st.tuples(
    st.integers(0, 22), NON_FINITE), st.tuples(st.integers(3, 6), st.floats(0.0, 10.0))))
def test_readings_give_a_finite_state_or_a_value_error(v, forced):
    """``forced``: nothing, a non-finite value anywhere, or an odometry quaternion entry set to
    anything in [0, 10] (mostly not unit any more)."""
    if forced is not None:
        v[forced[0]] = forced[1]
    odom = OdometryReading(position=v[0:3], orientation=v[3:7], body_velocity=v[7:10], angular_velocity=v[10:13])
    imu = ImuReading(orientation=v[13:17], angular_velocity=v[17:20], specific_force=v[20:23])
    try:
        state = sensed_state(odom, imu, CFG.gravity, 0.0)
    except ValueError:
        GENERATED["readings_refused"] += 1
        return
    GENERATED["readings_accepted"] += 1
    for name in ("position", "orientation", "linear_velocity", "linear_acceleration", "angular_velocity"):
        assert np.all(np.isfinite(getattr(state, name))), name


def test_frame_ids_are_checked():
    frames = rc.StateFrames()
    odom = rc.Odometry()
    odom.header.frame_id, odom.child_frame_id = "odom", "base_link"
    assert frames.odometry_problem(odom) is None
    odom.header.frame_id = "map"
    assert "header.frame_id is 'map'" in frames.odometry_problem(odom)
    odom.header.frame_id, odom.child_frame_id = "odom", "imu_link"
    assert "child_frame_id is 'imu_link'" in frames.odometry_problem(odom)
    imu = rc.Imu()
    imu.header.frame_id = ""
    assert "imu header.frame_id is ''" in frames.imu_problem(imu)


# ---------------------------------------------------------------------------------- the count
def test_zz_every_kind_of_bad_input_was_generated():
    """Runs last in this module (pytest keeps file order): the counts of the fuzz above."""
    if not GENERATED:
        pytest.skip("the fuzz tests did not run in this session (selected alone)")
    print("\nbad inputs generated per kind:")
    for kind, count in sorted(GENERATED.items()):
        print(f"  {kind:34s} {count}")
    monitor_kinds = [k for k in GENERATED if k.startswith(("state_", "prediction_", "task_state_"))
                     and not k.endswith(("_accepted", "_refused"))]
    assert len(monitor_kinds) >= 22, sorted(GENERATED)
    thin = {k: GENERATED[k] for k in monitor_kinds if GENERATED[k] < MIN_PER_KIND}
    assert not thin, f"kinds generated fewer than {MIN_PER_KIND} times: {thin}"
    for decoder in ("decoder", "reward_decoder", "command", "readings"):  # both paths exercised
        assert GENERATED[f"{decoder}_accepted"] >= 5 and GENERATED[f"{decoder}_refused"] >= 5, decoder


def test_readings_fast_finiteness_test_names_the_field_and_passes_huge_finite_values():
    """check_readings tests all fields with one sum of dot products first; a NaN anywhere is still
    named by field and index, and huge finite values (whose squares overflow) still pass."""
    from wm_monitor.task.sensed_state import ImuReading, OdometryReading, check_readings

    def readings(**bad):
        odom = dict(position=np.array([1e200, 0.0, 1.0]), orientation=np.array([0.0, 0.0, 0.0, 1.0]),
                    body_velocity=np.zeros(3), angular_velocity=np.zeros(3))
        imu = dict(orientation=np.zeros(4), angular_velocity=np.zeros(3), specific_force=np.array([0.0, 0.0, 9.81]))
        for key, value in bad.items():
            (odom if key.startswith("odometry_") else imu)[key.split("_", 1)[1]] = value
        return OdometryReading(**odom), ImuReading(**imu)

    check_readings(*readings())
    with pytest.raises(ValueError, match=r"imu\.specific_force has non-finite element\(s\) at index \[2\]"):
        check_readings(*readings(imu_specific_force=np.array([0.0, 0.0, np.nan])))
    with pytest.raises(ValueError, match=r"odometry\.body_velocity has non-finite element\(s\) at index \[0\]"):
        check_readings(*readings(odometry_body_velocity=np.array([np.inf, 0.0, 0.0])))
    with pytest.raises(ValueError, match="not a unit quaternion"):
        check_readings(*readings(odometry_orientation=np.array([0.0, 0.0, 0.0, 1.1])))
