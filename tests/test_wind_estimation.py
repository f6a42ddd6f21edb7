"""The companion's wind state (docs/wind.md, ``--estimate-wind``): in a constant wind the EKF's
estimate of the horizontal wind converges to the true wind soon after take-off, stays there, and
the standard deviation it reports covers its error; on both physics backends.

The flights are in-process (:func:`companion.tools.inprocess.fly_in_process`: the simulator, the
EKF and the controller in lock-step, no sockets): take off under the overhead camera, climb to
1.5 m and hover there in a mean wind with no gusts, so the true wind is the configured mean at
every instant. Time is counted from take-off, the first cycle the controller flies (the EKF has
then had its idle periods on the floor); the vehicle leaves the floor about 0.3 s (paper) and
0.75 s (rotorpy) later.
"""

from dataclasses import dataclass

import numpy as np
import pytest

from companion.control.controller import ControllerConfig
from companion.control.quadrotor_lqg import QuadrotorLqgConfig
from companion.models import quadrotor as quad
from companion.models.wind import WIND, WindModel
from companion.tools.inprocess import (
    CycleRecord,
    FlightStatus,
    InProcessConfig,
    fly_in_process,
    mission_physics,
)
from mission.schema import Mission
from mission.world import World
from sim_vehicle.config import PhysicsConfig, WindConfig

# Take off and hover 1.5 m up under the overhead camera (at 5, 2.5, 4 m), in an empty lab.
HOVER = Mission(
    version=1,
    vehicle=1,
    name="hover-in-wind",
    world=World(),
    path=np.array([[5.0, 2.5, 0.0], [5.0, 2.5, 1.5]]),
    goal_tolerance_m=0.3,
    p_bar=0.03,
    noise_scale=1.0,
)
FLIGHT_S = 10.0  # from take-off; the hover goal is reached after 2.1 s (paper) to 2.8 s (rotorpy)
SETTLED_S = 3.0  # from then on the estimate must be converged
BOUND_MPS = 0.6  # |estimated - true horizontal wind| at every cycle once settled
MEAN_BOUND_MPS = 0.15  # |mean of that error| over the settled cycles (a bias)
SIGMA_BOUND_MPS = 0.25  # each horizontal axis' reported std once settled (the prior is 1 m/s)
WITHIN_3_SIGMA = 0.98  # the fraction of settled cycles whose error is within 3 sigma on both axes

BACKENDS = [
    pytest.param("paper", "paper", id="paper"),
    pytest.param("rotorpy", "hummingbird", id="rotorpy-hummingbird"),
]
WINDS = [
    pytest.param((1.5, 1.0), 0, id="1.5E-1N-seed0"),
    pytest.param((-1.0, -1.5), 1, id="1W-1.5S-seed1"),
]


@dataclass(frozen=True)
class Hover:
    """One hover flight, cycle by cycle after each EKF update."""

    status: FlightStatus
    state_dim: int  # of the EKF's x-hat: 16 with the wind state, 13 without
    time_s: np.ndarray  # (n,) from take-off
    wind_error_mps: np.ndarray | None  # (n, 2) estimated minus true horizontal wind; None without the state
    wind_sigma_mps: np.ndarray | None  # (n, 2) its reported standard deviations (sqrt of P's diagonal)
    velocity_error_mps: np.ndarray  # (n, 2) estimated minus true horizontal velocity
    take_off_wind_mps: np.ndarray | None  # (3,) the wind estimate at take-off, after the idle periods
    take_off_sigma_mps: np.ndarray | None  # (3,) its standard deviations then

    @property
    def settled(self) -> np.ndarray:
        return self.time_s >= SETTLED_S


def _hover(
    backend: str, airframe: str, wind_en: tuple[float, float], seed: int, lqg: QuadrotorLqgConfig
) -> Hover:
    cycles: list[CycleRecord] = []
    wind_state = lqg.wind is not None
    wind = WindConfig((*wind_en, 0.0), "none")  # no gusts: the true wind is the mean throughout
    physics = mission_physics(HOVER, PhysicsConfig(backend=backend, airframe=airframe, wind=wind))
    controller = ControllerConfig(lqg=lqg)
    result = fly_in_process(
        HOVER,
        physics,
        controller,
        seed=seed,
        config=InProcessConfig(max_time_s=FLIGHT_S, hover_after_goal_s=FLIGHT_S),
        observer=cycles.append,
    )
    take_off_s = cycles[0].time_before_s
    x_hat = np.array([c.x_hat for c in cycles])
    truth = np.array([c.period.truth[-1].state for c in cycles])  # at the camera sample, as x_hat
    error, sigma, take_off_wind, take_off_sigma = None, None, None, None
    if wind_state:
        error = x_hat[:, WIND][:, :2] - np.asarray(wind_en)
        sigma = np.sqrt(np.array([np.diag(c.P[WIND, WIND])[:2] for c in cycles]))
        take_off_wind = cycles[0].x_before[WIND]
        take_off_sigma = np.sqrt(np.diag(cycles[0].P_before[WIND, WIND]))
    return Hover(
        status=result.status,
        state_dim=x_hat.shape[1],
        time_s=np.array([c.time_s - take_off_s for c in cycles]),
        wind_error_mps=error,
        wind_sigma_mps=sigma,
        velocity_error_mps=x_hat[:, quad.V][:, :2] - truth[:, quad.V][:, :2],
        take_off_wind_mps=take_off_wind,
        take_off_sigma_mps=take_off_sigma,
    )


@pytest.mark.slow
@pytest.mark.parametrize("wind_en, seed", WINDS)
@pytest.mark.parametrize("backend, airframe", BACKENDS)
def test_the_wind_estimate_converges_to_a_constant_wind(backend, airframe, wind_en, seed):
    """Hovering in a constant 1.8 m/s wind (1.5 m/s east and 1 m/s north, or 1 m/s west and 1.5 m/s
    south, no gusts), the estimated horizontal wind is within 0.6 m/s of the truth by 3 s after
    take-off and stays within it to the end of the 10 s flight; its mean error over that time is
    below 0.15 m/s, and its reported sigma (below 0.25 m/s per axis, from the 1 m/s prior) covers
    the error: within 3 sigma on both axes at 98 % of the cycles and at the last one.

    Measured, seeds 0-5 in both winds (the bounds are about twice the worst of these), before the
    disturbance states (issue 26) shared the unmodelled horizontal force with the wind; with them
    (seeds 0-3, 2026-12-25) the settled sigma is 0.19-0.20 m/s on the paper backend and 0.13-0.16
    m/s on rotorpy, the max error from 3 s 0.26-0.36 and 0.22-0.35 m/s:

    | backend | error < 0.6 m/s from | max error from 3 s | mean error | sigma | within 3 sigma (max) |
    |---|---|---|---|---|---|
    | paper | 0.13-0.17 s | 0.21-0.28 m/s | 0.00-0.03 m/s | 0.093 m/s | 100 % (2.8 sigma) |
    | rotorpy hummingbird | 0.60-1.20 s | 0.22-0.30 m/s | 0.06-0.08 m/s | 0.076 m/s | 99.1-100 % (3.6 sigma) |

    The rotorpy Hummingbird's aerodynamics are not the model's linear drag, and its estimate runs
    0.06-0.08 m/s downwind of the truth. At take-off, after the idle periods on the floor, the
    estimate is still the prior (zero, with the prior's 1 m/s sigma): a vehicle resting on the
    floor reads no drag, so the floor teaches the filter nothing about the wind (it used to learn
    a confident still air there, 10-17 sigma wrong at take-off), and the bound is not met
    trivially. The velocity estimate is
    unbiased (mean error below 0.011 m/s measured, asserted below 0.05 m/s)."""
    lqg = QuadrotorLqgConfig(wind=WindModel())  # and the disturbance, as every airframe flies
    hover = _hover(backend, airframe, wind_en, seed, lqg)
    assert hover.status is FlightStatus.GOAL_REACHED  # took off and holds the hover in the wind
    assert hover.state_dim == lqg.states.n == 20
    error_mps = np.linalg.norm(hover.wind_error_mps, axis=1)
    settled = hover.settled
    assert hover.time_s[-1] >= FLIGHT_S - 0.1 and settled.sum() >= 200
    # at take-off: still the prior, so the convergence below is the flight's
    assert np.all(np.abs(hover.take_off_wind_mps) < 0.05), hover.take_off_wind_mps
    assert np.all(hover.take_off_sigma_mps > 0.9 * WindModel().std_mps), hover.take_off_sigma_mps
    assert error_mps[settled].max() < BOUND_MPS, error_mps[settled].max()
    assert np.linalg.norm(hover.wind_error_mps[settled].mean(axis=0)) < MEAN_BOUND_MPS
    sigma = hover.wind_sigma_mps[settled]
    assert sigma.max() < SIGMA_BOUND_MPS
    within = np.all(np.abs(hover.wind_error_mps[settled]) < 3.0 * sigma, axis=1)
    assert within.mean() >= WITHIN_3_SIGMA, within.mean()
    assert within[-1]
    assert np.linalg.norm(hover.velocity_error_mps[settled].mean(axis=0)) < 0.05


@pytest.mark.slow
def test_without_the_wind_state_the_velocity_estimate_carries_the_wind_unless_the_disturbance_does():
    """The negative: the same hover (paper backend, 1 m/s west and 1.5 m/s south) with the EKF's
    13 states has no wind estimate, and it reads the drag of the wind as velocity: from 3 s after
    take-off its horizontal velocity estimate is biased by more than 0.75 m/s, against the wind
    (measured 1.60-1.70 m/s within 8 degrees of -wind, seeds 0-5; on rotorpy 1.82-1.85 m/s, seeds
    0-2). The same flight with the wind state is unbiased (the test above). In the other wind
    (1.5 m/s east, 1 m/s north) the 13-state filter is erratic, with a bias of 0.07-1.65 m/s over
    seeds 0-5, so the check flies this one. With the disturbance (issue 26, the default for every
    airframe: 17 states, no wind state) the external acceleration takes the wind's drag instead, and
    the velocity estimate is unbiased again (below 0.05 m/s)."""
    wind_en = np.array([-1.0, -1.5])
    hover = _hover("paper", "paper", tuple(wind_en), 1, QuadrotorLqgConfig(disturbance=None))
    assert hover.state_dim == quad.N_STATE and hover.wind_error_mps is None
    bias = hover.velocity_error_mps[hover.settled].mean(axis=0)
    assert np.linalg.norm(bias) > 0.75, bias
    assert bias @ -wind_en / (np.linalg.norm(bias) * np.linalg.norm(wind_en)) > 0.9, bias
    hover = _hover("paper", "paper", tuple(wind_en), 1, QuadrotorLqgConfig())
    assert hover.state_dim == 17
    assert np.linalg.norm(hover.velocity_error_mps[hover.settled].mean(axis=0)) < 0.05
