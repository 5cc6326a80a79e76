"""Hand-benchmark metrics against hand-computed cases (numpy only, fast)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fmocap_jax.evaluation import metrics as m


def _hand(rng, n=4, k=21):
    """Integer-valued millimetre keypoints, so that offsets by exact binary fractions stay exact."""
    return np.round(rng.normal(scale=40.0, size=(n, k, 3)))


def _offset(gt, d, axis=0):
    pred = gt.copy()
    pred[..., axis] += d
    return pred


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _step_auc(d, t):
    """Normalised trapezoid area of the step PCK(t) = [t >= d] for d strictly between grid points."""
    a = np.searchsorted(t, d) - 1  # t[a] < d < t[a + 1]
    assert t[a] < d < t[a + 1]
    return (t[-1] - 0.5 * (t[a] + t[a + 1])) / (t[-1] - t[0])


# --- PCK / AUC / EPE --------------------------------------------------------------------------------


def test_perfect_prediction():
    gt = _hand(np.random.default_rng(0))
    assert m.auc_pck(gt, gt, 20.0, 50.0, 15) == 1.0
    assert m.auc_pck(gt, gt, 0.0, 50.0, 20) == 1.0
    assert m.auc_pck_hand3d_slice(gt, gt) == 1.0
    epe = m.end_point_errors(gt, gt)
    assert epe["epe_mean"] == 0.0 and epe["epe_median"] == 0.0
    assert m.auc_pck(gt[..., :2], gt[..., :2], 0.0, 30.0, 20) == 1.0


def test_constant_offset_step_and_exact_auc():
    gt = _hand(np.random.default_rng(1))
    d = 10.25  # midway between grid points 10.0 and 10.5 of linspace(0, 50, 101)
    pred = _offset(gt, d)
    t = np.linspace(0.0, 50.0, 101)
    pck = m.pck_curve(pred, gt, t)
    assert pck.shape == (21, 101)
    np.testing.assert_array_equal(pck, np.broadcast_to((t >= d).astype(float), pck.shape))
    # the trapezoid over the one step interval adds exactly the missing half step: (hi - d)/(hi - lo)
    assert m.auc_pck(pred, gt, 0.0, 50.0, 101) == pytest.approx((50.0 - d) / 50.0, abs=1e-12)
    # a threshold equal to the error counts (<=)
    assert m.pck_curve(_offset(gt, 2.0), gt, [1.999, 2.0])[0].tolist() == [0.0, 1.0]
    # error along a diagonal: Euclidean, not per axis
    diag = gt + np.array([3.0, 4.0, 0.0])
    assert m.pck_curve(diag, gt, [4.99, 5.0])[3].tolist() == [0.0, 1.0]


def test_hand3d_slice_vs_linspace():
    gt = _hand(np.random.default_rng(2))
    d = 25.0
    pred = _offset(gt, d)
    t_slice = np.linspace(0.0, 50.0, 20)[8:]
    assert t_slice[0] == pytest.approx(21.0526, abs=1e-4) and t_slice.size == 12
    t_lin = np.linspace(20.0, 50.0, 15)
    want_slice = _step_auc(d, t_slice)  # (50 - 25) / (50 - 400/19) = 0.8636...
    want_lin = _step_auc(d, t_lin)  # (50 - 25.357) / 30 = 0.8214...
    assert want_slice == pytest.approx(25.0 * 19.0 / 550.0)
    assert m.auc_pck_hand3d_slice(pred, gt) == pytest.approx(want_slice, abs=1e-12)
    assert m.auc_pck(pred, gt, 20.0, 50.0, 15) == pytest.approx(want_lin, abs=1e-12)
    assert abs(want_slice - want_lin) > 0.04
    # metres: the same slice with lo/hi in metres
    assert m.auc_pck_hand3d_slice(pred / 1000, gt / 1000, hi=0.05) == pytest.approx(want_slice, abs=1e-12)
    rep = m.hand_benchmark_3d(pred, gt, alignment="none")
    assert rep["alignment"] == "none"
    assert rep["auc_20_50_hand3d_slice"] == pytest.approx(want_slice, abs=1e-12)
    assert rep["auc_20_50_linspace"] == pytest.approx(want_lin, abs=1e-12)
    assert rep["epe_mean_mm"] == pytest.approx(d)


def test_visibility_masking_and_never_visible():
    gt = np.zeros((2, 3, 2))
    pred = gt.copy()
    pred[0, :, 0] = 1.0  # sample 0: error 1 everywhere
    pred[1, :, 0] = 100.0  # sample 1: error 100 everywhere
    assert m.pck_curve(pred, gt, [5.0])[:, 0].tolist() == [0.5, 0.5, 0.5]
    vis = np.array([[True, True, False], [False, True, False]])
    pred[1, 0] = np.nan  # invisible entries may hold anything
    gt[0, 2] = np.inf
    pck = m.pck_curve(pred, gt, [5.0], visible=vis)
    assert pck[0, 0] == 1.0 and pck[1, 0] == 0.5 and np.isnan(pck[2, 0])
    # the never-visible keypoint is left out of the averages: (1 + 0.5) / 2 at every threshold
    assert m.auc_pck(pred, gt, 2.0, 50.0, 5, visible=vis) == pytest.approx(0.75)
    epe = m.end_point_errors(pred, gt, visible=vis)
    assert epe["num_scored_keypoints"] == 2
    assert np.isnan(epe["per_keypoint_mean"][2])
    assert epe["epe_mean"] == pytest.approx((1.0 + 50.5) / 2)
    # 0/1 integers are accepted as a mask
    assert m.auc_pck(pred, gt, 2.0, 50.0, 5, visible=vis.astype(np.uint8)) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="no keypoint is visible"):
        m.auc_pck(pred, gt, 2.0, 50.0, 5, visible=np.zeros((2, 3), bool))


def test_epe_per_keypoint_then_averaged():
    gt = np.zeros((3, 2, 3))
    pred = gt.copy()
    pred[:, 0, 2] = [1.0, 2.0, 3.0]
    pred[0, 1, 2] = 10.0
    vis = np.array([[True, True], [True, False], [True, False]])
    epe = m.end_point_errors(pred, gt, vis)
    assert epe["epe_mean"] == pytest.approx((2.0 + 10.0) / 2)
    assert epe["epe_median"] == pytest.approx((2.0 + 10.0) / 2)
    assert epe["pooled_mean"] == pytest.approx(16.0 / 4)
    assert epe["pooled_median"] == pytest.approx(2.5)


# --- alignments --------------------------------------------------------------------------------------


def test_align_hand3d_palm_root_and_mcp_pip_scale():
    rng = np.random.default_rng(3)
    gt = _hand(rng)
    pred = 3.0 * gt + np.array([5.0, -7.0, 100.0])
    p, g = m.align_root_scale_hand3d(pred, gt)
    np.testing.assert_allclose(p, g, atol=1e-9)
    palm = 0.5 * (gt[:, 0] + gt[:, 9])
    np.testing.assert_allclose(g[:, 1:], gt[:, 1:] - palm[:, None], atol=1e-12)
    assert np.all(g[:, 0] == 0) and np.all(p[:, 0] == 0)  # slot 0 holds the palm centre, the root
    rep = m.hand_benchmark_3d(pred, gt)
    assert rep["auc_20_50_hand3d_slice"] == 1.0 and rep["auc_20_50_linspace"] == 1.0
    # round-off-sized errors miss only the threshold 0 (<= 0 counts exact zeros): half a step lost
    assert 1.0 - 0.5 / 19 - 1e-12 <= rep["auc_0_50"] <= 1.0
    # the scale comes from the middle MCP -> PIP bone (9, 10) only: double it in the prediction
    pred2 = gt.copy()
    pred2[:, 10] = gt[:, 9] + 2.0 * (gt[:, 10] - gt[:, 9])
    p2, _ = m.align_root_scale_hand3d(pred2, gt)
    root2 = 0.5 * (pred2[:, 0] + pred2[:, 9])
    np.testing.assert_allclose(p2[:, 1:], 0.5 * (pred2[:, 1:] - root2[:, None]), atol=1e-9)
    # root_slot=None keeps the wrist; a wrist root is root=(0,)
    p3, g3 = m.align_root_scale_hand3d(pred, gt, root_slot=None)
    np.testing.assert_allclose(g3[:, 0], gt[:, 0] - palm, atol=1e-12)
    _, g4 = m.align_root_scale_hand3d(pred, gt, root=(0,))
    np.testing.assert_allclose(g4, gt - gt[:, :1], atol=1e-12)
    # RHD order: palm from (0, 12), bone (12, 11)
    r = m.RHD_ORDER
    _, g5 = m.align_root_scale_hand3d(pred, gt, root=(r["wrist"], r["middle_mcp"]),
                                      bone=(r["middle_mcp"], r["middle_pip"]))
    np.testing.assert_allclose(g5[:, 5], gt[:, 5] - 0.5 * (gt[:, 0] + gt[:, 12]), atol=1e-12)


def test_align_minimal_hand():
    gt = _hand(np.random.default_rng(4))
    pred = 0.5 * gt + np.array([1.0, 2.0, 3.0])
    p, g = m.align_root_scale_minimal_hand(pred, gt)
    np.testing.assert_allclose(p, gt, atol=1e-9)
    assert g is gt or np.array_equal(g, gt)
    # translation and scale from the GT: root 9 lands on gt's, wrist->MCP length matches gt's
    pred2 = gt + np.random.default_rng(5).normal(size=gt.shape)
    p2, _ = m.align_root_scale_minimal_hand(pred2, gt)
    np.testing.assert_allclose(p2[:, 9], gt[:, 9], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(p2[:, 0] - p2[:, 9], axis=-1),
                               np.linalg.norm(gt[:, 0] - gt[:, 9], axis=-1), rtol=1e-12)


def test_procrustes_recovers_similarity_and_never_reflects():
    rng = np.random.default_rng(6)
    n = 8
    x = rng.normal(size=(n, 21, 3))
    rots = np.stack([_rotation(rng) for _ in range(n)])
    s = rng.uniform(0.2, 5.0, size=n)
    t = rng.normal(scale=10.0, size=(n, 3))
    y = m.apply_similarity(x, s, rots, t)
    s_hat, r_hat, t_hat = m.procrustes_transform(x, y)
    np.testing.assert_allclose(s_hat, s, rtol=1e-10)
    np.testing.assert_allclose(r_hat, rots, atol=1e-10)
    np.testing.assert_allclose(t_hat, t, atol=1e-9)
    assert m.pa_mpjpe(x, y) < 1e-9
    assert m.pa_mpvpe(x, y) < 1e-9
    # the keypoints' transform carried to the vertices
    verts = rng.normal(size=(n, 50, 3))
    assert m.pa_mpvpe(verts, m.apply_similarity(verts, s, rots, t), transform=(s_hat, r_hat, t_hat)) < 1e-9
    # a mirrored target: the best fit would be a reflection; ours stays a rotation
    mirror = np.diag([-1.0, 1.0, 1.0])
    y_m = np.einsum("ij,npj->npi", mirror, y)
    _, r_m, _ = m.procrustes_transform(x, y_m)
    np.testing.assert_allclose(np.linalg.det(r_m), 1.0, atol=1e-10)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", r_m, r_m), np.broadcast_to(np.eye(3), r_m.shape),
                               atol=1e-10)
    assert m.pa_mpjpe(x, y_m) > 0.1
    p, g = m.align(x, y, "procrustes")
    np.testing.assert_allclose(p, g, atol=1e-9)


def test_procrustes_optimal_against_perturbation():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(1, 30, 3))
    y = rng.normal(size=(1, 30, 3))
    s, r, t = m.procrustes_transform(x, y)
    best = np.sum((m.apply_similarity(x, s, r, t) - y) ** 2)
    for _ in range(20):
        dr = Rotation.from_rotvec(0.01 * rng.normal(size=3)).as_matrix()
        alt = m.apply_similarity(x, s * (1 + 0.01 * rng.normal(size=1)), dr @ r, t + 0.01 * rng.normal(size=(1, 3)))
        assert np.sum((alt - y) ** 2) >= best - 1e-12


# --- F-score ----------------------------------------------------------------------------------------


def test_f_score():
    rng = np.random.default_rng(8)
    pts = rng.normal(scale=50.0, size=(100, 3))
    assert m.f_score(pts, pts, 5.0) == 1.0
    far = pts + np.array([1000.0, 0.0, 0.0])
    assert m.f_score(far, pts, 15.0) == 0.0
    grid = 100.0 * np.stack(np.meshgrid(*[np.arange(3.0)] * 3), axis=-1).reshape(-1, 3)
    shifted = grid + np.array([0.0, 20.0, 0.0])  # 20 from its own point, >= 80 from every other
    assert m.f_score(shifted, grid, 15.0) == 0.0
    assert m.f_score(shifted, grid, 25.0) == 1.0
    gt = np.array([[0.0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0]])
    pred = np.array([[0.0, 0, 0], [10, 0, 0], [21, 0, 0]])
    assert m.precision_recall(pred, gt, 5.0) == (1.0, 0.75)  # gt point 30 is 9 from its nearest pred
    assert m.f_score(pred, gt, 5.0) == pytest.approx(6.0 / 7.0)
    assert m.f_score(gt, pred, 5.0) == pytest.approx(6.0 / 7.0)
    assert m.f_score(np.array([[5.0, 0, 0]]), np.zeros((1, 3)), 5.0) == 0.0  # strict <


def test_freihand_benchmark():
    rng = np.random.default_rng(9)
    n = 3
    joints = rng.normal(scale=0.04, size=(n, 21, 3))  # metres
    verts = rng.normal(scale=0.04, size=(n, 60, 3))
    rots = np.stack([_rotation(rng) for _ in range(n)])
    s, t = np.full(n, 1.3), rng.normal(size=(n, 3))
    rep = m.freihand_benchmark(joints, m.apply_similarity(joints, s, rots, t), verts,
                               m.apply_similarity(verts, s, rots, t), to_mm=1000.0)
    assert rep["alignment"] == "procrustes" and rep["mesh_alignment"] == "own"
    assert rep["pa_mpjpe_mm"] < 1e-6 and rep["pa_mpvpe_mm"] < 1e-6
    assert rep["f_at_5mm"] == 1.0 and rep["f_at_15mm"] == 1.0
    assert 1.0 - 0.5 / 99 - 1e-12 <= rep["auc_0_50"] <= 1.0  # round-off misses only threshold 0


# --- reports and validation --------------------------------------------------------------------------


def test_reports_record_alignment():
    gt = _hand(np.random.default_rng(10))
    pred = _offset(gt, 3.0)
    rep = m.evaluate_keypoints(pred, gt, alignment="minimal_hand", lo=20.0, hi=50.0, steps=15,
                               align_kwargs={"root": 9})
    assert rep["alignment"] == "minimal_hand" and rep["alignment_args"] == {"root": 9}
    assert rep["thresholds"] == (20.0, 50.0, 15)
    mm = m.hand_benchmark_3d(pred, gt)
    metres = m.hand_benchmark_3d(pred / 1000, gt / 1000, to_mm=1000.0)
    assert mm["alignment"] == "hand3d"
    for key in ("auc_0_50", "auc_20_50_hand3d_slice", "auc_20_50_linspace", "epe_mean_mm"):
        assert metres[key] == pytest.approx(mm[key], abs=1e-9)
    rep2 = m.hand_benchmark_2d(pred[..., :2], gt[..., :2])
    assert rep2["alignment"] == "none" and rep2["epe_mean_px"] == pytest.approx(3.0)


def test_validation_errors():
    gt = np.zeros((2, 21, 3))
    with pytest.raises(ValueError, match="shapes differ"):
        m.auc_pck(gt[:, :20], gt, 0, 50, 20)
    with pytest.raises(ValueError, match=r"\(N, K, D\)"):
        m.pck_curve(gt[0], gt[0], [1.0])
    with pytest.raises(ValueError, match="D in"):
        m.auc_pck(np.zeros((2, 21, 4)), np.zeros((2, 21, 4)), 0, 50, 20)
    with pytest.raises(ValueError, match="visible must have shape"):
        m.auc_pck(gt, gt, 0, 50, 20, visible=np.ones((2, 20), bool))
    with pytest.raises(ValueError, match="boolean"):
        m.auc_pck(gt, gt, 0, 50, 20, visible=np.full((2, 21), 2))
    with pytest.raises(ValueError, match="lo < hi"):
        m.auc_pck(gt, gt, 50, 20, 20)
    with pytest.raises(ValueError, match="steps"):
        m.auc_pck(gt, gt, 0, 50, 1)
    with pytest.raises(ValueError, match="start"):
        m.auc_pck_hand3d_slice(gt, gt, start=19)
    bad = gt.copy()
    bad[1, 4, 0] = np.nan
    with pytest.raises(ValueError, match=r"non-finite.*\(1, 4\)"):
        m.auc_pck(bad, gt, 0, 50, 20)
    with pytest.raises(ValueError, match="unknown alignment"):
        m.align(gt, gt, "umeyama")
    with pytest.raises(ValueError, match="scale bone"):
        m.align_root_scale_hand3d(gt, gt)  # a collapsed prediction: zero MCP -> PIP bone
    with pytest.raises(ValueError, match="not a keypoint index"):
        m.align_root_scale_minimal_hand(gt + 1, gt, root=21)
    with pytest.raises(ValueError, match="threshold"):
        m.f_score(gt[0], gt[0], 0.0)
    with pytest.raises(ValueError, match="empty"):
        m.f_score(np.zeros((0, 3)), gt[0], 5.0)
    with pytest.raises(ValueError, match=r"\(P, D\)"):
        m.f_score(gt, gt, 5.0)
