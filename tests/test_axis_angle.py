"""axis_angle (log), rotation (exp) and yaw_of against scipy's Rotation over the whole ball |r| <= pi.

Angles are drawn densely next to 0 and next to pi (10^-k away, k up to 16, and exactly 0 and pi),
about arbitrary axes and about axes with zero components (a heading of pi is r = (0, 0, pi)).
Exactly at pi the rotations of r and -r coincide, so there either is the answer.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from companion.models import quadrotor as quad

MATRIX_TOL = 1e-12  # |rotation(axis_angle(M)) - M| (entries), and scipy's matrix against rotation's
VECTOR_TOL = 1e-12  # |axis_angle(M) - r|
SIGN_FREE_TOL = 1e-12  # within this of pi, r and -r are the same rotation to within MATRIX_TOL


def _unit(v):
    n = math.sqrt(sum(c * c for c in v))
    return np.array(v) / n


_component = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
_generic_axes = st.tuples(_component, _component, _component).filter(lambda v: sum(c * c for c in v) > 1e-6)
# axes in a coordinate plane or along an axis (some components exactly zero), as a level heading is
_sparse_axes = st.tuples(_component, _component, _component, st.sampled_from(range(1, 7))).map(
    lambda t: tuple(c if t[3] >> (i % 3) & 1 else 0.0 for i, c in enumerate(t[:3]))
)
axes = st.one_of(_generic_axes, _sparse_axes.filter(lambda v: sum(c * c for c in v) > 1e-6)).map(_unit)
_away = st.floats(0.0, 16.0).map(lambda k: 10.0**-k)  # 1 down to 1e-16
angles = st.one_of(
    st.floats(0.0, math.pi),
    _away.map(lambda d: d * 1e-3),  # next to 0: 1e-3 .. 1e-19
    _away.map(lambda d: max(math.pi - d, 0.0)),  # next to pi: pi - 1 .. pi (pi - 1e-16 rounds to pi)
    st.sampled_from(
        [0.0, 5e-324, 1e-300, 1e-8, math.pi / 2, 2 * math.pi / 3, math.pi, math.nextafter(math.pi, 0)]
    ),
)
rotvecs = st.tuples(axes, angles, st.booleans()).map(lambda t: (-1.0 if t[2] else 1.0) * t[1] * t[0])


def _same_up_to_pi(r, r_ref):
    """|r - r_ref|, or |r + r_ref| when r_ref is (within SIGN_FREE_TOL) a rotation by pi."""
    err = float(np.max(np.abs(r - r_ref)))
    if math.pi - float(np.linalg.norm(r_ref)) <= SIGN_FREE_TOL:
        err = min(err, float(np.max(np.abs(r + r_ref))))
    return err


def _assert_in_ball(r):
    assert np.all(np.isfinite(r))
    assert float(np.linalg.norm(r)) <= math.pi * (1.0 + 1e-15)


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(rotvecs)
def test_rotation_matches_scipy(r):
    """exp: the project's Rodrigues formula against scipy's, near 0 and pi included."""
    np.testing.assert_allclose(quad.rotation(r), Rotation.from_rotvec(r).as_matrix(), rtol=0, atol=MATRIX_TOL)


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(rotvecs)
def test_matrix_to_axis_angle_to_matrix(r0):
    """M -> r -> M: axis_angle of scipy's matrix is scipy's rotation vector (r or -r at pi), in the
    ball, and maps back to M."""
    M = Rotation.from_rotvec(r0).as_matrix()
    r = quad.axis_angle(M)
    _assert_in_ball(r)
    np.testing.assert_allclose(quad.rotation(r), M, rtol=0, atol=MATRIX_TOL)
    np.testing.assert_allclose(Rotation.from_rotvec(r).as_matrix(), M, rtol=0, atol=MATRIX_TOL)
    assert _same_up_to_pi(r, Rotation.from_matrix(M).as_rotvec()) <= VECTOR_TOL


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(rotvecs)
def test_axis_angle_to_matrix_to_axis_angle(r0):
    """r -> M -> r: axis_angle inverts rotation over the whole ball (r or -r at pi)."""
    r = quad.axis_angle(quad.rotation(r0))
    _assert_in_ball(r)
    assert _same_up_to_pi(r, r0) <= VECTOR_TOL


@pytest.mark.slow
@settings(max_examples=1000, deadline=None)
@given(rotvecs)
def test_axis_angle_of_scipys_random_rotations(r0):
    """Rotations scipy builds from quaternions (not from rotation vectors): the same round trip."""
    M = Rotation.from_quat(np.r_[r0, 1.0 - float(np.dot(r0, r0)) / 10.0]).as_matrix()
    r = quad.axis_angle(M)
    _assert_in_ball(r)
    np.testing.assert_allclose(quad.rotation(r), M, rtol=0, atol=MATRIX_TOL)
    assert _same_up_to_pi(r, Rotation.from_matrix(M).as_rotvec()) <= VECTOR_TOL


@pytest.mark.slow
@settings(max_examples=2000, deadline=None)
@given(
    st.one_of(
        st.floats(-math.pi, math.pi),
        _away.map(lambda d: math.pi - d),
        _away.map(lambda d: d - math.pi),
    ),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
)
def test_heading_near_pi_round_trips(yaw, roll, pitch):
    """A tilted vehicle facing (nearly) backwards: axis_angle keeps its attitude, and yaw_of its
    heading (scipy's intrinsic z-y-x yaw; -pi and pi are the same heading)."""
    M = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    r = quad.axis_angle(M)
    _assert_in_ball(r)
    np.testing.assert_allclose(quad.rotation(r), M, rtol=0, atol=MATRIX_TOL)
    assert abs(math.remainder(quad.yaw_of(r) - yaw, 2.0 * math.pi)) <= 1e-12
    level = np.array([0.0, 0.0, yaw])
    assert abs(math.remainder(quad.yaw_of(level) - yaw, 2.0 * math.pi)) <= 1e-15


def test_exactly_pi_about_the_axes_and_diagonals():
    """Rotations by exactly pi (M = 2 a a^T - I, symmetric: no sign to read from M - M^T)."""
    for a in [*np.eye(3), *(_unit(v) for v in [(1, 1, 0), (1, -1, 0), (0, 1, -1), (1, 1, 1), (1, -2, 3)])]:
        M = 2.0 * np.outer(a, a) - np.eye(3)
        r = quad.axis_angle(M)
        _assert_in_ball(r)
        assert _same_up_to_pi(r, math.pi * a) <= VECTOR_TOL
        np.testing.assert_allclose(quad.rotation(r), M, rtol=0, atol=MATRIX_TOL)


def test_identity_and_tiny_angles():
    np.testing.assert_array_equal(quad.axis_angle(np.eye(3)), np.zeros(3))
    for theta in (1e-300, 1e-16, 1e-12, 1e-9, 1e-7, 1e-5):
        r0 = theta * _unit((0.3, -0.5, 0.8))
        np.testing.assert_allclose(quad.axis_angle(quad.rotation(r0)), r0, rtol=1e-9, atol=0)
