"""The altimeter's zero, set at the start's first frame.

The paper's altimeter reads eta = p_z, the height above the floor (Eq. 27); the project's simulator
sends it so. A real autopilot's HIGHRES_IMU ``pressure_alt`` is the barometer's altitude above sea
level (PX4 v1.17 at a home 488 m up reads about 488 m on the floor). An altimeter more than
``ALTIMETER_TOLERANCE_M`` from the vehicle's height at the start reads from another zero, the
difference is its offset for the flight, and every later altitude is taken less it (the autopilots
zero their own barometers the same way, on the ground). The height at the start is the floor's
(z = 0 in the lab) for a disarmed vehicle, which no autopilot flies; the camera's fix places an
armed one (``position_from_camera``), whose height from the ball's apparent size is rough (about
0.2 m at 1x noise from 4 m, 0.4 m at 2x): judged against it, a vehicle on the floor was zeroed
from a fix 1 m off in 2 of 50 3-Window flights at 2x noise, and the filter diverged.
"""

from __future__ import annotations

from companion.mavlink.measurements import Streams
from companion.models.quadrotor import QuadrotorParams, position_from_camera

# An altimeter this close to the camera's height reads from the floor (the camera's and the
# barometer's noise at the missions' highest noise stay well inside it); further, from another zero
ALTIMETER_TOLERANCE_M = 1.0


def altimeter_offset_m(streams: Streams, params: QuadrotorParams) -> float:
    """What the altimeter reads above the vehicle's height at the start (m: the floor's for a
    disarmed vehicle, the camera's fix's for an armed one), or 0.0 when it agrees within
    ``ALTIMETER_TOLERANCE_M`` or there is no altimeter (or, armed, no camera)."""
    altitude_m, camera = streams.imu.altitude_m, streams.camera
    if altitude_m is None:
        return 0.0
    if not streams.status.armed:
        height_m = 0.0  # disarmed: on the floor
    elif camera is None:
        return 0.0
    else:
        height_m = float(position_from_camera(camera.b, camera.rho_rad, params)[2])
    offset = altitude_m - height_m
    return offset if abs(offset) > ALTIMETER_TOLERANCE_M else 0.0
