"""The firmware's own log formats, written from an in-process flight, for identification tests:
ArduPilot DataFlash (the fields ArduCopter logs, in its units: IMU rad/s and m/s/s, ATT deg,
XKF1 m/s and m NED, RATE deg/s, CTUN 0..1) and PX4 ULog (its topics and fields). Each is read back
by the real parsers (pymavlink's DFReader, pyulog) in ``companion.tools.flight_logs``; the layouts
are the formats' own (DataFlash: FMT messages; ULog: its header, 'F', 'A' and 'D' messages)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from companion import frames
from companion.models import quadrotor as quad

DF_HEAD = b"\xa3\x95"
DF_FMT_ID = 128
# name, type id, struct format (DataFlash format characters), columns
DF_MESSAGES = {
    "IMU": (129, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "ATT": (130, "Qfff", "TimeUS,Roll,Pitch,Yaw"),
    "XKF1": (131, "QBffff", "TimeUS,C,VN,VE,VD,PD"),
    "RATE": (132, "Qfff", "TimeUS,RDes,PDes,YDes"),
    "CTUN": (133, "Qf", "TimeUS,ThO"),
}
DF_STRUCT = {"Q": "Q", "B": "B", "f": "f"}


def _df(type_id: int, fmt: str, *values: object) -> bytes:
    return DF_HEAD + bytes([type_id]) + struct.pack("<" + "".join(DF_STRUCT[c] for c in fmt), *values)


def _df_formats() -> bytes:
    out = b""
    for name, (type_id, fmt, columns) in DF_MESSAGES.items():
        length = 3 + struct.calcsize("<" + "".join(DF_STRUCT[c] for c in fmt))
        out += (
            DF_HEAD
            + bytes([DF_FMT_ID])
            + struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), columns.encode())
        )
    fmt_length = 3 + struct.calcsize("<BB4s16s64s")
    return (
        DF_HEAD
        + bytes([DF_FMT_ID])
        + struct.pack(
            "<BB4s16s64s", DF_FMT_ID, fmt_length, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns"
        )
        + out
    )


def _us(time_s: float) -> int:
    return int(round(time_s * 1e6))


def write_dataflash(path: Path, cycles: list, max_thrust_n: float) -> None:
    """The flight's IMU (instance 0), true attitude and velocity as ATT and XKF1 (core 0), and each
    cycle's setpoint as RATE's targets and CTUN's throttle, as ArduCopter logs them."""
    records = [_df_formats()]
    for c in cycles:
        for s in c.period.imu:
            g, a = frames.flu_to_frd(s.gyro_flu_radps), frames.flu_to_frd(s.accel_flu_mps2)
            records.append(_df(129, "QBffffff", _us(s.time_s), 0, *g, *a))
        for t in c.period.truth:
            roll, pitch, yaw = frames.euler_from_matrix(
                frames.attitude_enu_flu_to_ned_frd(quad.rotation(t.state[quad.R]))
            )
            records.append(_df(130, "Qfff", _us(t.time_s), *(math.degrees(x) for x in (roll, pitch, yaw))))
            v = t.state[quad.V]
            records.append(_df(131, "QBffff", _us(t.time_s), 0, v[1], v[0], -v[2], -t.state[quad.P][2]))
        rates = np.degrees(frames.flu_to_frd(c.step.u[:3]))
        records.append(_df(132, "Qfff", _us(c.time_before_s), *rates))
        records.append(_df(133, "Qf", _us(c.time_before_s), c.step.u[3] / max_thrust_n))
    path.write_bytes(b"".join(records))


ULOG_TOPICS = {
    "sensor_combined": ["uint64_t timestamp", "float[3] gyro_rad", "float[3] accelerometer_m_s2"],
    "vehicle_attitude": ["uint64_t timestamp", "float[4] q"],
    "vehicle_local_position": ["uint64_t timestamp", "float z", "float vx", "float vy", "float vz"],
    "vehicle_rates_setpoint": [
        "uint64_t timestamp",
        "float roll",
        "float pitch",
        "float yaw",
        "float[3] thrust_body",
    ],
}


def _ulog_message(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path: Path, cycles: list, max_thrust_n: float) -> None:
    """The same flight as PX4 logs it: sensor_combined, vehicle_attitude, vehicle_local_position and
    vehicle_rates_setpoint (ULog version 1: header, flag bits, formats, subscriptions, data)."""
    out = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)
    out += _ulog_message(b"B", bytes(16) + bytes(24))
    for name, fields in ULOG_TOPICS.items():
        out += _ulog_message(b"F", f"{name}:{';'.join(fields)};".encode())
    for msg_id, name in enumerate(ULOG_TOPICS):
        out += _ulog_message(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
    rows: list[tuple[float, int, bytes]] = []
    for c in cycles:
        for s in c.period.imu:
            values = (*frames.flu_to_frd(s.gyro_flu_radps), *frames.flu_to_frd(s.accel_flu_mps2))
            rows.append((s.time_s, 0, struct.pack("<Q6f", _us(s.time_s), *values)))
        for t in c.period.truth:
            R_ned_frd = frames.attitude_enu_flu_to_ned_frd(quad.rotation(t.state[quad.R]))
            q = frames.quaternion_from_matrix(R_ned_frd)
            rows.append((t.time_s, 1, struct.pack("<Q4f", _us(t.time_s), *q)))
            p, v = t.state[quad.P], t.state[quad.V]
            rows.append((t.time_s, 2, struct.pack("<Q4f", _us(t.time_s), -p[2], v[1], v[0], -v[2])))
        rates = frames.flu_to_frd(c.step.u[:3])
        thrust = (0.0, 0.0, -c.step.u[3] / max_thrust_n)
        rows.append((c.time_before_s, 3, struct.pack("<Q6f", _us(c.time_before_s), *rates, *thrust)))
    for _, msg_id, payload in sorted(rows, key=lambda r: r[0]):
        out += _ulog_message(b"D", struct.pack("<H", msg_id) + payload)
    path.write_bytes(out)
