"""A firmware's own flight log as ``lqgo airframe identify`` reads it (companion.tools.identify).

Besides the companion's tlog, identification reads the logs the autopilot writes itself:

* **ArduPilot DataFlash** (``.bin``; pymavlink's DFReader): IMU instance 0 (``AccX..Z`` m/s/s,
  ``GyrX..Z`` rad/s, body FRD), ATT (``Roll, Pitch, Yaw`` deg), XKF1 core 0 (``VN, VE, VD`` m/s and
  ``PD`` m, NED: EKF3's velocity and height), RATE (``RDes, PDes, YDes`` deg/s, FRD: the rate
  controller's targets) and CTUN (``ThO``: the throttle out, 0..1, which ArduCopter's thrust
  linearization makes the collective thrust's fraction). The units are checked against the log's
  own FMTU where it has them.
* **PX4 ULog** (``.ulg``; pyulog): ``sensor_combined`` (``gyro_rad``, ``accelerometer_m_s2``, FRD),
  ``vehicle_attitude`` (``q``: FRD body in NED), ``vehicle_local_position`` (``vx, vy, vz``, ``z``,
  NED) and ``vehicle_rates_setpoint`` (``roll, pitch, yaw`` rad/s FRD; ``thrust_body[2]``: minus the
  normalized collective thrust).

The commands there are the autopilot's own inner loop's (its rate targets and its thrust out),
which it follows in every mode, so every sample in the air is used; the velocity is the
autopilot's estimate (not the overhead camera's positions, which a firmware's log does not have).
Frames change to the paper's (world ENU, body FLU) here, through :mod:`companion.frames`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from companion import frames
from companion.tools.identify import IdentifyError, Recording, read_tlog, require_streams

Array = np.ndarray
DEG = math.pi / 180.0
# ArduPilot's fields and the units its FMTU gives them (what the reader assumes)
DATAFLASH_UNITS = {
    "IMU": {"GyrX": "rad/s", "AccX": "m/s/s"},
    "ATT": {"Roll": "deg"},
    "XKF1": {"VN": "m/s", "PD": "m"},
    "RATE": {"RDes": "deg/s"},
}
ULOG_TOPICS = ("sensor_combined", "vehicle_attitude", "vehicle_local_position", "vehicle_rates_setpoint")
LOG_KINDS = "a tlog (.tlog), an ArduPilot DataFlash log (.bin) or a PX4 ULog (.ulg)"


def read_log(path: str | Path) -> Recording:
    """The recording of ``path`` by its kind (its suffix): .tlog, .bin or .ulg."""
    suffix = Path(path).suffix.lower()
    if suffix == ".bin":
        return read_dataflash(path)
    if suffix == ".ulg":
        return read_ulog(path)
    if suffix == ".tlog":
        return read_tlog(path)
    raise IdentifyError(f"{path}: not {LOG_KINDS}")


# ----- ArduPilot DataFlash ------------------------------------------------------------------------
def read_dataflash(path: str | Path) -> Recording:
    """IMU, attitude, EKF3 velocity and height, rate targets and throttle of a DataFlash log."""
    from pymavlink import DFReader

    try:
        log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except (OSError, ValueError, IndexError, KeyError) as exc:
        raise IdentifyError(f"{path}: not a DataFlash log ({exc})") from None
    _check_units(log, path)
    rows: dict[str, list] = {"IMU": [], "ATT": [], "XKF1": [], "RATE": [], "CTUN": []}
    while (msg := log.recv_match(type=list(rows))) is not None:
        kind = msg.get_type()
        if kind == "IMU" and getattr(msg, "I", 0) != 0 or kind == "XKF1" and getattr(msg, "C", 0) != 0:
            continue  # one IMU, one EKF core
        rows[kind].append(msg)
    require_streams(
        {"IMU": rows["IMU"], "ATT": rows["ATT"], "XKF1": rows["XKF1"], "RATE": rows["RATE"]}, path
    )
    imu_s = _times(rows["IMU"])
    ekf_s = _times(rows["XKF1"])
    accel = frames.frd_to_flu(_columns(rows["IMU"], ("AccX", "AccY", "AccZ")))
    gyro = frames.frd_to_flu(_columns(rows["IMU"], ("GyrX", "GyrY", "GyrZ")))
    v_ned = _columns(rows["XKF1"], ("VN", "VE", "VD"))
    height_m = -_columns(rows["XKF1"], ("PD",))[:, 0]
    attitude = _columns(rows["ATT"], ("Roll", "Pitch", "Yaw")) * DEG
    rates = frames.frd_to_flu(_columns(rows["RATE"], ("RDes", "PDes", "YDes")) * DEG)
    rate_s = _times(rows["RATE"])
    throttle = np.interp(rate_s, _times(rows["CTUN"]), _columns(rows["CTUN"], ("ThO",))[:, 0])
    return _recording(
        imu_s,
        accel,
        gyro,
        ekf_s,
        v_ned,
        height_m,
        _times(rows["ATT"]),
        _euler(attitude),
        rate_s,
        rates,
        throttle,
    )


def _check_units(log: Any, path: str | Path) -> None:
    """IdentifyError if the log's FMTU gives a field another unit than the reader assumes."""
    for kind, fields in DATAFLASH_UNITS.items():
        fmt = log.formats.get(log.name_to_id.get(kind, -1))
        if fmt is None:
            continue
        units = dict(zip(fmt.columns, getattr(fmt, "units", None) or []))
        for field, unit in fields.items():
            if units.get(field, unit) != unit:
                raise IdentifyError(f"{path}: {kind}.{field} is in {units[field]}, not {unit}")


def _times(rows: list) -> Array:
    return np.array([m.TimeUS for m in rows], dtype=float) * 1e-6


def _columns(rows: list, names: tuple[str, ...]) -> Array:
    return np.array([[float(getattr(m, n)) for n in names] for m in rows])


def _euler(rpy_rad: Array) -> Array:
    return np.array([frames.attitude_ned_frd_to_enu_flu(frames.matrix_from_euler(*row)) for row in rpy_rad])


# ----- PX4 ULog -------------------------------------------------------------------------------------
def read_ulog(path: str | Path) -> Recording:
    """IMU, attitude, local position and rate setpoints of a ULog."""
    from pyulog import ULog

    try:
        log = ULog(str(path), list(ULOG_TOPICS))
    except Exception as exc:  # pyulog raises what its parser meets (struct.error, IndexError, ...)
        raise IdentifyError(f"{path}: not a ULog ({exc})") from None
    topics = {d.name: d.data for d in log.data_list if d.multi_id == 0}
    missing = [t for t in ULOG_TOPICS if t not in topics]
    if missing:
        raise IdentifyError(f"{path}: no {', '.join(missing)} in this ULog to identify from")
    imu, att, pos, sp = (topics[t] for t in ULOG_TOPICS)
    accel = frames.frd_to_flu(_fields(imu, "accelerometer_m_s2[{}]", 3))
    gyro = frames.frd_to_flu(_fields(imu, "gyro_rad[{}]", 3))
    q = _fields(att, "q[{}]", 4)
    R = np.array([frames.attitude_ned_frd_to_enu_flu(frames.matrix_from_quaternion(row)) for row in q])
    v_ned = np.column_stack([pos["vx"], pos["vy"], pos["vz"]])
    rates = frames.frd_to_flu(np.column_stack([sp["roll"], sp["pitch"], sp["yaw"]]))
    return _recording(
        _us(imu),
        accel,
        gyro,
        _us(pos),
        v_ned,
        -np.asarray(pos["z"], dtype=float),
        _us(att),
        R,
        _us(sp),
        rates,
        -np.asarray(sp["thrust_body[2]"], dtype=float),
    )


def _us(data: dict) -> Array:
    return np.asarray(data["timestamp"], dtype=float) * 1e-6


def _fields(data: dict, pattern: str, n: int) -> Array:
    return np.column_stack([np.asarray(data[pattern.format(i)], dtype=float) for i in range(n)])


# ----- the recording --------------------------------------------------------------------------------
def _recording(
    imu_s: Array,
    accel_flu: Array,
    gyro_flu: Array,
    estimate_s: Array,
    v_ned: Array,
    height_m: Array,
    attitude_s: Array,
    R_enu_flu: Array,
    setpoint_s: Array,
    rates_flu: Array,
    thrust_norm: Array,
) -> Recording:
    """A Recording of a firmware's log: each stream kept strictly increasing in time, the height and
    velocity of the autopilot's estimate (NED -> ENU here) at the IMU's times."""
    imu, est, att, sp = (_increasing(t) for t in (imu_s, estimate_s, attitude_s, setpoint_s))
    v_enu = np.column_stack([v_ned[est, 1], v_ned[est, 0], -v_ned[est, 2]])
    return Recording(
        imu_s=imu_s[imu],
        accel_flu_mps2=accel_flu[imu],
        gyro_flu_radps=gyro_flu[imu],
        altitude_m=np.interp(imu_s[imu], estimate_s[est], height_m[est]),
        following=np.ones(int(imu.sum()), dtype=bool),
        camera_s=np.empty(0),
        b=np.empty((0, 2)),
        attitude_s=attitude_s[att],
        R_enu_flu=R_enu_flu[att],
        setpoint_s=setpoint_s[sp],
        rates_flu_radps=rates_flu[sp],
        thrust_norm=thrust_norm[sp],
        velocity_s=estimate_s[est],
        velocity_enu_mps=v_enu,
    )


def _increasing(t: Array) -> np.ndarray:
    """The samples newer than every one before them (a repeated or out-of-order stamp is dropped)."""
    return t > np.maximum.accumulate(np.concatenate([[-np.inf], t[:-1]]))
