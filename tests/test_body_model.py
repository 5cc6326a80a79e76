"""SMPL-X forward pass: parity with the `smplx` package (torch, CPU), vertex for vertex and joint for joint.

Tolerances: float32 on both sides differs by float rounding in differently ordered sums; over
full-size random files we see ~1e-6 m on vertices and joints, and assert 1e-5 m. In float64 on both
sides the remaining difference, ~1e-7 m, is smplx's rotation angle |v + 1e-8| (it shifts every
component of every rotation vector by 1e-8 rad before taking the norm); we assert 1e-6 m there.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import smplx
import torch
from helpers import write_random_smplx

from fmocap_jax import (
    SmplxParams,
    hand_pose_from_pca,
    load_smplx,
    smplx_forward,
    smplx_joints,
)
from fmocap_jax.body.skeleton import NUM_OUTPUT_JOINTS

BATCH = 4
forward_batch = jax.jit(jax.vmap(smplx_forward, in_axes=(None, 0)))
joints_batch = jax.jit(jax.vmap(smplx_joints, in_axes=(None, 0)))


def random_params(seed: int, batch: int = BATCH, dtype=np.float32, scale: float = 0.5) -> SmplxParams:
    rng = np.random.default_rng(seed)
    r = lambda *shape, s=scale: rng.normal(0.0, s, (batch, *shape)).astype(dtype)  # noqa: E731
    return SmplxParams(r(3), r(21, 3), r(3), r(3), r(3), r(15, 3), r(15, 3), r(10, s=1.0), r(10, s=1.0))


def reference_output(model: smplx.SMPLX, params: SmplxParams):
    batch = params.betas.shape[0]
    kwargs = {k: torch.from_numpy(np.array(v).reshape(batch, -1)) for k, v in params._asdict().items()}
    with torch.no_grad():
        out = model(**kwargs)
    return out.vertices.numpy(), out.joints.numpy()


def assert_matches_reference(ours, ref: smplx.SMPLX, params: SmplxParams, atol: float, joints_only_atol: float):
    """Our batched forward equals smplx's to `atol` (m); our joints-only path equals our forward."""
    out = forward_batch(ours, params)
    ref_vertices, ref_joints = reference_output(ref, params)
    np.testing.assert_allclose(out.vertices, ref_vertices, atol=atol, rtol=0)
    np.testing.assert_allclose(out.joints, ref_joints, atol=atol, rtol=0)
    np.testing.assert_allclose(joints_batch(ours, params), out.joints, atol=joints_only_atol, rtol=0)
    return out


@pytest.fixture(scope="module")
def full_files(tmp_path_factory):
    """Random-valued files of the full official shapes: .npz, and .pkl with a sparse J_regressor."""
    root = tmp_path_factory.mktemp("full")
    npz, pkl = root / "full.npz", root / "full.pkl"
    write_random_smplx(npz, seed=3)
    write_random_smplx(pkl, seed=4, fmt="pkl", sparse_regressor=True, py2_style=True)
    return {"npz": npz, "pkl": pkl}


@pytest.mark.parametrize("ext", ["npz", "pkl"])
@pytest.mark.parametrize("flat_hand_mean", [False, True])
def test_parity_full_size_float32(full_files, ext, flat_hand_mean):
    path = full_files[ext]
    ours = load_smplx(path, flat_hand_mean=flat_hand_mean)
    ref = smplx.SMPLX(model_path=str(path), ext=ext, use_pca=False, flat_hand_mean=flat_hand_mean,
                      num_betas=10, num_expression_coeffs=10)
    out = assert_matches_reference(ours, ref, random_params(seed=1), atol=1e-5, joints_only_atol=2e-6)
    assert out.vertices.shape == (BATCH, 10475, 3) and out.joints.shape == (BATCH, NUM_OUTPUT_JOINTS, 3)
    assert out.vertices.dtype == jnp.float32


def test_parity_full_size_float64(full_files):
    path = full_files["npz"]
    ours = load_smplx(path, dtype=jnp.float64)
    ref = smplx.SMPLX(model_path=str(path), ext="npz", use_pca=False, num_betas=10,
                      num_expression_coeffs=10, dtype=torch.float64)
    params = random_params(seed=2, dtype=np.float64, scale=1.0)
    assert_matches_reference(ours, ref, params, atol=1e-6, joints_only_atol=1e-12)


def test_parity_embedded_model(embedded_model_path):
    ours = load_smplx(embedded_model_path)
    ref = smplx.SMPLX(model_path=str(embedded_model_path), ext="npz", use_pca=False, num_betas=10,
                      num_expression_coeffs=10)
    assert_matches_reference(ours, ref, random_params(seed=5), atol=1e-5, joints_only_atol=2e-6)


def test_pca_hands_match_smplx(full_files):
    path = full_files["npz"]
    ours = load_smplx(path)
    ref = smplx.SMPLX(model_path=str(path), ext="npz", use_pca=True, num_pca_comps=12, num_betas=10,
                      num_expression_coeffs=10)
    rng = np.random.default_rng(6)
    left, right = (rng.normal(0, 1.0, (BATCH, 12)).astype(np.float32) for _ in range(2))
    params = random_params(seed=7)._replace(
        left_hand_pose=jax.vmap(hand_pose_from_pca, in_axes=(None, 0, None))(ours, left, "left"),
        right_hand_pose=jax.vmap(hand_pose_from_pca, in_axes=(None, 0, None))(ours, right, "right"))
    kwargs = {k: torch.from_numpy(np.array(v).reshape(BATCH, -1)) for k, v in params._asdict().items()}
    kwargs["left_hand_pose"], kwargs["right_hand_pose"] = torch.from_numpy(left), torch.from_numpy(right)
    with torch.no_grad():
        ref_vertices = ref(**kwargs).vertices.numpy()
    np.testing.assert_allclose(forward_batch(ours, params).vertices, ref_vertices, atol=1e-5, rtol=0)


def test_single_example_jit_and_vmap_agree(full_files):
    model = load_smplx(full_files["npz"])
    params = random_params(seed=8, batch=3)
    batched = forward_batch(model, params)
    for i in range(3):
        one = jax.tree.map(lambda x: x[i], params)
        np.testing.assert_allclose(jax.jit(smplx_forward)(model, one).vertices, batched.vertices[i], atol=1e-6)
        np.testing.assert_allclose(smplx_joints(model, one), batched.joints[i], atol=2e-6)


def test_no_recompile_for_new_values(full_files):
    model = load_smplx(full_files["npz"])
    traced = []

    def counted(m, p):
        traced.append(1)
        return smplx_joints(m, p)

    fn = jax.jit(counted)
    for seed in range(3):
        fn(model, jax.tree.map(lambda x: x[0], random_params(seed=seed, batch=1))).block_until_ready()
    assert len(traced) == 1


def test_zero_pose_gives_rest_joints_and_template(full_files):
    model = load_smplx(full_files["npz"], flat_hand_mean=True)
    out = smplx_forward(model, SmplxParams.zeros(model))
    np.testing.assert_allclose(out.vertices, model.v_template, atol=1e-6)
    np.testing.assert_allclose(out.joints[:55], model.J_regressor @ model.v_template, atol=1e-5)


def test_gradients_finite_at_zero_pose(full_files):
    model = load_smplx(full_files["npz"])
    loss = lambda p: jnp.sum(smplx_joints(model, p) ** 2)  # noqa: E731
    grads = jax.jit(jax.grad(loss))(SmplxParams.zeros(model))
    for name, g in grads._asdict().items():
        assert np.isfinite(g).all(), name
    assert np.abs(grads.body_pose).sum() > 0


def test_wrong_rank_is_a_clear_error(full_files):
    model = load_smplx(full_files["npz"])
    with pytest.raises(ValueError, match="jax.vmap"):
        smplx_forward(model, random_params(seed=0, batch=2))
