"""An independent MAVLink implementation (MAVSDK, C++, from the pinned ``mavsdk`` wheel) connects to
``sim_vehicle`` over UDP on loopback, reads its telemetry and lands it: the vehicle speaks MAVLink
as a third party understands it, not only as our own bridge does."""
import asyncio
import socket
import subprocess

import pytest

from wm_monitor.tools.launching import find_executable

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync  # noqa: E402

CONNECT_S = 20.0
LAND_S = 30.0
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594  # config/sim_vehicle.yaml
START_HEIGHT_M = 1.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def first(generator, condition, timeout_s):
    async def wait():
        async for item in generator:
            if condition(item):
                return item
    return await asyncio.wait_for(wait(), timeout_s)


async def fly(port: int) -> dict:
    config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    drone = mavsdk.Mavsdk(config)
    try:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=CONNECT_S)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        position = await first(telemetry.subscribe_position(), lambda p: True, CONNECT_S)
        armed = await first(telemetry.subscribe_armed(), lambda a: True, CONNECT_S)
        await action.land()  # MAV_CMD_NAV_LAND, waits for the vehicle's COMMAND_ACK
        landed = await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, LAND_S)
        disarmed = await first(telemetry.subscribe_armed(), lambda a: not a, LAND_S)
        return {"position": position, "armed": armed, "landed": landed, "disarmed": disarmed}
    finally:
        drone.destroy()


def test_mavsdk_connects_reads_telemetry_and_lands_the_sim_vehicle(built_workspace, tmp_path):
    port = free_udp_port()
    log_path = tmp_path / "sim_vehicle.log"
    with open(log_path, "w") as log:
        vehicle = subprocess.Popen([find_executable("sim_vehicle"), "--connection", f"udpout:127.0.0.1:{port}"],
                                   stdout=log, stderr=subprocess.STDOUT)
        try:
            result = asyncio.run(fly(port))
        finally:
            vehicle.terminate()
            vehicle.wait(10)
    p = result["position"]
    assert p.latitude_deg == pytest.approx(HOME_LAT_DEG, abs=1e-5)
    assert p.longitude_deg == pytest.approx(HOME_LON_DEG, abs=1e-5)
    assert p.relative_altitude_m == pytest.approx(START_HEIGHT_M, abs=0.3)
    assert result["armed"] is True and result["disarmed"] is False
    out = log_path.read_text()
    assert "landing (MAV_CMD_NAV_LAND)" in out and "landed, disarmed" in out, out[-2000:]
