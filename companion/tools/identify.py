"""`lqgo airframe identify`: the paper model's drag, rate and thrust constants from a recorded flight.

Reads a tlog (``lqgo companion --tlog``; ``lqgo fly`` writes ``runs/<run>/flight.tlog``: both
directions of MAVLink 2) and fits, by least squares on the paper's model (Section V-B-2), with R
the attitude (body FLU -> world ENU) and m the base airframe's mass:

* drag k_v, with the mean horizontal wind w it blows in, from the accelerometer's body x/y
  specific force (the paper's a = ([0 0 phi] - R^T k_v (v - w)) / m):

      m a_xy = -k_v (R^T v)_xy + (R^T k_v w)_xy          linear least squares in k_v and k_v w

  R from ATTITUDE; v from the overhead camera's positions p_xy = cam_xy + b (cam_z - p_z), p_z the
  altimeter (HIGHRES_IMU.pressure_alt), differentiated by a Savitzky-Golay filter;
* the rate constant k_w from the gyro against the commanded body rates w* (SET_ATTITUDE_TARGET,
  FRD on the wire, converted by :mod:`companion.frames`): w' = k_w (w* - w);
* the thrust constant k_phi and the thrust scale (``max_thrust_n`` of the normalized-thrust
  mapping phi* = max_thrust_n thrust*) from the thrust the accelerometer's body z shows,
  phi = m a_z + k_v (R^T (v - w))_z: phi' = k_phi (phi* - phi).

The two first-order fits are output-error least squares: the response is simulated from the
commands, exactly over each IMU sample step (x_{i+1} = u_i + (x_i - u_i) exp(-k dt_i)), from the
first measured value of each stretch of flight, and compared with the measurements, so sensor
noise neither biases the constant nor needs differentiating. A setpoint acts from the camera frame it
answers (its ``time_boot_ms``) until the next one, as a lock-step simulator applies it; a real
vehicle applies it a cycle time later, which the fit reads as a slightly slower response.

Samples are left out near the floor (contact) and while the vehicle says it is armed in a mode
other than its rate mode (OFFBOARD, GUIDED_NOGPS: its failsafe); IMU samples, camera frames and
ATTITUDE are matched by their vehicle time stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from companion import frames
from companion.estimation.ekf import EkfConfig
from companion.mavlink.autopilots import dialect_for
from companion.mavlink.ids import TYPE_MASK_ATTITUDE_IGNORED
from companion.models.airframe import PARAM_NOTES, Airframe, airframe_toml
from companion.models.quadrotor import QuadrotorParams
from companion.tools.tlog import AUTOPILOT, CAMERA, COMPANION, TlogError, source, tlog_messages

Array = NDArray[np.float64]
STAMP_TOLERANCE_S = 1e-3  # a setpoint's time_boot_ms is its frame's time rounded up to the ms
MIN_STRETCH = 10  # IMU samples: shorter stretches of flight are left out of the fits


class IdentifyError(ValueError):
    """A tlog that cannot be identified from (no usable flight in it); the message says why."""


@dataclass(frozen=True)
class IdentifyConfig:
    """Which samples the fits use and how velocity is derived."""

    min_altitude_m: float = 0.2  # nearer the floor the vehicle may touch it: left out
    smoothing_s: float = 0.4  # Savitzky-Golay window (quadratic) differentiating the camera positions
    attitude_gap_s: float = 0.02  # an IMU sample takes the nearest ATTITUDE within this
    # k_w and k_phi are written at most this fast: the EKF predicts in sub-steps of max_step_s and
    # its third-order step is stable only for k * max_step_s below ~2.5 (docs/airframes.md).
    fastest_rate_per_s: float = 2.0 / EkfConfig().max_step_s


@dataclass(frozen=True)
class Recording:
    """What a tlog holds for identification: paper frames (world ENU, body FLU), SI units,
    vehicle time in seconds, each stream strictly increasing in time."""

    imu_s: Array  # (n,)
    accel_flu_mps2: Array  # (n, 3) specific force
    gyro_flu_radps: Array  # (n, 3)
    altitude_m: Array  # (n,) the altimeter, p_z
    following: NDArray[np.bool_]  # (n,) False while the vehicle said it is armed outside its rate mode
    camera_s: Array  # (m,)
    b: Array  # (m, 2) the camera's normalized image position
    attitude_s: Array  # (k,)
    R_enu_flu: Array  # (k, 3, 3) body -> world
    setpoint_s: Array  # (j,) vehicle time of the frame each setpoint answers
    rates_flu_radps: Array  # (j, 3) w*
    thrust_norm: Array  # (j,) 0..1
    # the autopilot's own velocity estimate (a firmware's log: companion.tools.flight_logs), used
    # instead of the camera's positions when given (camera_s and b are then empty)
    velocity_s: Array | None = None  # (l,)
    velocity_enu_mps: Array | None = None  # (l, 3)


@dataclass(frozen=True)
class Fit:
    """One least-squares fit: ``constants`` (name, value, standard error), the residual's RMS in
    ``unit``, R^2 (1 - residual / total sum of squares about the mean) and the samples used."""

    name: str
    model: str
    constants: tuple[tuple[str, float, float], ...]
    rms: float
    unit: str
    r2: float
    samples: int

    def value(self, name: str) -> float:
        return next(value for key, value, _ in self.constants if key == name)


@dataclass(frozen=True)
class Identification:
    """The three fits, the horizontal mean wind found with the drag, and the notes on constants
    written other than found (too fast for the EKF)."""

    drag: Fit
    rate: Fit
    thrust: Fit
    wind_en_mps: tuple[float, float]
    notes: tuple[str, ...]
    written: tuple[tuple[str, float], ...]  # the airframe keys and the values written for them

    @property
    def fits(self) -> tuple[Fit, Fit, Fit]:
        return self.drag, self.rate, self.thrust


@dataclass(frozen=True)
class _Timeline:
    """Every IMU sample with what the model needs at its time (NaN where unknown)."""

    t: Array  # (n,)
    accel: Array  # (n, 3)
    gyro: Array  # (n, 3)
    R: Array  # (n, 3, 3)
    v: Array  # (n, 3) world velocity
    rates_cmd: Array  # (n, 3) w* in force
    thrust_cmd: Array  # (n,) thrust* in force
    usable: NDArray[np.bool_]  # (n,)


# ----- reading the tlog ---------------------------------------------------------------------------
def _messages(path: str | Path) -> Iterator[mavlink2.MAVLink_message]:
    try:
        yield from tlog_messages(path)
    except TlogError as exc:
        raise IdentifyError(str(exc)) from None


def read_tlog(path: str | Path) -> Recording:
    """The vehicle's IMU, ATTITUDE, HEARTBEAT and camera frames and the companion's setpoints in a tlog."""
    streams: dict[str, list] = {name: [] for name in ("imu", "camera", "attitude", "setpoint")}
    armed_elsewhere = False  # the newest HEARTBEAT: armed, but not in the rate mode (OFFBOARD, GUIDED_NOGPS)
    for msg in _messages(path):
        key = (*source(msg), msg.get_type())
        if key == (*AUTOPILOT, "HEARTBEAT"):
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            dialect = dialect_for(msg.autopilot)
            armed_elsewhere = armed and dialect.mode_name(msg.custom_mode) != dialect.rate_mode
        elif key == (*AUTOPILOT, "HIGHRES_IMU"):
            _append(streams["imu"], msg.time_usec * 1e-6, (_imu_row(msg), not armed_elsewhere))
        elif key == (*AUTOPILOT, "ATTITUDE"):
            _append(streams["attitude"], msg.time_boot_ms * 1e-3, _attitude_matrix(msg))
        elif key == (*CAMERA, "LANDING_TARGET"):
            _append(streams["camera"], msg.time_usec * 1e-6, (math.tan(msg.angle_x), math.tan(msg.angle_y)))
        elif key == (*COMPANION, "SET_ATTITUDE_TARGET") and msg.type_mask == TYPE_MASK_ATTITUDE_IGNORED:
            rates = frames.frd_to_flu(np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]))
            _append(streams["setpoint"], msg.time_boot_ms * 1e-3, (rates, msg.thrust))
    return _recording(streams, path)


def _append(stream: list, time_s: float, row: object) -> None:
    """Keep a sample only if newer than the stream's last (a repeated frame is dropped, as the link does)."""
    if not stream or time_s > stream[-1][0]:
        stream.append((time_s, row))


def _imu_row(msg) -> tuple[Array, Array, float]:
    accel = frames.frd_to_flu(np.array([msg.xacc, msg.yacc, msg.zacc]))
    gyro = frames.frd_to_flu(np.array([msg.xgyro, msg.ygyro, msg.zgyro]))
    return accel, gyro, float(msg.pressure_alt)


def _attitude_matrix(msg) -> Array:
    return frames.attitude_ned_frd_to_enu_flu(frames.matrix_from_euler(msg.roll, msg.pitch, msg.yaw))


def require_streams(streams: dict[str, list], path: str | Path) -> None:
    """IdentifyError naming the streams with fewer than MIN_STRETCH samples."""
    missing = [name for name, rows in streams.items() if len(rows) < MIN_STRETCH]
    if missing:
        raise IdentifyError(f"{path}: too few {', '.join(missing)} messages to identify from")


def _recording(streams: dict[str, list], path: str | Path) -> Recording:
    require_streams(streams, path)
    imu, camera, attitude, setpoint = (streams[k] for k in ("imu", "camera", "attitude", "setpoint"))
    times = {name: np.array([t for t, _ in rows]) for name, rows in streams.items()}
    return Recording(
        imu_s=times["imu"],
        accel_flu_mps2=np.array([row[0][0] for _, row in imu]),
        gyro_flu_radps=np.array([row[0][1] for _, row in imu]),
        altitude_m=np.array([row[0][2] for _, row in imu]),
        following=np.array([row[1] for _, row in imu]),
        camera_s=times["camera"],
        b=np.array([row for _, row in camera]),
        attitude_s=times["attitude"],
        R_enu_flu=np.array([row for _, row in attitude]),
        setpoint_s=times["setpoint"],
        rates_flu_radps=np.array([row[0] for _, row in setpoint]),
        thrust_norm=np.array([row[1] for _, row in setpoint]),
    )


# ----- the samples the fits use -------------------------------------------------------------------
def _timeline(rec: Recording, params: QuadrotorParams, config: IdentifyConfig) -> _Timeline:
    t = rec.imu_s
    k = np.searchsorted(rec.setpoint_s, t + STAMP_TOLERANCE_S, side="right") - 1  # setpoint in force
    commanded = k >= 0
    k = np.maximum(k, 0)
    R = _nearest_attitude(rec, t, config.attitude_gap_s)
    v = _velocity_at(rec, params, config.smoothing_s, t)
    usable = (
        commanded
        & rec.following
        & (rec.altitude_m > config.min_altitude_m)
        & np.isfinite(v).all(axis=1)
        & np.isfinite(R).all(axis=(1, 2))
    )
    return _Timeline(
        t, rec.accel_flu_mps2, rec.gyro_flu_radps, R, v, rec.rates_flu_radps[k], rec.thrust_norm[k], usable
    )


def _nearest_attitude(rec: Recording, t: Array, gap_s: float) -> Array:
    """The attitude nearest each time ``t``: NaN farther than ``gap_s``, or than 0.6 of the
    attitude's own step where that is slower (a firmware's log: ATT at 10 Hz, its IMU at 25 Hz)."""
    gap_s = max(gap_s, 0.6 * float(np.median(np.diff(rec.attitude_s))))
    j = np.clip(np.searchsorted(rec.attitude_s, t), 1, rec.attitude_s.size - 1)
    j = np.where(np.abs(rec.attitude_s[j - 1] - t) <= np.abs(rec.attitude_s[j] - t), j - 1, j)
    R = rec.R_enu_flu[j].copy()
    R[np.abs(rec.attitude_s[j] - t) > gap_s] = np.nan
    return R


def _velocity_at(rec: Recording, params: QuadrotorParams, window_s: float, t: Array) -> Array:
    """World velocity at the times ``t`` from the camera's positions (NaN outside the camera's
    stretches): p_xy = cam_xy + b (cam_z - p_z), p_z the altimeter, each stretch differentiated by
    a quadratic Savitzky-Golay filter of ``window_s``."""
    if rec.velocity_s is not None and rec.velocity_enu_mps is not None:
        return _interpolated(rec.velocity_s, rec.velocity_enu_mps, t)
    cam = params.camera
    z = np.interp(rec.camera_s, rec.imu_s, rec.altitude_m)
    p = np.column_stack([cam[:2] + rec.b * (cam[2] - z)[:, None], z])
    v = np.full((t.size, 3), np.nan)
    for stretch in _stretches(rec.camera_s, np.ones(rec.camera_s.size, dtype=bool)):
        ts = rec.camera_s[stretch]
        dt = float(np.median(np.diff(ts)))
        window = _odd(window_s / dt)
        if ts.size < window:
            continue
        v_cam = savgol_filter(p[stretch], window, 2, deriv=1, delta=dt, axis=0)
        inside = (t >= ts[0]) & (t <= ts[-1])
        v[inside] = np.column_stack([np.interp(t[inside], ts, v_cam[:, i]) for i in range(3)])
    return v


def _interpolated(ts: Array, values: Array, t: Array) -> Array:
    """``values`` (n, 3) at ``ts`` linearly at ``t`` (NaN outside ``ts`` and across gaps of 0.5 s)."""
    v = np.column_stack([np.interp(t, ts, values[:, i]) for i in range(values.shape[1])])
    j = np.clip(np.searchsorted(ts, t), 1, ts.size - 1)
    v[(t < ts[0]) | (t > ts[-1]) | (ts[j] - ts[j - 1] > 0.5)] = np.nan
    return v


def _odd(samples: float) -> int:
    n = max(5, int(round(samples)))
    return n if n % 2 else n + 1


def _stretches(t: Array, usable: NDArray[np.bool_]) -> list[slice]:
    """Runs of at least MIN_STRETCH usable samples with no gap longer than 1.5 typical steps."""
    gap = np.concatenate([[True], np.diff(t) > 1.5 * float(np.median(np.diff(t)))])
    after_unusable = np.concatenate([[True], ~usable[:-1]])
    run = np.cumsum(usable & (gap | after_unusable))  # a run's number, counted at its first sample
    runs = [np.flatnonzero(usable & (run == k)) for k in np.unique(run[usable])]
    return [slice(int(i[0]), int(i[-1]) + 1) for i in runs if i.size >= MIN_STRETCH]


# ----- the fits -----------------------------------------------------------------------------------
def _fit_drag(tl: _Timeline, mass_kg: float) -> tuple[Fit, Array]:
    """k_v and the horizontal wind w by linear least squares on m a_xy = -k_v (R^T v)_xy + (R^T k_v w)_xy."""
    use = tl.usable
    Rt = np.transpose(tl.R[use], (0, 2, 1))
    v_body = np.einsum("nij,nj->ni", Rt, tl.v[use])
    rows = np.concatenate([np.column_stack([-v_body[:, k], Rt[:, k, 0], Rt[:, k, 1]]) for k in (0, 1)])
    y = mass_kg * np.concatenate([tl.accel[use, 0], tl.accel[use, 1]])
    theta, *_ = np.linalg.lstsq(rows, y, rcond=None)
    residual = y - rows @ theta
    k_v = float(theta[0])
    if k_v <= 0.0:
        raise IdentifyError(f"the drag fit found k_v = {k_v:.3g} <= 0: fly faster and longer (1 m/s or more)")
    std = _std_errors(rows, residual)
    fit = Fit(
        "drag",
        "m a_xy = -k_v (R^T (v - w))_xy",
        (("k_v", k_v, float(std[0])),),
        _rms(residual),
        "N",
        _r2(y, residual),
        int(use.sum()),
    )
    return fit, theta[1:] / k_v


def _fit_rate(tl: _Timeline, k_w0: float) -> Fit:
    """k_w by output error: the gyro against w simulated from w* by w' = k_w (w* - w)."""
    return _output_error_fit(
        "rate", "w' = k_w (w* - w)", tl, tl.gyro, lambda x: tl.rates_cmd, [("k_w", k_w0)], "rad/s"
    )


def _fit_thrust(tl: _Timeline, mass_kg: float, k_v: float, wind_en_mps: Array, base: QuadrotorParams) -> Fit:
    """k_phi and max_thrust_n by output error: phi = m a_z + k_v (R^T (v - w))_z against phi simulated
    from the commands by phi' = k_phi (max_thrust_n thrust* - phi)."""
    airspeed = tl.v - np.array([*wind_en_mps, 0.0])
    phi = mass_kg * tl.accel[:, 2] + k_v * np.einsum("ni,ni->n", tl.R[:, :, 2], airspeed)
    initial = [("k_phi", base.k_phi), ("max_thrust_n", base.max_thrust_n)]
    model = "phi' = k_phi (max_thrust_n thrust* - phi)"
    return _output_error_fit("thrust", model, tl, phi, lambda x: x[1] * tl.thrust_cmd, initial, "N")


def _first_order(u: Array, x0: Array | float, rate: float, t: Array) -> Array:
    """x' = rate (u - x) from x0 with u held over each step: x_{i+1} = u_i + (x_i - u_i) exp(-rate dt_i)."""
    decay = np.exp(-rate * np.diff(t))
    x = np.empty_like(u, dtype=float)
    x[0] = x0
    for i, d in enumerate(decay):
        x[i + 1] = u[i] + (x[i] - u[i]) * d
    return x


def _output_error_fit(
    name: str,
    model: str,
    tl: _Timeline,
    measured: Array,
    command: Callable[[Array], Array],
    initial: list[tuple[str, float]],
    unit: str,
) -> Fit:
    """The constants x (x[0] the rate k) for which x' = k (command(x) - x), simulated over each
    stretch of flight from its first measured value, best matches ``measured`` (least squares)."""
    stretches = _stretches(tl.t, tl.usable)
    if not stretches:
        raise IdentifyError(f"no stretch of {MIN_STRETCH} usable samples in a row for the {name} fit")
    y = np.concatenate([measured[s][1:] for s in stretches])

    def residuals(x: Array) -> Array:
        u = command(x)
        simulated = [_first_order(u[s], measured[s][0], x[0], tl.t[s])[1:] for s in stretches]
        return (y - np.concatenate(simulated)).ravel()

    x0 = np.array([value for _, value in initial])
    result = least_squares(residuals, x0, bounds=(1e-3 * x0, 1e3 * x0), x_scale=x0)
    std = _std_errors(result.jac, result.fun)
    constants = tuple((key, float(v), float(e)) for (key, _), v, e in zip(initial, result.x, std))
    samples = y.shape[0] + len(stretches)  # each stretch's first sample starts the simulation
    return Fit(name, model, constants, _rms(result.fun), unit, _r2(y, result.fun.reshape(y.shape)), samples)


def _std_errors(jacobian: Array, residual: Array) -> Array:
    """Standard errors of least-squares estimates: sqrt(diag((J^T J)^-1) SS_res / (n - p))."""
    n, p = jacobian.shape
    variance = float(residual @ residual) / max(n - p, 1)
    return np.sqrt(np.diag(np.linalg.pinv(jacobian.T @ jacobian)) * variance)


def _rms(residual: Array) -> float:
    return float(np.sqrt(np.mean(np.square(residual))))


def _r2(measured: Array, residual: Array) -> float:
    """1 - SS_res / SS_tot, SS_tot about the mean of each measured component."""
    total = np.sum(np.square(measured - measured.mean(axis=0)))
    return float(1.0 - np.sum(np.square(residual)) / total) if total > 0 else float("nan")


# ----- the result ---------------------------------------------------------------------------------
def identify(rec: Recording, base: Airframe, config: IdentifyConfig = IdentifyConfig()) -> Identification:
    """Fit drag, rate and thrust constants of the paper's model to a recording (base: its mass,
    camera and starting values). Rates faster than ``config.fastest_rate_per_s`` are written at it."""
    params = base.params
    tl = _timeline(rec, params, config)
    if tl.usable.sum() < MIN_STRETCH:
        raise IdentifyError(
            f"only {int(tl.usable.sum())} usable IMU samples: no flight above "
            f"{config.min_altitude_m:g} m under the companion's (or the autopilot's) commands in this log"
        )
    drag, wind = _fit_drag(tl, params.mass_kg)
    rate = _fit_rate(tl, params.k_w)
    thrust = _fit_thrust(tl, params.mass_kg, drag.value("k_v"), wind, params)
    found = {key: value for fit in (drag, rate, thrust) for key, value, _ in fit.constants}
    fastest = config.fastest_rate_per_s
    unresolved = [
        f"{key} = {value:.4g} +- {std:.2g}: not resolved by this flight (too little excitation, "
        f"or a lag well under the {np.median(np.diff(tl.t)):.3g} s sample step)"
        for fit in (drag, rate, thrust)
        for key, value, std in fit.constants
        if std > value / 2
    ]
    capped = [
        f"{key} = {found[key]:.4g} 1/s is faster than the EKF integrates; written as {fastest:g}"
        for key in ("k_w", "k_phi")
        if found[key] > fastest
    ]
    written = tuple(
        (key, _significant(min(value, fastest) if key in ("k_w", "k_phi") else value))
        for key, value in found.items()
    )
    return Identification(
        drag, rate, thrust, (float(wind[0]), float(wind[1])), (*unresolved, *capped), written
    )


def identified_airframe(result: Identification, base: Airframe, name: str, tlog: str) -> Airframe:
    """The base airframe with the identified constants (its other values and [rotorpy] kept)."""
    params = replace(base.params, **dict(result.written))
    description = f"identified from {tlog} by lqgo airframe identify (base {base.name})"
    return replace(base, name=name, description=description, params=params, source="")


def airframe_file(result: Identification, airframe: Airframe, base: Airframe) -> str:
    """The identified airframe as TOML, each identified key's comment saying how well it was fitted."""
    fit_of = {key: fit for fit in result.fits for key, _, _ in fit.constants}
    notes = {
        key: f"{PARAM_NOTES[key]}; identified {_constant_text(fit_of[key], key)} (R^2 {fit_of[key].r2:.3f}), "
        f"base {getattr(base.params, key):g}"
        for key, _ in result.written
    }
    header = [
        "lqgo airframe identify: the paper model fitted to a recorded flight (docs/airframes.md)",
        *result.notes,
    ]
    return airframe_toml(airframe, notes, header)


def report(result: Identification, base: Airframe) -> str:
    """The fits as a table: each constant with its standard error and the base's value, then each
    fit's residual RMS, R^2 and samples used."""
    lines = [f"mass {base.params.mass_kg:g} kg and camera from the base airframe {base.name}"]
    for fit in result.fits:
        lines.append(
            f"  {fit.name:<7}{fit.model:<44}RMS {fit.rms:.3g} {fit.unit}, R^2 {fit.r2:.4f}, "
            f"{fit.samples} samples"
        )
        lines += [
            f"           {key:<13}{_constant_text(fit, key):<34}(base {getattr(base.params, key):g})"
            for key, _, _ in fit.constants
        ]
    east, north = result.wind_en_mps
    lines.append(f"  mean wind found with the drag: {east:.3f} m/s east, {north:.3f} m/s north")
    lines += [f"  note: {note}" for note in result.notes]
    return "\n".join(lines)


def _significant(value: float) -> float:
    """``value`` to 4 significant digits: what a fit can tell, as the airframe file gives it."""
    return float(f"{value:.4g}")


def _constant_text(fit: Fit, key: str) -> str:
    value, std = next((v, s) for k, v, s in fit.constants if k == key)
    return f"{value:.4g} +- {std:.2g}"
