"""PX4's simulator interface (``simulator_mavlink``): the physics behind it, in lock-step.

PX4 SITL with a simulator airframe (10016_none_iris) connects as a TCP client to its simulator on
port 4560 + instance and speaks MAVLink there (PX4's ``SimulatorMavlink.cpp``, as Gazebo Classic
and jMAVSim answer it):

    in   HIL_SENSOR             every physics step (here 300 Hz): accel m/s^2 and gyro rad/s body
                                FRD, mag gauss body FRD, abs_pressure hPa, pressure_alt m,
                                temperature degC, fields_updated their bits; id 0, whose
                                time_usec IS PX4's clock (lock-step: it advances by nothing else)
         HIL_GPS                10 Hz: lat, lon 1e-7 deg, alt mm AMSL, eph/epv cm, velocities cm/s NED
         HIL_STATE_QUATERNION   50 Hz: the true state, PX4's ground-truth topics (never flown on)
    out  HIL_ACTUATOR_CONTROLS  one per HIL_SENSOR once its control loop runs: controls[i] in 0..1
                                for motor i+1 (PWM_MAIN_FUNCi = 101 + i: rotor CA_ROTORi), all zero
                                disarmed

PX4 never needs a HEARTBEAT from its simulator (``handle_message`` reads none): it sends one itself
on connecting, then waits for sensor data. The bridge answers as the Gazebo plugin does in
lock-step: until PX4's first HIL_ACTUATOR_CONTROLS it paces the sensors at real time (PX4 is still
starting its modules); from then on, each step waits for the controls that answer the last
HIL_SENSOR, so the physics and PX4 run as one clock at whatever speed the machine allows.

The rotors are told to PX4 as they are (:func:`rotor_parameters`: CA_ROTORi from rotorpy's rotor
i+1), so control i drives rotorpy rotor i+1 and PX4's allocation knows the real geometry and spins;
the thrust is linear in the control (PX4's THR_MDL_FAC 0), omega^2 between the rotor's limits.

Sensors: the IMU is the project's (true specific force, rates, the field, with its noise at the
run's noise scale: :meth:`RotorpySim._sample_imu`), the field the site's as PX4's world magnetic
model has it (``HOME_FIELD_NED_GAUSS``); baro from the ISA atmosphere at the true altitude; GPS exact,
stated at 0.3 m / 0.4 m.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.ids import VEHICLE_SYSTEM_ID
from sim_vehicle.firmware.bridge import MAX_SELECT_S, BridgeSummary, PhysicsBridge
from sim_vehicle.firmware.jsonlink import ned_frd_quaternion
from sim_vehicle.firmware.sidelink import UdpSideLink
from sim_vehicle.link import PacketCounters, Source, new_mavlink, parse_counted
from sim_vehicle.physics.rotorpy_backend import RotorpySim

SIMULATOR_COMPONENT_ID = 51  # the simulator's MAVLink component (simulator_mavlink reads any)
# HIL_SENSOR fields_updated: accel (bits 0-2), gyro (3-5), mag (6-8), abs_pressure (9),
# pressure_alt (11), temperature (12); not diff_pressure (10): no airspeed sensor
FIELDS_UPDATED = 0x7 | 0x38 | 0x1C0 | 0x200 | 0x800 | 0x1000
GPS_RATE_HZ = 10.0
STATE_RATE_HZ = 50.0
ANSWER_TIMEOUT_S = 1.0  # wall: a step PX4 never answered goes on with its last controls (counted)
EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH
ARMED_FLAG = 128  # HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG_SAFETY_ARMED
# The simulator's place (lat deg, lon deg, alt m AMSL): a site in Wiltshire, England, where PX4's
# world magnetic model gives the earth field the companion's airframes assume (k_d: 0.2 G north,
# 0.45 G down), as a real vehicle's companion is configured for its site; at sea level: PX4's
# HIGHRES_IMU.pressure_alt is the barometric altitude AMSL, and the companion's camera EKF reads that
# field as the height above the floor (ArduPilot's is relative to its ground), so a home at 489 m
# put its altimeter 489 m off and every camera fix was gated (EKF resets every second, the mission
# never started). At PX4's own SIH home (Zurich: 3.75 deg east, 0.48 G) the model's field is 0.03 G
# off, the magnetometer was gated on the floor (NIS 26-49) and reset the estimate twice a second
DEFAULT_HOME = (51.4, -1.9, 0.0)
# The earth field there as PX4's world magnetic model gives it (gauss, NED): measured, PX4 v1.17's
# SIH at that place resting level (SIH_LOC_LAT0/LON0), HIGHRES_IMU's field turned to NED by ATTITUDE
# (743 samples, 0.0006 G standard error): declination 0.6 deg, inclination 66.1 deg, 0.489 G. EKF2
# checks the field against the model (strength, inclination) and takes the declination from it
HOME_FIELD_NED_GAUSS = (0.1983, 0.0021, 0.4474)


def home_field_enu_gauss() -> tuple[float, float, float]:
    """The site's field in the world's ENU axes (the physics' magnetometer model, ``k_d``)."""
    n, e, d = HOME_FIELD_NED_GAUSS
    return (e, n, -d)


def isa_pressure_hpa(altitude_m: float) -> float:
    """The ISA standard atmosphere's pressure (hPa) at an altitude (m AMSL) in the troposphere."""
    return 1013.25 * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588


def isa_temperature_degc(altitude_m: float) -> float:
    return 15.0 - 0.0065 * altitude_m


def _int16(x: float) -> int:
    return int(max(-32767, min(32767, round(x))))


@dataclass(frozen=True)
class HilConfig:
    """Where the HIL bridge listens and talks; ports are the PX4 instance's."""

    host: str = "127.0.0.1"
    simulator_port: int = 4560  # PX4 connects here (TCP, 4560 + instance)
    payload_port: int = 14280  # PX4's onboard-payload MAVLink link (UDP, 14280 + instance)
    payload_local_port: int = 14030  # ...which answers to this port (14030 + instance)
    truth_port: int | None = None  # UDP: ground truth for monitors (0: a free port; None: none)
    duration_s: float | None = None  # stop after this much physics time (None: until stopped)
    home: tuple[float, float, float] = DEFAULT_HOME


def rotor_parameters(vehicle: dict) -> dict[str, float]:
    """PX4's rotor geometry of rotorpy's vehicle: CA_ROTORi_PX/PY (m, body FRD) from rotor i+1's
    position (body FLU), CA_ROTORi_KM the yaw moment per thrust, positive for a counter-clockwise
    propeller seen from above (rotorpy's direction +1 is a clockwise one: the body feels +z torque).
    ValueError for a vehicle PX4's allocation could not fly (not 4 rotors)."""
    positions = list(vehicle["rotor_pos"].values())
    directions = np.asarray(vehicle["rotor_directions"], dtype=float)
    if len(positions) != 4 or directions.shape != (4,):
        raise ValueError(f"PX4's quadrotor needs 4 rotors, the vehicle has {len(positions)}")
    km = float(vehicle["k_m"]) / float(vehicle["k_eta"])
    params: dict[str, float] = {"CA_AIRFRAME": 0, "CA_ROTOR_COUNT": 4}
    for i, (pos, spin) in enumerate(zip(positions, directions)):
        x, y, _ = (float(c) for c in pos)
        params[f"CA_ROTOR{i}_PX"] = round(x, 5)
        params[f"CA_ROTOR{i}_PY"] = round(-y, 5)
        params[f"CA_ROTOR{i}_KM"] = round(-math.copysign(km, spin), 6)
    return params


class HilBridge(PhysicsBridge):
    """rotorpy's vehicle in its motor-speed mode behind PX4's simulator_mavlink, lock-step."""

    def __init__(self, sim: RotorpySim, config: HilConfig | None = None) -> None:
        self.config = config or HilConfig()
        c = self.config
        side = UdpSideLink(c.host, c.payload_port, c.payload_local_port)
        super().__init__(sim, side, c.host, c.truth_port, c.duration_s)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((c.host, c.simulator_port))
        except OSError:
            side.close()
            self.server.close()
            raise
        self.server.listen(1)
        self.server.setblocking(False)
        self.conn: socket.socket | None = None
        self._source = Source(VEHICLE_SYSTEM_ID, SIMULATOR_COMPONENT_ID)
        self._parser = new_mavlink(VEHICLE_SYSTEM_ID, SIMULATOR_COMPONENT_ID)
        self.packets = PacketCounters()
        rate_hz = 1.0 / sim.substep_s
        self._gps_every = max(1, round(rate_hz / GPS_RATE_HZ))
        self._state_every = max(1, round(rate_hz / STATE_RATE_HZ))
        self.controls = np.zeros(4)  # the last HIL_ACTUATOR_CONTROLS' motors, 0..1
        self.armed = False
        self.actuator_frames = 0
        self.unanswered_frames = 0
        self._awaiting = False  # a HIL_SENSOR sent, its controls not yet back
        self._sent_wall_s = 0.0
        self._connected_wall_s = 0.0

    @property
    def frame(self) -> str:
        return "quad (CA_ROTORn: rotorpy's rotors)"

    @property
    def simulator_address(self) -> tuple[str, int]:
        host, port = self.server.getsockname()
        return host, port

    def firmware_parameters(self) -> dict[str, float]:
        """What PX4 is told: the rotors' geometry and spins, and the hover thrust."""
        return {**rotor_parameters(self.sim.vehicle), "MPC_THR_HOVER": round(self.hover_thrust, 4)}

    # ------------------------------------------------------------------ the loop
    def run(self, stop: threading.Event, alive: Callable[[], bool] | None = None) -> BridgeSummary:
        """Fly PX4 until ``stop`` is set, ``duration_s`` of physics time has passed, or ``alive()``
        says PX4 has gone or it never connected (``failure`` says which)."""
        return self._serve(stop, alive, self._exchange)

    def _exchange(self) -> None:
        """One pass of the simulator interface: take PX4's connection, wait for its controls, or
        step and send the sensors."""
        if self.conn is None:
            self._accept()
        elif self._awaiting:
            self._receive()
        else:
            self._step()

    def _accept(self) -> None:
        readable, _, _ = select.select([self.server], [], [], MAX_SELECT_S)
        if not readable:
            return
        conn, _ = self.server.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self.conn = conn
        self._connected_wall_s = time.monotonic()

    def _receive(self) -> None:
        """Wait for the step's controls (or the wait's timeout)."""
        self._read(MAX_SELECT_S)
        if self._awaiting and time.monotonic() - self._sent_wall_s > ANSWER_TIMEOUT_S:
            self.unanswered_frames += 1
            self._awaiting = False

    def _read(self, timeout_s: float) -> None:
        """Read what PX4 sent within ``timeout_s``: its controls end a step's wait."""
        assert self.conn is not None
        readable, _, _ = select.select([self.conn], [], [], timeout_s)
        if not readable:
            return
        try:
            data = self.conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # PX4 closed its end: it is stopping
            self.conn.close()
            self.conn, self._awaiting = None, False
            return
        for msg in parse_counted(self._parser, data, self.packets, stream=True):
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
                self._on_controls(msg)

    def _on_controls(self, msg: mavlink2.MAVLink_hil_actuator_controls_message) -> None:
        self.armed = bool(msg.mode & ARMED_FLAG)
        controls = np.asarray(msg.controls[:4], dtype=float)
        self.controls = np.clip(np.nan_to_num(controls, nan=0.0), 0.0, 1.0)
        self.actuator_frames += 1
        self._awaiting = False

    def _step(self) -> None:
        """One physics sub-step under the last controls, then its sensors to PX4. Until PX4's
        first controls, at real time; then PX4 answers every step before the next."""
        if self.actuator_frames == 0:
            wait_s = self._connected_wall_s + self.sim.time_s - time.monotonic()
            self._read(min(max(wait_s, 0.0), MAX_SELECT_S))
            if wait_s > 0.0 or self.conn is None:
                return
        self._stepped(self.sim.step_rotor_speeds(self.rotor_speeds_radps(self.controls)))
        self._send_sensors()
        self._awaiting = self.actuator_frames > 0
        self._sent_wall_s = time.monotonic()

    def rotor_speeds_radps(self, controls: np.ndarray) -> np.ndarray:
        """omega = sqrt(omega_min^2 + (omega_max^2 - omega_min^2) u): thrust linear in the control."""
        low, high = self._speed_range_radps
        return np.sqrt(low * low + (high * high - low * low) * np.clip(controls, 0.0, 1.0))

    # ------------------------------------------------------------------ what PX4 reads
    def _send_sensors(self) -> None:
        index = self.sim.substep_index
        messages = [self.hil_sensor()]
        if index % self._gps_every == 0:
            messages.append(self.hil_gps())
        if index % self._state_every == 0:
            messages.append(self.hil_state_quaternion())
        data = b"".join(self._source.pack(m) for m in messages)
        assert self.conn is not None
        try:
            self.conn.sendall(data)
        except BlockingIOError:  # PX4 not reading: it has stalled; the wait's timeout goes on
            pass
        except OSError:
            self.conn.close()
            self.conn, self._awaiting = None, False

    @property
    def time_usec(self) -> int:
        """PX4's clock: the physics time (us)."""
        return int(round(self.sim.time_s * 1e6))

    def _position_ned_m(self) -> np.ndarray:
        return frames.enu_to_ned(self.sim.rotorpy_state["x"])

    def hil_sensor(self) -> mavlink2.MAVLink_hil_sensor_message:
        """The IMU, field and baro now (body FRD), with the run's sensor noise."""
        imu = self.sim._sample_imu(self.sim.state)
        accel = frames.flu_to_frd(imu.accel_flu_mps2)
        gyro = frames.flu_to_frd(imu.gyro_flu_radps)
        mag = frames.flu_to_frd(imu.mag_flu_gauss)
        altitude_m = self.config.home[2] + imu.altitude_m
        return mavlink2.MAVLink_hil_sensor_message(
            self.time_usec,
            *(float(v) for v in accel),
            *(float(v) for v in gyro),
            *(float(v) for v in mag),
            isa_pressure_hpa(altitude_m),
            0.0,
            altitude_m,
            isa_temperature_degc(altitude_m),
            FIELDS_UPDATED,
            0,
        )

    def _lat_lon_alt(self) -> tuple[int, int, int]:
        """The true position as lat, lon (1e-7 deg) and altitude (mm AMSL), flat earth at home."""
        lat0, lon0, alt0 = self.config.home
        north, east, down = (float(v) for v in self._position_ned_m())
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 - down) * 1e3))

    def hil_gps(self) -> mavlink2.MAVLink_hil_gps_message:
        lat, lon, alt = self._lat_lon_alt()
        vn, ve, vd = (float(v) for v in frames.enu_to_ned(self.sim.rotorpy_state["v"]))
        speed = math.hypot(vn, ve)
        cog = 65535 if speed < 0.2 else int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000
        return mavlink2.MAVLink_hil_gps_message(
            self.time_usec,
            3,  # 3D fix
            lat,
            lon,
            alt,
            30,  # eph, cm
            40,  # epv, cm
            int(min(65534, round(speed * 100))),
            _int16(vn * 100),
            _int16(ve * 100),
            _int16(vd * 100),
            cog,
            12,  # satellites
            0,
            0,
        )

    def hil_state_quaternion(self) -> mavlink2.MAVLink_hil_state_quaternion_message:
        s = self.sim.rotorpy_state
        lat, lon, alt = self._lat_lon_alt()
        v_ned = frames.enu_to_ned(s["v"])
        rates = frames.flu_to_frd(s["w"])
        accel_mg = frames.flu_to_frd(self.sim.specific_force_flu_mps2()) / 9.80665 * 1000.0
        return mavlink2.MAVLink_hil_state_quaternion_message(
            self.time_usec,
            list(ned_frd_quaternion(s["q"])),
            *(float(v) for v in rates),
            lat,
            lon,
            alt,
            *(_int16(v * 100) for v in v_ned),
            0,
            0,
            *(_int16(a) for a in accel_mg),
        )

    # ------------------------------------------------------------------ the outcome
    def summary(self) -> BridgeSummary:
        return replace(super().summary(), unanswered_frames=self.unanswered_frames)

    def close(self) -> None:
        super().close()
        if self.conn is not None:
            self.conn.close()
        self.server.close()
