"""Temporal smoothing: the paper's per-dimension kernel filter and the rotation-aware (SO(3)) variant."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from fmocap_jax.integration.smoothing import (
    PAPER_SMOOTHING_KERNEL,
    smooth_axis_angles,
    smooth_rotations,
    smooth_sequence,
)
from fmocap_jax.geometry.rotation import axis_angle_to_matrix, matrix_to_axis_angle

K = np.asarray(PAPER_SMOOTHING_KERNEL)
seq = jax.jit(smooth_sequence)
aa_smooth = jax.jit(smooth_axis_angles, static_argnames=("rotation_aware", "iterations"))


def _values(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape))


def _reference(x, w=None, kernel=K):
    """Direct numpy loop of the renormalised weighted average (no padding tricks)."""
    x = np.asarray(x)
    w = np.ones(len(x)) if w is None else np.asarray(w)
    h = len(kernel) // 2
    out = np.empty_like(x)
    for t in range(len(x)):
        num, den = np.zeros_like(x[0]), 0.0
        for i in range(-h, h + 1):
            if 0 <= t + i < len(x) and w[t + i] != 0:
                num = num + kernel[i + h] * w[t + i] * x[t + i]
                den += kernel[i + h] * w[t + i]
        out[t] = num / den if den != 0 else x[t]
    return out


def _geodesic(a, b):
    """(...) rotation angles between two stacks of (..., 3, 3) rotations (atan2: accurate near 0)."""
    rel = np.einsum("...ji,...jk->...ik", np.asarray(a), np.asarray(b))
    skew = rel - np.swapaxes(rel, -1, -2)
    sin = 0.5 * np.linalg.norm(np.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]], -1), axis=-1)
    return np.arctan2(sin, (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0)


def test_interior_frames_match_numpy():
    x = _values((12, 4, 2))
    out = np.asarray(seq(x))
    xn = np.asarray(x)
    for t in range(2, 10):
        # The paper's weights sum to 1.1, not 1: interior frames are divided by 1.1 too.
        expected = sum(K[j] * xn[t + j - 2] for j in range(5)) / 1.1
        np.testing.assert_allclose(out[t], expected, rtol=1e-12, atol=1e-12)
    assert out.shape == x.shape and out.dtype == x.dtype


def test_end_frames_are_renormalised():
    x = _values((9, 3), seed=1)
    out, xn = np.asarray(seq(x)), np.asarray(x)
    np.testing.assert_allclose(out[0], (0.5 * xn[0] + 0.2 * xn[1] + 0.1 * xn[2]) / 0.8, rtol=1e-12)
    np.testing.assert_allclose(out[1], (0.2 * xn[0] + 0.5 * xn[1] + 0.2 * xn[2] + 0.1 * xn[3]) / 1.0, rtol=1e-12)
    np.testing.assert_allclose(out[-1], (0.5 * xn[-1] + 0.2 * xn[-2] + 0.1 * xn[-3]) / 0.8, rtol=1e-12)
    np.testing.assert_allclose(out, _reference(xn), rtol=1e-12, atol=1e-12)


def test_short_clip_and_float32_dtype():
    x = _values((2, 3), seed=2).astype(jnp.float32)  # shorter than the kernel
    out = seq(x)
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(out, _reference(np.asarray(x, np.float64)), rtol=1e-6)


def test_constant_unchanged_and_ramp_unchanged_in_interior():
    const = jnp.broadcast_to(jnp.asarray([1.5, -2.0, 0.25]), (10, 3))
    np.testing.assert_allclose(seq(const), const, rtol=1e-14)
    ramp = jnp.arange(10.0)[:, None] * jnp.asarray([[1.0, -3.0]]) + jnp.asarray([[0.5, 2.0]])
    out = np.asarray(seq(ramp))
    np.testing.assert_allclose(out[2:-2], np.asarray(ramp)[2:-2], rtol=1e-13)
    assert not np.allclose(out[0], ramp[0])  # the one-sided end window biases a ramp


def test_zero_weight_frame_with_garbage_is_ignored():
    x = np.asarray(_values((12, 3), seed=3))
    w = np.ones(12)
    w[5] = 0.0
    expected = _reference(x, w)
    for garbage in (1e6, np.nan, np.inf):
        xg = x.copy()
        xg[5] = garbage
        out = np.asarray(seq(jnp.asarray(xg), frame_weights=jnp.asarray(w)))
        np.testing.assert_allclose(np.delete(out, 5, 0), np.delete(expected, 5, 0), rtol=1e-12)
        np.testing.assert_allclose(out[5], expected[5], rtol=1e-12)  # filled from its neighbours
        # Gradients stay finite too (the garbage frame gets zero gradient).
        g = jax.grad(lambda v: seq(v, frame_weights=jnp.asarray(w)).sum())(jnp.asarray(xg))
        assert np.all(np.isfinite(g)) and np.all(np.asarray(g)[5] == 0.0)


def test_soft_frame_weights_match_reference():
    x = np.asarray(_values((11, 2), seed=4))
    w = np.random.default_rng(5).uniform(0.1, 1.0, size=11)
    np.testing.assert_allclose(seq(jnp.asarray(x), frame_weights=jnp.asarray(w)), _reference(x, w), rtol=1e-12)


def test_all_zero_window_keeps_own_value():
    x = _values((12, 3), seed=6)
    w = jnp.asarray(np.r_[np.ones(3), np.zeros(7), np.ones(2)])  # frames 3..9 missing
    out = np.asarray(seq(x, frame_weights=w))
    np.testing.assert_array_equal(out[5:8], np.asarray(x)[5:8])  # windows 3..7, 4..8, 5..9 are empty
    np.testing.assert_allclose(out, _reference(x, w), rtol=1e-12)
    g = jax.grad(lambda v, k: seq(v, k, w).sum(), argnums=(0, 1))(x, jnp.asarray(K))
    assert all(np.all(np.isfinite(gi)) for gi in g)
    np.testing.assert_array_equal(np.asarray(g[0])[5:8], 1.0)  # own value passes straight through


def test_kernel_values_do_not_recompile():
    traces = []

    @jax.jit
    def f(x, kernel):
        traces.append(1)
        return smooth_sequence(x, kernel)

    x = _values((8, 2), seed=7)
    a = f(x, jnp.asarray(K))
    b = f(x, jnp.asarray([0.2, 0.2, 0.2, 0.2, 0.2]))
    f(x, jnp.asarray([0.0, 0.25, 0.5, 0.25, 0.0]))
    assert len(traces) == 1
    np.testing.assert_allclose(b, _reference(x, kernel=np.full(5, 0.2)), rtol=1e-12)
    assert not np.allclose(a, b)
    f(x, jnp.asarray([0.25, 0.5, 0.25]))  # a new length is a new shape: one retrace
    assert len(traces) == 2


def test_gradients_match_finite_differences():
    x = _values((7, 2), seed=8)
    w = jnp.asarray([1.0, 0.5, 0.0, 1.0, 1.0, 0.3, 1.0])
    f = jax.jit(lambda v, k: smooth_sequence(v, k, w))
    check_grads(f, (x, jnp.asarray(K)), order=1, modes=("rev",), eps=1e-6)
    check_grads(seq, (x, jnp.asarray([0.3, 0.1, 0.9])), order=1, modes=("rev",), eps=1e-6)


def test_vmap_equals_loop():
    xs = _values((4, 9, 3, 2), seed=9)
    ws = jnp.asarray(np.random.default_rng(10).uniform(0.0, 1.0, size=(4, 9)))
    batched = jax.jit(jax.vmap(smooth_sequence, in_axes=(0, None, 0)))(xs, jnp.asarray(K), ws)
    for b in range(4):
        np.testing.assert_allclose(batched[b], seq(xs[b], frame_weights=ws[b]), rtol=1e-13)


@pytest.mark.parametrize("kernel", [(0.25, 0.5, 0.25, 0.0), ((0.1, 0.8, 0.1),), (), np.ones((3, 3))])
def test_invalid_kernel_raises(kernel):
    x = jnp.zeros((6, 3))
    with pytest.raises(ValueError, match="odd length"):
        smooth_sequence(x, jnp.asarray(kernel))
    with pytest.raises(ValueError, match="odd length"):
        smooth_rotations(jnp.broadcast_to(jnp.eye(3), (6, 3, 3)), jnp.asarray(kernel))


def test_invalid_shapes_raise():
    with pytest.raises(ValueError):
        smooth_sequence(jnp.float64(1.0))
    with pytest.raises(ValueError):
        smooth_sequence(jnp.zeros((6, 3)), frame_weights=jnp.ones(5))
    with pytest.raises(ValueError):
        smooth_rotations(jnp.zeros((6, 3, 4)))
    with pytest.raises(ValueError):
        smooth_axis_angles(jnp.zeros((6, 4)))


# ----------------------------------------------------------------------------- rotations
# Every rotation test uses clips of shape (T, J) = (10, 2), always with explicit frame weights, so
# that the few jitted functions below compile once each (the SO(3) graphs are slow to compile).

T, J = 10, 2
ONES = jnp.ones(T)
rot = jax.jit(smooth_rotations, static_argnames="iterations")
aa_aware = jax.jit(lambda a, k, w: smooth_axis_angles(a, k, w, rotation_aware=True))
aa_to_mat = jax.jit(jax.vmap(jax.vmap(axis_angle_to_matrix)))
mat_to_aa = jax.jit(jax.vmap(jax.vmap(matrix_to_axis_angle)))
# Gradient of <c, output> w.r.t. the matrices and the kernel (one graph: SO(3) gradients are slow
# to compile, so the gradient tests share it).
rot_grad = jax.jit(jax.grad(lambda m, k, w, c: jnp.sum(c * smooth_rotations(m, k, w)), argnums=(0, 1)))
KJ = jnp.asarray(K)


def _aa(seed, scale):
    return scale * _values((T, J, 3), seed=seed)


def test_rotations_are_orthonormal():
    out = np.asarray(rot(aa_to_mat(_aa(12, 2.0)), KJ, ONES))  # large, arbitrary rotations
    assert out.shape == (T, J, 3, 3)
    eye = np.broadcast_to(np.eye(3), out.shape)
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", out, out), eye, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_constant_rotations_unchanged():
    aa = jnp.broadcast_to(jnp.asarray([[0.3, -1.2, 2.0], [0.0, 0.0, 0.0]]), (T, J, 3))
    const = aa_to_mat(aa)
    np.testing.assert_allclose(rot(const, KJ, ONES), const, atol=1e-14)
    np.testing.assert_allclose(aa_aware(aa, KJ, ONES), aa, atol=1e-13)


def test_small_rotations_agree_with_naive_smoothing():
    aa = 0.05 / np.sqrt(3.0) * jnp.clip(_values((T, J, 3), seed=13), -1.0, 1.0)  # angles < 0.05 rad
    naive = aa_smooth(aa, KJ, ONES)
    aware = aa_aware(aa, KJ, ONES)
    np.testing.assert_allclose(aware, naive, atol=1e-3)
    assert not np.allclose(aware, naive, atol=1e-9)  # they are different filters, just close


def test_angles_crossing_pi():
    axes = np.asarray([[1.0, 2.0, -2.0], [0.0, 0.6, 0.8]]) / np.asarray([[3.0], [1.0]])
    theta = np.stack([np.linspace(2.9, 3.4, T), np.linspace(3.5, 2.95, T)], axis=1)  # (T, J)
    aa = mat_to_aa(aa_to_mat(jnp.asarray(theta[..., None] * axes[None])))
    flipped = np.einsum("tjc,jc->tj", np.asarray(aa), axes) < 0
    np.testing.assert_array_equal(flipped, theta > np.pi)  # the canonical vector flips sign
    expected = aa_to_mat(seq(jnp.asarray(theta))[..., None] * jnp.asarray(axes)[None])

    aware = aa_to_mat(aa_aware(aa, KJ, ONES))
    np.testing.assert_allclose(_geodesic(aware, expected), 0.0, atol=1e-7)
    np.testing.assert_allclose(rot(aa_to_mat(aa), KJ, ONES), expected, atol=1e-12)
    naive = aa_to_mat(aa_smooth(aa, KJ, ONES))
    assert _geodesic(naive, expected).min(axis=0).max() < 1e-9  # frames far from the flip: fine
    assert np.all(_geodesic(naive, expected).max(axis=0) > 1.0)  # averaging across the flip breaks


def test_rotation_frame_weights():
    aa = _aa(14, 0.4)
    w = np.ones(T)
    w[4] = 0.0
    r = np.asarray(aa_to_mat(aa))
    clean = np.asarray(rot(jnp.asarray(r), KJ, jnp.asarray(w)))
    cot = _values((T, J, 3, 3), seed=16)
    for garbage in (np.zeros((J, 3, 3)), np.full((J, 3, 3), np.nan)):
        rg = r.copy()
        rg[4] = garbage
        out = np.asarray(rot(jnp.asarray(rg), KJ, jnp.asarray(w)))
        np.testing.assert_allclose(out, clean, atol=1e-13)
        g, g_k = (np.asarray(g) for g in rot_grad(jnp.asarray(rg), KJ, jnp.asarray(w), cot))
        assert np.all(np.isfinite(g)) and np.all(g[4] == 0.0) and np.all(np.isfinite(g_k))
    # Frame 4 is filled in from its neighbours: close to their (naive) average.
    naive = aa_to_mat(aa_smooth(aa, KJ, jnp.asarray(w)))
    assert _geodesic(clean, naive)[4].max() < 0.05
    # An empty window keeps the frame's own rotation (and the input vector, in axis-angle).
    w_empty = jnp.asarray(np.r_[np.ones(2), np.zeros(6), np.ones(2)])
    out = np.asarray(rot(jnp.asarray(r), KJ, w_empty))
    np.testing.assert_array_equal(out[4:6], r[4:6])
    aa_big = aa.at[4, 0].set(jnp.asarray([0.0, 0.0, 4.0]))  # angle > pi: kept as given
    np.testing.assert_array_equal(np.asarray(aa_aware(aa_big, KJ, w_empty))[4:6], np.asarray(aa_big)[4:6])


def test_rotation_gradients_finite_for_constant_sequence():
    cot = _values((T, J, 3, 3), seed=17)
    for v in ([0.0, 0.0, 0.0], [0.3, -1.2, 2.0]):  # every log is of the identity
        const = aa_to_mat(jnp.broadcast_to(jnp.asarray(v), (T, J, 3)))
        g_r, g_k = rot_grad(const, KJ, ONES, cot)
        assert np.all(np.isfinite(g_r)) and np.all(np.isfinite(g_k))
        assert np.abs(g_r).max() > 0.1
        np.testing.assert_allclose(g_k, 0.0, atol=1e-12)  # a constant's mean ignores the weights


def test_rotation_gradients_match_finite_differences():
    aa, w = _aa(15, 0.5), jnp.asarray(np.r_[1.0, 0.5, 0.0, np.ones(7)])
    cot = _values((T, J, 3, 3), seed=19)
    g_r, g_k = rot_grad(aa_to_mat(aa), KJ, w, cot)
    rng, eps = np.random.default_rng(20), 1e-6
    for _ in range(2):  # along rotation-manifold curves R(aa + s da) and kernel lines k + s dk
        da, dk = jnp.asarray(rng.normal(size=aa.shape)), jnp.asarray(rng.normal(size=5))
        r_plus, r_minus = aa_to_mat(aa + eps * da), aa_to_mat(aa - eps * da)
        plus = jnp.sum(cot * rot(r_plus, KJ + eps * dk, w))
        minus = jnp.sum(cot * rot(r_minus, KJ - eps * dk, w))
        numeric = (plus - minus) / (2 * eps)
        analytic = jnp.sum(g_r * (r_plus - r_minus) / (2 * eps)) + jnp.sum(g_k * dk)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6)


def test_vmap_rotations_equals_loop():
    rots = jnp.stack([aa_to_mat(_aa(seed, 0.3)) for seed in (21, 22, 23)])  # (3, T, J, 3, 3)
    batched = jax.jit(jax.vmap(smooth_rotations, in_axes=(0, None, None)))(rots, KJ, ONES)
    for b in range(3):
        np.testing.assert_allclose(batched[b], rot(rots[b], KJ, ONES), atol=1e-13)


def test_track_smoothing_keeps_a_still_root_still_when_the_body_box_jitters(embedded_model_path):
    """`fmocap run --smooth`: the cameras are smoothed in image coordinates. A person standing still
    whose detected body box (so its crop) jitters from frame to frame has per-crop cameras that
    jitter in the opposite way; smoothing them relative to each crop would move the root."""
    from fmocap_jax.body.body_model import SmplxParams, load_smplx
    from fmocap_jax.geometry.camera import CropInfo, body_camera_for_crop
    from fmocap_jax.pipeline.exports import _smoothed

    model = load_smplx(embedded_model_path)
    frames = np.arange(9)
    rng = np.random.default_rng(0)
    scale = 224.0 / (300.0 + rng.uniform(-40, 40, len(frames)))  # crop sides 260-340 px
    top_left = np.array([100.0, 50.0]) + rng.uniform(-30, 30, (len(frames), 2))
    still = jnp.array([0.9, 0.1, -0.2], jnp.float32)  # the true camera, in the first crop
    first = CropInfo(jnp.float32(scale[0]), jnp.asarray(top_left[0], jnp.float32))
    cameras = np.stack([np.asarray(body_camera_for_crop(still, first, CropInfo(jnp.float32(r), jnp.asarray(t, jnp.float32))))
                        for r, t in zip(scale, top_left)])
    track = {name: np.repeat(np.asarray(v)[None], len(frames), axis=0)
             for name, v in SmplxParams.zeros(model)._asdict().items()}
    track.update(camera=cameras.astype(np.float32), crop_scale=scale, crop_top_left=top_left)
    smoothed = _smoothed(track, frames)
    # Image position of the root (body-camera origin) x = x0 + (S / 2)(tx + 1), S = 224 / r, per frame.
    side = 224.0 / scale
    root = top_left + 0.5 * side[:, None] * (smoothed["camera"][:, 1:] + 1.0)
    assert np.ptp(root, axis=0).max() < 0.05, root  # pixels: still
    np.testing.assert_allclose(smoothed["camera"], cameras, atol=1e-4)
