"""Knowing when the airframe file is wrong: the disturbance estimate and the camera's innovations
against the file (issue 26's ``model_mismatch`` event).

The EKF's thrust scale theta (:mod:`companion.models.disturbance`) is the vehicle's thrust per
command over the file's: with the file's motors, the vehicle's mass is m_file / theta. Its external
acceleration a_ext, regressed on the airspeed while flying (v - wind, or the ground velocity
without a wind state), gives the drag the file lacks: a_ext ~ -(dk / m) v, so the vehicle's drag
k_v ~ k_v,file + dk with dk = -m sum(a_ext . v) / sum(|v|^2) over the horizontal samples faster than
``min_speed_mps``. The camera's mean NIS per component (1 for a filter whose model is right) says
whether the innovations are consistent at all.

:class:`MismatchMonitor` sees the filter once per control cycle while flying: ``observe`` returns
the reasons the file is wrong the first time there are any (a thrust scale off by more than
``scale_tolerance`` and 3 of its sigmas, a drag off by more than ``drag_tolerance`` of the
file's once fitted on ``DRAG_SAMPLES_MIN`` samples, or the camera's mean NIS above
``nis_limit``), ``estimates`` what the estimate says at any time (the summary and telemetry).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.estimation.ekf import EKF
from companion.models.quadrotor import V

DRAG_SAMPLES_MIN = 60  # cycles (2 s at 30 Hz) of horizontal flight before the drag is judged


@dataclass(frozen=True)
class MismatchConfig:
    scale_tolerance: float = 0.1  # |theta - 1| beyond this (and 3 sigma): mass or thrust off the file's
    drag_tolerance: float = 0.5  # |dk| beyond this fraction of the file's k_v: drag off the file's
    nis_limit: float = 3.0  # the camera's mean NIS per component above this: innovations inconsistent
    min_speed_mps: float = 0.5  # horizontal airspeed of the samples the drag is fitted on


@dataclass
class MismatchMonitor:
    """The file's vehicle against the estimate's, over one flight (module docstring)."""

    config: MismatchConfig = MismatchConfig()
    _force_dot_v: float = 0.0  # sum of a_ext . v over the drag samples ((m/s^2) (m/s))
    _speed2: float = 0.0  # sum of |v|^2 ((m/s)^2)
    _samples: int = 0
    reported: list[str] | None = None  # the reasons of the first mismatch, once there was one

    def observe(self, ekf: EKF) -> list[str]:
        """Take the filter's estimate now; the reasons the file is wrong the first time there are
        any (kept in ``reported``), else []."""
        disturbance = ekf.disturbance()
        if disturbance is None:
            return []
        force = disturbance.force_mps2
        airspeed = _airspeed(ekf)[:2]
        if float(np.hypot(*airspeed)) >= self.config.min_speed_mps:
            self._force_dot_v += float(force[:2] @ airspeed)
            self._speed2 += float(airspeed @ airspeed)
            self._samples += 1
        if self.reported is not None:  # once a flight: no reasons worked out every cycle after it
            return []
        reasons = self.reasons(ekf)
        if reasons:
            self.reported = reasons
        return reasons

    def reasons(self, ekf: EKF) -> list[str]:
        """Why the estimate says the file is wrong now ([] if it does not)."""
        c, params, estimates = self.config, ekf.params, self.estimates(ekf)
        if estimates is None:
            return []
        reasons = []
        scale, sigma = estimates["thrust_scale"], estimates["thrust_scale_std"]
        if abs(scale - 1.0) > max(c.scale_tolerance, 3.0 * sigma):
            mass = estimates["mass_kg"]
            mass_text = "" if mass is None else f"; mass {mass:.3g} kg if the motors are the file's"
            reasons.append(f"thrust scale {scale:.2f}, the file's 1 ({params.mass_kg:g} kg{mass_text})")
        drag = estimates["drag_k_v"]
        if drag is not None and abs(drag - params.k_v) > c.drag_tolerance * params.k_v:
            reasons.append(f"drag {drag:.3g} N s/m, the file's {params.k_v:g}")
        nis = ekf.camera_nis_mean()
        if nis > c.nis_limit:
            reasons.append(f"camera mean NIS {nis:.2f} per component (1 if the model is right)")
        return reasons

    def estimates(self, ekf: EKF) -> dict[str, Any] | None:
        """The vehicle as the estimate has it, beside the file's (None without a disturbance state)."""
        d = ekf.disturbance()
        if d is None:
            return None
        params, scale = ekf.params, d.thrust_scale
        drag = None
        if self._samples >= DRAG_SAMPLES_MIN and self._speed2 > 0.0:
            drag = params.k_v - params.mass_kg * self._force_dot_v / self._speed2
        return {
            "thrust_scale": round(scale, 4),
            "thrust_scale_std": round(d.thrust_scale_std, 4),
            "mass_kg": round(params.mass_kg / scale, 4) if scale > 0 else None,
            "mass_kg_file": params.mass_kg,
            "drag_k_v": None if drag is None else round(drag, 4),
            "drag_k_v_file": params.k_v,
            "force_mps2": [round(float(f), 4) for f in d.force_mps2],
            "force_std_mps2": [round(float(s), 4) for s in d.force_std_mps2],
            "camera_nis_mean": round(ekf.camera_nis_mean(), 3),
        }


def _airspeed(ekf: EKF) -> np.ndarray:
    """v - wind (world ENU, m/s), the ground velocity without a wind state."""
    wind = ekf.wind_enu_mps()
    return ekf.x[V] if wind is None else ekf.x[V] - wind
