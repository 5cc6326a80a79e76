"""Rotation conversions: properties over many random rotations, edge angles and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from smplx.lbs import batch_rodrigues

from fmocap_jax.geometry.rotation import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rot6d,
    rot6d_to_matrix,
)

# Jitted once: eager op-by-op dispatch would dominate the property tests' run time.
aa_to_mat = jax.jit(axis_angle_to_matrix)
mat_to_aa = jax.jit(matrix_to_axis_angle)
r6_to_mat = jax.jit(rot6d_to_matrix)

finite = st.floats(-4.0, 4.0, allow_nan=False, width=64)
vec3 = st.tuples(finite, finite, finite).map(np.array)


def _unit_axis_angles(rng, n, angles):
    axis = rng.normal(size=(n, 3))
    return axis / np.linalg.norm(axis, axis=1, keepdims=True) * np.asarray(angles)[:, None]


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_axis_angle_to_matrix_is_a_rotation(v):
    r = np.asarray(aa_to_mat(jnp.asarray(v)))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec3)
def test_round_trip_matrix_axis_angle_matrix(v):
    r = aa_to_mat(jnp.asarray(v))
    np.testing.assert_allclose(aa_to_mat(mat_to_aa(r)), r, atol=1e-10)


def test_matches_smplx_rodrigues():
    v = np.random.default_rng(0).normal(size=(500, 3)) * 1.5
    ours = jax.vmap(axis_angle_to_matrix)(jnp.asarray(v))
    ref = batch_rodrigues(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(ours, ref, atol=1e-7)  # smplx's +1e-8 in the norm is the difference


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 1e-3, 0.5, np.pi / 2, np.pi - 1e-3, np.pi - 1e-7, np.pi])
def test_axis_angle_round_trip_at_edge_angles(angle):
    v = _unit_axis_angles(np.random.default_rng(1), 50, np.full(50, angle))
    back = jax.vmap(matrix_to_axis_angle)(jax.vmap(axis_angle_to_matrix)(jnp.asarray(v)))
    if angle < np.pi - 1e-6:
        np.testing.assert_allclose(back, v, atol=1e-9)
    else:  # at pi, v and -v are the same rotation
        np.testing.assert_allclose(np.abs(np.asarray(back)), np.abs(v), atol=2e-7)
        np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=1e-9)


def test_float32_round_trip_near_zero_and_pi():
    rng = np.random.default_rng(2)
    v = _unit_axis_angles(rng, 200, rng.choice([1e-7, 1e-4, 1e-2, 3.0, 3.14], 200)).astype(np.float32)
    back = jax.vmap(matrix_to_axis_angle)(jax.vmap(axis_angle_to_matrix)(jnp.asarray(v)))
    assert back.dtype == jnp.float32
    np.testing.assert_allclose(back, v, atol=2e-3)  # float32 near pi: the axis is ill-conditioned
    small = np.linalg.norm(v, axis=1) < 0.1
    np.testing.assert_allclose(back[small], v[small], atol=1e-7)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_gradients_finite_and_correct_at_zero(dtype):
    zero = jnp.zeros(3, dtype)
    jac = jax.jit(jax.jacfwd(axis_angle_to_matrix))(zero)
    jac_rev = jax.jit(jax.jacrev(axis_angle_to_matrix))(zero)
    # d R / d v_k at 0 is skew(e_k).
    expected = np.stack([np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]]),
                         np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]]),
                         np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]])], axis=-1)
    np.testing.assert_allclose(jac, expected, atol=1e-6)
    np.testing.assert_allclose(jac_rev, expected, atol=1e-6)
    hess = jax.jit(jax.hessian(lambda v: axis_angle_to_matrix(v).sum()))(zero)
    assert np.isfinite(hess).all()
    grad_inv = jax.jit(jax.jacfwd(matrix_to_axis_angle))(jnp.eye(3, dtype=dtype))
    assert np.isfinite(grad_inv).all()
    g = jax.jit(jax.grad(lambda v: matrix_to_axis_angle(axis_angle_to_matrix(v)).sum()))(zero)
    np.testing.assert_allclose(g, np.ones(3), atol=1e-6)  # the round trip is the identity map


@pytest.mark.parametrize("scale", [0.0, 1e-5, 1e-3, 0.3, 2.0])
def test_gradients_match_finite_differences(scale):
    v = jnp.asarray(_unit_axis_angles(np.random.default_rng(3), 1, [scale])[0] + 0.0)
    check_grads(aa_to_mat, (v,), order=2, modes=("fwd", "rev"), eps=1e-6, atol=1e-5, rtol=1e-5)
    if scale > 0:
        r = aa_to_mat(v)
        check_grads(mat_to_aa, (r,), order=1, modes=("fwd", "rev"), eps=1e-7, atol=1e-4, rtol=1e-4)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=6, max_size=6))
def test_rot6d_gives_rotations_and_round_trips(x):
    x = np.array(x)
    if np.linalg.norm(x[0::2]) < 1e-3 or np.linalg.norm(np.cross(x[0::2], x[1::2])) < 1e-3:
        return  # degenerate input: the two columns are (nearly) parallel
    r = np.asarray(r6_to_mat(jnp.asarray(x)))
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(r[:, 0], x[0::2] / np.linalg.norm(x[0::2]), atol=1e-9)  # column layout
    np.testing.assert_allclose(r6_to_mat(matrix_to_rot6d(jnp.asarray(r))), r, atol=1e-9)


def test_rot6d_matches_spin_layout():
    """SPIN reshapes the 6 numbers to (3, 2) row-major and Gram-Schmidts the two columns."""
    x = np.random.default_rng(4).normal(size=(100, 6))
    t = torch.from_numpy(x).view(-1, 3, 2)
    b1 = torch.nn.functional.normalize(t[:, :, 0], dim=1)
    a2 = t[:, :, 1]
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=1)
    ref = torch.stack([b1, b2, torch.cross(b1, b2, dim=1)], dim=-1).numpy()
    np.testing.assert_allclose(jax.vmap(rot6d_to_matrix)(jnp.asarray(x)), ref, atol=1e-12)


def test_rank_errors_are_clear():
    with pytest.raises(ValueError, match="jax.vmap"):
        axis_angle_to_matrix(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="jax.vmap"):
        rot6d_to_matrix(jnp.zeros(5))
