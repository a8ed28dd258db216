"""A tlog (``link.TlogWriter``; QGroundControl and MAVProxy write the same format) back into the
states and commands of a flight, through the bridge's own telemetry path (no rclpy).

    flight = read_flight("flight.tlog", StepAssembler(...), clock="vehicle", vehicle=(1, 1))

What the bridge did live, offline: every message from the vehicle (``vehicle`` = system, component)
goes through ``telemetry.StepAssembler`` in record order, received at its record time (``clock:
system``: the tlog's timestamp is the bridge's wall clock when it read the message, its node clock on a
companion computer) or at its own vehicle time (``clock: vehicle``, the lock-step sim vehicle). So
the states, their steps and stamps are the ones the bridge published, as far as the receive times
are the recorded ones (the live bridge read its node clock once per poll, the tlog the wall clock per
message: microseconds apart; a sample that close to a step boundary could land on the other side).

Commands: each SET_ATTITUDE_TARGET the bridge sent carries in ``time_boot_ms`` the vehicle time of the
pose sample of the state it answers (``bridge.MavlinkBridgeCore.command``): matched to that state,
turned back into the suite's command (FLU body rates (p, -q, -r) and thrust). These are the float32
values the vehicle flew; the live world model had the policy's float64 ``/command``. Commands the
bridge did not forward (before the monitor's heartbeat, after a stop) are not in a tlog.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Tuple, Union

import numpy as np

from wm_monitor.common import frames
from wm_monitor.common.units import NANOSECONDS_PER_SECOND
from wm_monitor.mavlink.link import read_tlog
from wm_monitor.mavlink.telemetry import CLOCK_VEHICLE, CLOCKS, NS_PER_MS, AssembledState, StepAssembler

MS_MASK = 0xFFFFFFFF
"""time_boot_ms is a uint32 (the bridge masks the vehicle time it sends back)."""


class TlogError(ValueError):
    """A tlog that cannot be read as a flight; the message says what is wrong."""


@dataclass
class TlogFlight:
    """The flight in a tlog: states in step order, the command answering each state (by stamp)."""

    path: str
    states: List[AssembledState]
    commands: Dict[int, np.ndarray] = field(default_factory=dict)
    messages: int = 0
    message_types: Dict[str, int] = field(default_factory=dict)
    unmatched_setpoints: int = 0


def read_flight(path: Union[str, Path], assembler: StepAssembler, clock: str,
                vehicle: Tuple[int, int]) -> TlogFlight:
    """Decode a tlog (module docstring). TlogError: unreadable, or no state at all."""
    if clock not in CLOCKS:
        raise TlogError(f"clock: must be one of {', '.join(CLOCKS)}, got {clock!r}")
    if not Path(path).is_file():
        raise TlogError(f"no tlog at {str(path)!r}")
    try:
        messages = read_tlog(path)
    except (OSError, ValueError, EOFError) as exc:
        raise TlogError(f"tlog {str(path)!r} cannot be read: {exc}") from None
    flight = TlogFlight(str(path), [])
    setpoints: List[Tuple[int, np.ndarray]] = []
    for msg in messages:
        kind = msg.get_type()
        flight.messages += 1
        flight.message_types[kind] = flight.message_types.get(kind, 0) + 1
        if kind == "SET_ATTITUDE_TARGET":
            rates = frames.frd_to_flu([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
            setpoints.append((int(msg.time_boot_ms), np.array([*rates, msg.thrust], dtype=np.float64)))
            continue
        if (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(vehicle):
            continue
        rx_ns = None if clock == CLOCK_VEHICLE else int(round(msg._timestamp * NANOSECONDS_PER_SECOND))
        state = assembler.add_message(msg, rx_ns)
        if state is not None:
            flight.states.append(state)
    if not flight.states:
        raise TlogError(f"tlog {str(path)!r} holds no vehicle state from system/component {vehicle[0]}/{vehicle[1]} "
                        f"({', '.join(assembler.messages)}; message types in it: {sorted(flight.message_types)})")
    by_pose_ms: Dict[int, int] = {}
    for state in flight.states:
        by_pose_ms.setdefault((state.vehicle_pose_ns // NS_PER_MS) & MS_MASK, state.stamp_ns)
    for pose_ms, command in setpoints:
        stamp = by_pose_ms.get(pose_ms)
        if stamp is None:
            flight.unmatched_setpoints += 1
        else:
            flight.commands.setdefault(stamp, command)
    return flight


__all__ = ["TlogError", "TlogFlight", "read_flight"]
