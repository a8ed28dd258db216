"""The bridge's core and the sim vehicle through real UDP sockets on loopback (no ROS).

Both sides are driven from this thread on one simulated clock (a control step per round), so the
tests are deterministic and take no wall time beyond the work: the bytes still go through the
kernel's UDP stack, as between two processes.
"""
import socket

import numpy as np
import pytest

from sim_bridge.mavlink_vehicle import Mode, SimVehicle, SimVehicleConfig
from sim_bridge.quadcopter import SimConfig
from wm_monitor.mavlink.bridge import STALE, MavlinkBridgeConfig, MavlinkBridgeCore
from wm_monitor.mavlink.ladder import LadderConfig, Rung
from wm_monitor.mavlink.link import mavlink, read_tlog
from wm_monitor.mavlink.telemetry import decode, step_stamp_ns
from wm_monitor.runtime.stamps import step_from_stamp
from wm_monitor.task.sensed_state import readings_from_vehicle

HZ = 30
PERIOD_NS = 10**9 // HZ
T0_NS = 1_700_000_000 * 10**9  # the bridge's clock: a system clock, far from the vehicle's boot time
FLOAT32_RTOL = 1e-6
MONITOR_STAMP_TOLERANCE = 0.01  # MonitorNodeConfig.stamp_tolerance (periods)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    """A core (udpin) and a sim vehicle (udpout to it), one round per control step."""

    def __init__(self, tmp_path, vehicle=None, bridge=None, ladder=None, faults=None):
        port = free_udp_port()
        self.bridge_tlog = tmp_path / "bridge.tlog"
        settings = {"require_monitor": False, "request_offboard": True, **(bridge or {})}
        cfg = MavlinkBridgeConfig(connection=f"udpin:127.0.0.1:{port}", tlog_path=str(self.bridge_tlog), **settings)
        self.core = MavlinkBridgeCore(cfg, LadderConfig(**(ladder or {})))
        self.vehicle = SimVehicle(SimVehicleConfig(connection=f"udpout:127.0.0.1:{port}", **(vehicle or {})),
                                  SimConfig(seed=0), faults=faults, log=lambda text: None)
        self.now_ns = T0_NS
        self.states = []
        self.events = []
        self.policy = None

    def round(self, step_vehicle=True):
        self.vehicle.service(self.now_ns / 1e9)
        self._bridge()
        if step_vehicle:
            self.vehicle.step()
        self.now_ns += PERIOD_NS
        self._bridge()

    def _bridge(self):
        self.events += self.core.tick(self.now_ns)
        for _ in range(3):  # what the kernel has queued (a few datagrams may still be on their way)
            states, events = self.core.poll(self.now_ns)
            self.events += events
            self.states += states
            for state in states:
                if self.policy is not None:
                    self.core.command(state.stamp_ns, self.policy(state), self.now_ns)
        self.vehicle.service(self.now_ns / 1e9)

    def run(self, rounds, **kw):
        for _ in range(rounds):
            self.round(**kw)

    def close(self):
        self.core.close()
        self.vehicle.close()


@pytest.fixture
def rig(tmp_path):
    rigs = []

    def make(**kw):
        r = Rig(tmp_path, **kw)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


def hover(rig):
    return lambda state: np.array([0.0, 0.0, 0.0, rig.vehicle.sim.hover_thrust])


def test_telemetry_becomes_one_state_per_step_on_the_grid_with_the_sims_values(rig):
    r = rig()
    truth = {}
    for _ in range(60):
        truth[r.vehicle.sim.state.step] = r.vehicle.sim.state
        r.round()
        truth[r.vehicle.sim.state.step] = r.vehicle.sim.state
    assert r.core.assembler.counters.states >= 50
    steps = [s.step for s in r.states]
    assert steps == list(range(steps[0], steps[0] + len(steps))), "a step was lost or repeated"
    for s in r.states:
        assert s.stamp_ns == step_stamp_ns(s.step, HZ) and abs(s.stamp_ns * HZ - s.step * 10**9) <= HZ / 2
        assert step_from_stamp(s.stamp_ns, 1e9 / HZ, MONITOR_STAMP_TOLERANCE) == s.step  # the monitor's rule
    # step k of the bridge is sim step k + (a fixed offset): the values are the sim's, through NED/FRD
    # and float32 and back
    offset = None
    for s in r.states:
        vehicle_step = round(s.vehicle_pose_ns * HZ / 1e9)
        offset = s.step - vehicle_step if offset is None else offset
        assert s.step - vehicle_step == offset
        odom, imu = readings_from_vehicle(truth[vehicle_step])
        np.testing.assert_allclose(s.odometry.position, odom.position, rtol=FLOAT32_RTOL, atol=1e-6)
        np.testing.assert_allclose(s.odometry.orientation, odom.orientation * np.sign(odom.orientation[3]),
                                   atol=1e-6)
        np.testing.assert_allclose(s.odometry.body_velocity, odom.body_velocity, atol=1e-6)
        np.testing.assert_allclose(s.odometry.angular_velocity, odom.angular_velocity, atol=1e-6)
        np.testing.assert_allclose(s.imu.specific_force, imu.specific_force, rtol=FLOAT32_RTOL, atol=1e-5)
    assert r.core.assembler.counters.late == 0 and r.core.assembler.counters.incomplete == 0
    assert r.vehicle.intervals["ODOMETRY"] == pytest.approx(1 / 60, rel=1e-3)  # asked by SET_MESSAGE_INTERVAL


def test_attitude_plus_local_position_source_also_makes_states(rig):
    r = rig(bridge={"pose_source": "attitude_position", "imu_source": "highres_imu"})
    r.run(40)
    assert len(r.states) >= 25
    last = r.states[-1]
    np.testing.assert_allclose(last.imu.specific_force, [0.0, 0.0, 9.81], atol=0.5)  # hovering: +g up in FLU


ARDUPILOT_ACC_LSB = 9.80665e-3  # SCALED_IMU / RAW_IMU: 1 milli-g per unit
ARDUPILOT_GYRO_LSB = 1e-3  # 1 mrad/s per unit


@pytest.mark.parametrize("kind", ["SCALED_IMU", "RAW_IMU"])
def test_ardupilot_imu_messages_decode_in_their_units_on_their_clocks(kind):
    # ArduPilot at rest, level: z reads -1 g in FRD (-1000 milli-g); rates p, q, r in mrad/s
    fields = (0, 500, -1000, 100, 200, 300, 0, 0, 0)
    if kind == "SCALED_IMU":
        msg = mavlink.MAVLink_scaled_imu_message(123_456, *fields, 0)
    else:
        msg = mavlink.MAVLink_raw_imu_message(123_456_789, *fields, 0, 0)
    sample = decode(msg)
    # FRD -> FLU: (x, -y, -z); milli-g -> m/s^2 with the standard gravity
    np.testing.assert_allclose(sample.values["specific_force"], [0.0, -4.903325, 9.80665], rtol=1e-12)
    np.testing.assert_allclose(sample.values["angular_velocity"], [0.1, -0.2, -0.3], rtol=1e-12)
    if kind == "SCALED_IMU":
        assert (sample.vehicle_ns, sample.clock) == (123_456 * 10**6, "boot_ms")
    else:
        assert (sample.vehicle_ns, sample.clock) == (123_456_789 * 10**3, "usec")


@pytest.mark.parametrize("imu_source", ["scaled_imu", "raw_imu"])
def test_ardupilot_imu_sources_make_states_with_the_sims_values_to_their_resolution(rig, imu_source):
    # ArduPilot's usual set: ATTITUDE_QUATERNION + LOCAL_POSITION_NED + SCALED_IMU (or RAW_IMU)
    r = rig(bridge={"pose_source": "attitude_position", "imu_source": imu_source})
    truth, incomplete_at_start = {}, None
    for _ in range(60):
        truth[r.vehicle.sim.state.step] = r.vehicle.sim.state
        r.round()
        truth[r.vehicle.sim.state.step] = r.vehicle.sim.state
        if r.states and incomplete_at_start is None:
            incomplete_at_start = r.core.assembler.counters.incomplete
    assert len(r.states) >= 50 and r.vehicle.intervals[imu_source.upper()] is not None
    steps = [s.step for s in r.states]
    assert steps == list(range(steps[0], steps[0] + len(steps))), "a step was lost or repeated"
    for s in r.states:
        _, imu = readings_from_vehicle(truth[round(s.vehicle_pose_ns * HZ / 1e9)])
        # int16 rounding: within half a unit (+ float slack)
        np.testing.assert_allclose(s.imu.specific_force, imu.specific_force, rtol=0, atol=0.5 * ARDUPILOT_ACC_LSB + 1e-9)
        np.testing.assert_allclose(s.imu.angular_velocity, imu.angular_velocity, rtol=0,
                                   atol=0.5 * ARDUPILOT_GYRO_LSB + 1e-9)
    c = r.core.assembler.counters
    # the IMU stream starts when its rate request is answered, after the default pose streams: steps
    # before it have no IMU part (incomplete); none after the first state
    assert c.late == 0 and c.non_finite == 0 and c.incomplete == incomplete_at_start


def test_setpoints_are_streamed_offboard_is_entered_and_rates_arrive_as_sent(rig):
    r = rig()
    sent = np.array([0.1, -0.2, 0.3, 0.0])
    sent[3] = r.vehicle.sim.hover_thrust
    r.policy = lambda state: sent
    r.run(45)  # the mode shows in the next 1 Hz heartbeat
    assert r.core.counters.setpoints_sent >= 15 and r.vehicle.counters.setpoints >= 15
    assert r.vehicle.mode == Mode.OFFBOARD and r.core.in_offboard
    np.testing.assert_allclose(r.vehicle._setpoint, sent, rtol=1e-6)  # FLU -> FRD -> FLU, float32


def test_offboard_stream_loss_lands_the_sim_vehicle(rig):
    r = rig(vehicle={"offboard_loss_timeout_s": 0.5})
    r.policy = hover(r)
    r.run(20)
    assert r.vehicle.mode == Mode.OFFBOARD
    r.policy = None
    r.run(20)
    assert r.vehicle.mode == Mode.LAND and r.vehicle.counters.offboard_losses == 1


def test_estop_ladder_land_accepted_descends_and_lands(rig):
    r = rig()
    r.policy = hover(r)
    r.run(15)
    r.events += r.core.emergency_stop("emergency_stop received", r.now_ns)
    r.run(3)
    assert r.core.ladder.rung is Rung.LANDING and r.vehicle.mode == Mode.LAND
    assert r.core.counters.commands_after_stop > 0  # the policy's commands are no longer forwarded
    r.run(200)
    assert r.core.ladder.rung is Rung.LANDED, [e.text for e in r.core.ladder.history]
    texts = [e.text for e in r.events]
    assert any("accepted: landing" in t for t in texts) and any("descending" in t for t in texts)
    assert r.core.ladder.sends == 1  # one LAND, acknowledged at once


def test_estop_ladder_refused_land_escalates_to_termination_when_allowed(rig):
    r = rig(vehicle={"deny_commands": ["MAV_CMD_NAV_LAND"]}, ladder={"allow_termination": True})
    r.policy = hover(r)
    r.run(15)
    r.core.emergency_stop("emergency_stop received", r.now_ns)
    r.run(5)
    assert r.core.ladder.rung is Rung.TERMINATED and r.vehicle.terminated
    assert any("refused (MAV_RESULT_DENIED)" in e.text for e in r.core.ladder.history)


def test_estop_ladder_absent_ack_is_retried_then_without_termination_stays_loudly_unconfirmed(rig):
    r = rig(vehicle={"ignore_commands": ["MAV_CMD_NAV_LAND"]})
    r.policy = hover(r)
    r.run(15)
    r.core.emergency_stop("monitor watchdog", r.now_ns)
    r.run(60)
    ladder = r.core.ladder
    assert ladder.rung is Rung.UNCONFIRMED and not r.vehicle.terminated
    assert ladder.sends >= 3 + 1  # max_attempts, then the periodic re-send
    reports = {d.name: d for d in r.core.diagnostics(r.now_ns)}
    assert reports["mavlink_bridge: emergency stop"].level == 2  # ERROR
    assert any("after 3 attempts" in e.text for e in ladder.history)


def test_estop_ladder_accepted_land_without_descent_escalates(rig):
    r = rig(vehicle={"fake_accept_commands": ["MAV_CMD_NAV_LAND"]}, ladder={"allow_termination": True,
                                                                           "descent_timeout_s": 1.0})
    r.policy = hover(r)
    r.run(15)
    r.core.emergency_stop("emergency_stop received", r.now_ns)
    r.run(45)
    assert r.core.ladder.rung is Rung.TERMINATED and r.vehicle.terminated
    assert any("no descent" in e.text for e in r.core.ladder.history)


def test_autopilot_heartbeat_lost_is_stale_upstream(rig):
    r = rig(bridge={"autopilot_timeout_s": 1.0})
    r.run(10)
    link = {d.name: d for d in r.core.diagnostics(r.now_ns)}["mavlink_bridge: link"]
    assert link.level == 0
    r.vehicle.link.close()  # the autopilot goes silent
    for _ in range(45):
        r.now_ns += PERIOD_NS
        r.events += r.core.tick(r.now_ns)
        r.core.poll(r.now_ns)
    link = {d.name: d for d in r.core.diagnostics(r.now_ns)}["mavlink_bridge: link"]
    assert link.level == STALE and "lost" in link.message
    assert any(e.level == "error" and "heartbeat lost" in e.text for e in r.events)


def test_monitor_watchdog_starts_the_ladder_and_no_setpoint_goes_out_before_the_monitor(rig):
    r = rig(bridge={"require_monitor": True, "monitor_timeout_s": 0.5})
    r.policy = hover(r)
    r.run(10)
    assert r.core.counters.setpoints_sent == 0 and r.core.counters.commands_before_monitor > 0
    r.core.monitor_heartbeat(r.now_ns, r.now_ns)  # the monitor's "ready"
    r.run(5)
    assert r.core.counters.setpoints_sent > 0 and not r.core.ladder.triggered
    r.run(20)  # no more heartbeats while armed and in the air
    assert r.core.ladder.triggered and "monitor watchdog" in r.core.stop_reason


def test_bad_packets_and_garbage_never_crash_and_are_counted(rig):
    r = rig()
    r.run(5)
    port = int(r.core.config.connection.rsplit(":", 1)[1])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for payload in (b"\xfd\x09garbage", b"\x00" * 50, bytes(range(256))):
            s.sendto(payload, ("127.0.0.1", port))
    r.run(5)
    assert r.core.link.bad_packets >= 1
    assert r.core.assembler.counters.states > 0


def test_the_tlog_holds_every_message_and_mavutil_reads_it(rig):
    r = rig()
    r.run(20)
    r.core.link.tlog.flush()
    messages = read_tlog(r.bridge_tlog)
    kinds = {m.get_type() for m in messages}
    assert {"HEARTBEAT", "ODOMETRY", "HIGHRES_IMU", "COMMAND_LONG", "COMMAND_ACK"} <= kinds
    stamps = [m._timestamp for m in messages]
    assert stamps == sorted(stamps) and stamps[0] > 1.6e9  # epoch seconds
    assert len(messages) == r.core.link.tlog.records


def test_vehicle_clock_stamps_are_vehicle_time_and_sync_prediction_holds_each_setpoint(rig):
    r = rig(bridge={"clock": "vehicle", "sync_prediction": True})
    r.policy = hover(r)
    r.run(20)
    assert r.states, "no state"
    for s in r.states:  # clock: vehicle: the stamp is the vehicle's own sample time, on the grid
        assert s.stamp_ns == step_stamp_ns(round(s.vehicle_pose_ns * HZ / 1e9), HZ)
    assert r.core.vehicle_now_ns == r.states[-1].stamp_ns
    assert r.core.counters.setpoints_sent == 0 and r.core.counters.setpoints_held > 0  # no prediction yet
    newest = r.states[-1].stamp_ns
    assert r.core.prediction(newest - PERIOD_NS, r.now_ns) == ""  # an older base does not release it
    assert r.core.prediction(newest, r.now_ns) == "sent"
    assert r.core.counters.setpoints_sent == 1
    assert r.core.prediction(newest, r.now_ns) == ""  # sent once


def test_the_monitor_watchdog_counts_from_the_first_setpoint_not_from_the_ready_heartbeat(rig):
    r = rig(bridge={"require_monitor": True, "monitor_timeout_s": 0.5})
    r.core.monitor_heartbeat(r.now_ns, r.now_ns)  # the monitor's "ready", long before the flight
    r.run(40)  # 1.3 s of states, nobody commands yet
    assert not r.core.ladder.triggered
    r.policy = hover(r)
    r.run(3)  # the policy takes over: 0.1 s unwatched is within the limit
    assert r.core.counters.setpoints_sent > 0 and not r.core.ladder.triggered
    r.run(20)  # and 0.7 s without any heartbeat is not
    assert r.core.ladder.triggered and "monitor watchdog" in r.core.stop_reason


def gate_round(r):
    """One control period of the lock-step vehicle's start gate (``run_lock_step``): its clock
    stands at state 0, which it sends again on every enabled stream."""
    r.vehicle.service(r.now_ns / 1e9)
    r._bridge()
    r.vehicle._emit_all(r.vehicle.sim.state)
    r.now_ns += PERIOD_NS
    r._bridge()


def test_a_lost_answer_to_the_gates_first_state_is_recovered_by_the_first_state_resend(rig):
    r = rig(bridge={"clock": "vehicle", "first_state_resend_s": 1.0})
    for _ in range(10):
        gate_round(r)
    assert len(r.states) == 1, "the gate's re-emissions of state 0 must make one state"
    first = r.states[0]
    s = 10**9  # wall ns: the re-send runs on a wall clock (the vehicle's stands still here)
    assert r.core.first_state_resend(0) is None  # starts the wait
    assert r.core.first_state_resend(s - 1) is None
    assert r.core.first_state_resend(s) is first and r.core.counters.first_state_resends == 1
    assert r.core.first_state_resend(s + 1) is None  # and waits again
    assert r.core.first_state_resend(2 * s) is first and r.core.counters.first_state_resends == 2
    command = hover(r)(first)
    assert r.core.command(first.stamp_ns, command, r.now_ns) == "sent"  # the re-sent state's answer
    assert r.core.command(first.stamp_ns, command, r.now_ns) == "duplicate"  # the same again: taken already
    assert r.core.command(first.stamp_ns, command + 0.01, r.now_ns) == "stale"  # a different one is not
    c = r.core.counters
    assert (c.setpoints_sent, c.commands_duplicate, c.commands_stale) == (1, 1, 1)
    assert r.core.first_state_resend(10 * s) is None, "no re-send once a setpoint went out"
    gate_round(r)
    assert r.vehicle.counters.setpoints == 1


def test_the_first_state_resend_can_be_turned_off_and_stays_off_after_a_stop(rig):
    off = rig(bridge={"clock": "vehicle", "first_state_resend_s": 0.0})
    stopped = rig(bridge={"clock": "vehicle"})
    for r in (off, stopped):
        for _ in range(5):
            gate_round(r)
        assert r.states
    stopped.core.emergency_stop("test", stopped.now_ns)
    for r in (off, stopped):
        assert [r.core.first_state_resend(k * 10**9) for k in range(5)] == [None] * 5
        assert r.core.counters.first_state_resends == 0


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), True])
def test_first_state_resend_s_must_be_a_finite_number_at_least_0(value):
    with pytest.raises(ValueError, match="first_state_resend_s"):
        MavlinkBridgeConfig(first_state_resend_s=value)
