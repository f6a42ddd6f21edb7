"""The altimeter's zero, set at the start's camera fix.

The paper's altimeter reads eta = p_z, the height above the floor (Eq. 27); the project's simulator
sends it so. A real autopilot's HIGHRES_IMU ``pressure_alt`` is the barometer's altitude above sea
level (PX4 v1.17 at a home 488 m up reads about 488 m on the floor). At the first fix the camera
places the vehicle (``position_from_camera``); an altimeter more than ``ALTIMETER_TOLERANCE_M`` from
that height reads from another zero, the difference is its offset for the flight, and every later
altitude is taken less it (the autopilots zero their own barometers the same way, on the ground).
"""

from __future__ import annotations

from companion.mavlink.measurements import Streams
from companion.models.quadrotor import QuadrotorParams, position_from_camera

# An altimeter this close to the camera's height reads from the floor (the camera's and the
# barometer's noise at the missions' highest noise stay well inside it); further, from another zero
ALTIMETER_TOLERANCE_M = 1.0


def altimeter_offset_m(streams: Streams, params: QuadrotorParams) -> float:
    """What the altimeter reads above the camera's height at the start's fix (m), or 0.0 when it
    agrees within ``ALTIMETER_TOLERANCE_M`` or there is no altimeter or camera."""
    altitude_m, camera = streams.imu.altitude_m, streams.camera
    if altitude_m is None or camera is None:
        return 0.0
    offset = altitude_m - float(position_from_camera(camera.b, camera.rho_rad, params)[2])
    return offset if abs(offset) > ALTIMETER_TOLERANCE_M else 0.0
