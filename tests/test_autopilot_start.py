"""What the companion needs from a real autopilot before it flies: the streams it must ask for
(ArduPilot sends none unasked), the autopilot's hover thrust as the thrust scale, and what the
autopilot will do if the companion stops (its own failsafe parameters). Against the simulator's
ArduPilot personality, which is quiet until asked as ArduCopter 4.6.2 is, over real UDP."""

from __future__ import annotations

import pytest
from commanding import result_of
from pymavlink.dialects.v20 import common as mavlink2
from serving import served

from companion.link import LinkConfig, VehicleLink
from companion.mavlink import streams
from companion.mavlink.autopilots import ARDUPILOT, PX4
from companion.models import quadrotor as quad
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer


def _ardupilot() -> SimVehicleServer:
    sim = QuadrotorSim(quad.QuadrotorParams(), None, PhysicsConfig(seed=1))
    return SimVehicleServer(
        sim, ServerConfig(port=0, lockstep=True, lockstep_wait_s=0.2, autopilot="ardupilot")
    )


def test_missing_streams_are_asked_for_by_interval_then_by_data_stream_and_again():
    asker = streams.StreamAsker(heard_s=10.0)
    missing = [streams.ATTITUDE, streams.HIGHRES_IMU]
    assert asker.due(10.5, missing) == ([], [])  # the autopilot may still be starting its streams
    assert asker.due(11.0, missing) == (missing, [])  # SET_MESSAGE_INTERVAL, each
    assert asker.due(12.0, missing) == ([], [])
    groups = sorted({mavlink2.MAV_DATA_STREAM_EXTRA1, mavlink2.MAV_DATA_STREAM_RAW_SENSORS})
    assert asker.due(13.0, missing) == ([], groups)  # then REQUEST_DATA_STREAM, once
    assert asker.due(13.5, missing) == ([], [])
    assert asker.due(14.0, missing) == (missing, groups)  # and both again while they miss
    assert asker.due(20.0, []) == ([], [])  # all here: nothing more


@pytest.mark.slow
def test_the_link_asks_a_quiet_autopilot_for_its_streams_and_reads_its_parameters():
    with served(_ardupilot()) as server:
        with VehicleLink(LinkConfig(vehicle_port=server.address[1])) as link:
            got = link.connect(10.0)  # without asking: LinkTimeout (no ATTITUDE, HIGHRES_IMU)
            assert got.status.dialect is ARDUPILOT and got.imu is not None and got.attitude is not None
            values = link.read_params(("MOT_THST_HOVER", "GUID_TIMEOUT", "FS_GCS_ENABLE", "NO_SUCH_PARAM"))
    assert values["MOT_THST_HOVER"] == pytest.approx(0.5) and values["GUID_TIMEOUT"] == pytest.approx(3.0)
    assert values["FS_GCS_ENABLE"] == 5 and "NO_SUCH_PARAM" not in values  # left out, not waited for


@pytest.mark.slow
def test_the_simulated_ardupilot_never_sends_odometry():
    """ArduPilot only receives ODOMETRY: asked for it, it refuses, as the real firmware does."""
    with served(_ardupilot()) as server:
        with VehicleLink(LinkConfig(vehicle_port=server.address[1])) as link:
            link.connect(10.0)
            refused, _ = result_of(link, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 331.0, 33333.0)
    assert refused.result == mavlink2.MAV_RESULT_DENIED


@pytest.mark.parametrize(
    "dialect, values, risky, says",
    [
        (PX4, {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2}, False, "1 s after the last"),
        (PX4, {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 0}, True, "else for disabled"),
        (ARDUPILOT, {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0}, True, "no ground-station failsafe"),
        (ARDUPILOT, {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 1}, False, "FS_GCS_ENABLE 1"),
        (ARDUPILOT, {}, True, "FS_GCS_ENABLE unknown"),
    ],
)
def test_what_the_autopilot_does_when_the_companion_stops_is_said_from_its_parameters(
    dialect, values, risky, says
):
    """PX4 v1.17 (measured): with no RC its offboard loss ends in NAV_RCL_ACT's action; ArduCopter's
    default FS_GCS_ENABLE 0 leaves a vehicle hovering once GUID_TIMEOUT has levelled it."""
    text, flagged = dialect.describe_loss(values)
    assert flagged is risky and says in text
