"""Hand-benchmark metrics: PCK curves, AUC, end-point errors, 3D alignments, FreiHAND's PA errors and F-score.

Plain numpy on evaluation results (never inside `jit`); every function is pure. Unlike the model
code these take a whole evaluation set at once, `(N, K, D)`: N samples, K keypoints, D = 2 (pixels)
or 3 (any length unit; thresholds are in the same unit as the coordinates).

Protocols (the reference implementations' facts: `docs/frankmocap-conventions.md` §7; the code here is our own):

- **PCK / AUC** (hand3d's `EvalUtil`): for keypoint k, the Euclidean errors of the samples where it is
  visible; `PCK_k(t) = mean(err_k <= t)`; `AUC_k` is the trapezoid area of `PCK_k` over
  `linspace(lo, hi, steps)` divided by `hi - lo`; the reported AUC is the mean of `AUC_k` over the
  keypoints visible at least once. Mean / median EPE are likewise per keypoint, then averaged.
- **3D, STB / RHD**: hand3d's thresholds are `linspace(0, 50, 20)` mm and its "20-50 mm" AUC is the
  slice of that curve from index 8 on (21.05 -> 50 mm, `auc_pck_hand3d_slice`); Minimal-hand uses
  `linspace(20, 50, 15)` (`auc_pck(..., 20, 50, 15)`). `hand_benchmark_3d` reports both.
- **2D**: `linspace(0, 30, 20)` pixels, no alignment (`hand_benchmark_2d`).
- **FreiHAND**: per-sample similarity (Procrustes) alignment, PA-MPJPE / PA-MPVPE, AUC over
  `linspace(0, 50, 100)` mm, F@5 / F@15 mm (`freihand_benchmark`).

Joint order: the defaults assume **OpenPose hand order** (`fmocap_jax.body.skeleton`'s
`*_HAND_OPENPOSE_JOINTS`, `integration.keypoints`' hand rows): 0 wrist, 1-4 thumb1-4 (CMC, MCP, IP,
tip), 5-8 index1-4 (MCP, PIP, DIP, tip), 9-12 middle1-4, 13-16 ring1-4, 17-20 pinky1-4. So the wrist is
0, the middle MCP 9 and the middle PIP 10. Other orders pass their indices; `RHD_ORDER` holds RHD's
(and hand3d's STB, which it reorders to RHD's): 0 wrist, then per finger tip -> MCP, so the middle MCP
is 12 and the middle PIP 11.

Recording the alignment: every alignment has a name in `ALIGNMENTS` ("none", "hand3d",
"minimal_hand", "procrustes"); `align(pred, gt, alignment)` dispatches on it, and the report dicts
of `evaluate_keypoints` / `hand_benchmark_*` / `freihand_benchmark` carry it under `"alignment"`
(with the joint indices it used under `"alignment_args"`). Evaluation scripts should store those
dicts as they are, so that every AUC in a results table says how the prediction was aligned.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "ALIGNMENTS",
    "align",
    "align_root_scale_hand3d",
    "align_root_scale_minimal_hand",
    "aligned_vertices",
    "apply_similarity",
    "auc_pck",
    "auc_pck_hand3d_slice",
    "end_point_errors",
    "evaluate_keypoints",
    "f_score",
    "freihand_benchmark",
    "hand_benchmark_2d",
    "hand_benchmark_3d",
    "keypoint_errors",
    "no_alignment",
    "pa_mpjpe",
    "pa_mpvpe",
    "pck_curve",
    "precision_recall",
    "procrustes_align",
    "procrustes_transform",
    "RHD_ORDER",
    "FREIHAND_STEPS",
    "HAND3D_SLICE_START",
    "HAND3D_STEPS",
    "MINIMAL_HAND_STEPS",
    "OPENPOSE_MIDDLE_MCP",
    "OPENPOSE_MIDDLE_PIP",
    "OPENPOSE_WRIST",
]

# --- joint orders ---------------------------------------------------------------------------------

OPENPOSE_WRIST = 0
OPENPOSE_MIDDLE_MCP = 9
OPENPOSE_MIDDLE_PIP = 10

RHD_ORDER = {"wrist": 0, "middle_mcp": 12, "middle_pip": 11}
"""RHD's (and hand3d's STB's) indices of the joints the alignments use."""

HAND3D_STEPS = 20
"""hand3d's 3D and 2D curves have 20 thresholds (`get_measures(lo, hi, 20)`)."""
HAND3D_SLICE_START = 8
"""hand3d's "20-50 mm" AUC starts at threshold index 8 of `linspace(0, 50, 20)`: 21.05 mm."""
MINIMAL_HAND_STEPS = 15
"""Minimal-hand's 20-50 mm thresholds: `linspace(20, 50, 15)`."""
FREIHAND_STEPS = 100
"""FreiHAND's 3D curve: `linspace(0, 50 mm, 100)`."""

# --- validation -----------------------------------------------------------------------------------


def _as_keypoints(pred: Any, gt: Any, dims: tuple[int, ...] = (2, 3)) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim != 3 or gt.ndim != 3:
        raise ValueError(
            f"expected pred and gt of shape (N, K, D), got {pred.shape} and {gt.shape}; "
            "add a leading axis for a single sample")
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt shapes differ: {pred.shape} vs {gt.shape}")
    if pred.shape[-1] not in dims:
        raise ValueError(f"expected D in {dims} (last axis), got shape {pred.shape}")
    if pred.shape[0] == 0 or pred.shape[1] == 0:
        raise ValueError(f"no samples or no keypoints: shape {pred.shape}")
    return pred, gt


def _as_visible(visible: Any, shape: tuple[int, int]) -> np.ndarray:
    if visible is None:
        return np.ones(shape, dtype=bool)
    visible = np.asarray(visible)
    if visible.shape != shape:
        raise ValueError(f"visible must have shape (N, K) = {shape}, got {visible.shape}")
    if visible.dtype != bool:
        if not np.all((visible == 0) | (visible == 1)):
            raise ValueError("visible must be boolean (or 0/1), got other values")
        visible = visible.astype(bool)
    return visible


def _check_finite(name: str, x: np.ndarray, where: np.ndarray | None = None) -> None:
    bad = ~np.isfinite(x).all(axis=-1)
    if where is not None:
        bad &= where
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} has non-finite coordinates at (sample, keypoint) {idx}"
                         + (" that is marked visible" if where is not None else ""))


def _check_index(name: str, i: int, k: int) -> int:
    if not isinstance(i, (int, np.integer)) or not -k <= i < k:
        raise ValueError(f"{name} = {i!r} is not a keypoint index for K = {k}")
    return int(i) % k


def _thresholds(lo: float, hi: float, steps: int) -> np.ndarray:
    if not (np.isfinite(lo) and np.isfinite(hi)) or not lo < hi:
        raise ValueError(f"need finite lo < hi, got lo={lo}, hi={hi}")
    if int(steps) != steps or steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got {steps}")
    return np.linspace(lo, hi, int(steps))


def _trapezoid(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trapezoid integral of y (..., T) over t (T,) (np.trapz without the numpy-version split)."""
    return np.sum(0.5 * (y[..., 1:] + y[..., :-1]) * np.diff(t), axis=-1)


# --- errors, PCK, AUC -----------------------------------------------------------------------------


def keypoint_errors(pred: Any, gt: Any, visible: Any = None) -> np.ndarray:
    """Euclidean end-point error of every keypoint.

    Args:
      pred: (N, K, D) predicted keypoints, D = 2 or 3, any unit.
      gt: (N, K, D) ground truth, same unit. Invisible entries may be non-finite.
      visible: (N, K) bool (or 0/1), which entries are scored; default all.

    Returns:
      (N, K) float64 errors in the coordinates' unit, NaN where not visible.

    Raises:
      ValueError: on mismatched or wrong shapes, or non-finite visible coordinates.
    """
    pred, gt = _as_keypoints(pred, gt)
    visible = _as_visible(visible, pred.shape[:2])
    _check_finite("pred", pred, visible)
    _check_finite("gt", gt, visible)
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(pred - gt, axis=-1)
    return np.where(visible, err, np.nan)


def pck_curve(pred: Any, gt: Any, thresholds: Any, visible: Any = None) -> np.ndarray:
    """Per-keypoint PCK: the fraction of visible samples whose error is <= each threshold.

    `PCK[k, j] = #{n : visible[n, k] and err[n, k] <= thresholds[j]} / #{n : visible[n, k]}`
    (hand3d's `<=`).

    Args:
      pred: (N, K, D) predicted keypoints, D = 2 or 3.
      gt: (N, K, D) ground truth, same unit.
      thresholds: (T,) distances in the coordinates' unit.
      visible: (N, K) bool, which entries count; default all.

    Returns:
      (K, T) float64 PCK in [0, 1]; rows of keypoints never visible are NaN (and are excluded from
      every average in this module).
    """
    thresholds = np.asarray(thresholds, dtype=np.float64)
    if thresholds.ndim != 1 or thresholds.size == 0 or not np.isfinite(thresholds).all():
        raise ValueError(f"thresholds must be a non-empty finite 1-D array, got shape {thresholds.shape}")
    err = keypoint_errors(pred, gt, visible)
    out = np.full((err.shape[1], thresholds.size), np.nan)
    for k in range(err.shape[1]):
        e = np.sort(err[~np.isnan(err[:, k]), k])
        if e.size:
            out[k] = np.searchsorted(e, thresholds, side="right") / e.size
    return out


def _mean_over_keypoints(per_keypoint: np.ndarray) -> float:
    scored = per_keypoint[~np.isnan(per_keypoint)]
    if scored.size == 0:
        raise ValueError("no keypoint is visible in any sample: nothing to score")
    return float(np.mean(scored))


def auc_pck(pred: Any, gt: Any, lo: float, hi: float, steps: int, visible: Any = None) -> float:
    """The hand benchmarks' AUC: normalised area under the per-keypoint PCK curves, keypoint-averaged.

    `AUC = mean_k trapz(PCK_k(t), t) / (hi - lo)` with `t = linspace(lo, hi, steps)`, over the
    keypoints visible at least once (hand3d's `EvalUtil.get_measures`). Because the trapezoid rule is
    linear, this equals the normalised area of the keypoint-averaged curve. With `lo = 0` the first
    threshold counts only exact zeros, so round-off-sized errors (e.g. after an alignment) already cost
    half a step, `0.5 / (steps - 1)`, as in the reference code.

    Args:
      pred: (N, K, D) predicted keypoints, D = 2 or 3, already aligned (see `align`).
      gt: (N, K, D) ground truth, same unit.
      lo, hi: threshold range in the coordinates' unit (3D: 20-50 mm or 0-50 mm; 2D: 0-30 px).
      steps: number of thresholds, >= 2 (hand3d 20, Minimal-hand 15 for 20-50 mm, FreiHAND 100).
      visible: (N, K) bool, which entries count; default all.

    Returns:
      The AUC in [0, 1].
    """
    t = _thresholds(lo, hi, steps)
    return _mean_over_keypoints(_trapezoid(pck_curve(pred, gt, t, visible), t) / (hi - lo))


def auc_pck_hand3d_slice(
    pred: Any, gt: Any, visible: Any = None, *, lo: float = 0.0, hi: float = 50.0,
    steps: int = HAND3D_STEPS, start: int = HAND3D_SLICE_START,
) -> float:
    """hand3d's "20-50 mm" AUC: the 0-50 mm curve of 20 thresholds, integrated from index 8 on.

    The thresholds are `t = linspace(lo, hi, steps)[start:]` (defaults: 21.05 -> 50 mm, 12 points;
    coordinates in millimetres) and the area is normalised by `t[-1] - t[0]` (28.95 mm), not by 30 mm.
    Compare `auc_pck(pred, gt, 20, 50, 15)`, Minimal-hand's linspace variant; the two differ in the
    third decimal near AUC 0.99 and should both be reported.

    Args:
      pred, gt, visible: as in `auc_pck`.
      lo, hi, steps: the full curve's thresholds (pass 0.0, 0.05 for metres).
      start: first threshold index kept; must leave at least 2 thresholds.

    Returns:
      The AUC in [0, 1], keypoint-averaged as in `auc_pck`.
    """
    t = _thresholds(lo, hi, steps)
    if int(start) != start or not 0 <= start <= t.size - 2:
        raise ValueError(f"start must be an integer in [0, steps - 2] = [0, {t.size - 2}], got {start}")
    t = t[int(start):]
    return _mean_over_keypoints(_trapezoid(pck_curve(pred, gt, t, visible), t) / (t[-1] - t[0]))


def end_point_errors(pred: Any, gt: Any, visible: Any = None) -> dict[str, Any]:
    """Mean and median end-point error, hand3d-style (per keypoint first, then averaged).

    Args:
      pred: (N, K, D) predicted keypoints, already aligned.
      gt: (N, K, D) ground truth, same unit.
      visible: (N, K) bool, which entries count; default all.

    Returns:
      A dict, errors in the coordinates' unit:
      - `"epe_mean"`: mean over the scored keypoints of each keypoint's mean error over its visible
        samples (hand3d's reported mean EPE; with everything visible, the plain mean of all errors);
      - `"epe_median"`: mean over the scored keypoints of each keypoint's *median* error (hand3d's
        reported "median EPE"; not the median of all errors);
      - `"per_keypoint_mean"`, `"per_keypoint_median"`: (K,) arrays, NaN for never-visible keypoints;
      - `"pooled_mean"`, `"pooled_median"`: over all visible (sample, keypoint) pairs at once;
      - `"num_scored_keypoints"`: how many keypoints were visible at least once.
    """
    err = keypoint_errors(pred, gt, visible)
    k = err.shape[1]
    per_mean = np.full(k, np.nan)
    per_median = np.full(k, np.nan)
    for j in range(k):
        e = err[~np.isnan(err[:, j]), j]
        if e.size:
            per_mean[j] = np.mean(e)
            per_median[j] = np.median(e)
    pooled = err[~np.isnan(err)]
    return {
        "epe_mean": _mean_over_keypoints(per_mean),
        "epe_median": _mean_over_keypoints(per_median),
        "per_keypoint_mean": per_mean,
        "per_keypoint_median": per_median,
        "pooled_mean": float(np.mean(pooled)),
        "pooled_median": float(np.median(pooled)),
        "num_scored_keypoints": int(np.sum(~np.isnan(per_mean))),
    }


# --- alignments -----------------------------------------------------------------------------------


def _bone_lengths(x: np.ndarray, bone: tuple[int, int]) -> np.ndarray:
    return np.linalg.norm(x[:, bone[1]] - x[:, bone[0]], axis=-1)


def _check_nonzero(name: str, lengths: np.ndarray) -> None:
    bad = ~(lengths > 0) | ~np.isfinite(lengths)
    if bad.any():
        raise ValueError(f"{name} has zero or non-finite length in sample {int(np.argmax(bad))}")


def align_root_scale_hand3d(
    pred: Any, gt: Any, *, root: Sequence[int] = (OPENPOSE_WRIST, OPENPOSE_MIDDLE_MCP),
    bone: tuple[int, int] = (OPENPOSE_MIDDLE_MCP, OPENPOSE_MIDDLE_PIP), root_slot: int | None = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """hand3d's 3D alignment: root-relative, the prediction rescaled to the ground truth's bone length.

    For each sample, with `r(x) = mean(x[root])` (default `0.5 (wrist + middle MCP)`, the palm centre
    of hand3d's evaluation setting `use_wrist_coord=False`):

        gt'   = gt - r(gt)
        pred' = (pred - r(pred)) / |pred[b1] - pred[b0]| * |gt[b1] - gt[b0]|

    with `(b0, b1) = bone`, by default the middle finger's MCP -> PIP bone (hand3d's
    `keypoint_scale`, `kp[12] - kp[11]` in RHD order, which its code calls `index_root_bone_length`).
    hand3d's network predicts unit-bone coordinates; a metric prediction is first normalised by its own
    bone. Root translation and scale both come from the ground truth; the rotation is the prediction's.

    Args:
      pred: (N, K, 3) predicted keypoints (any unit; hand3d: metres).
      gt: (N, K, 3) ground truth, same unit, finite everywhere.
      root: keypoint indices averaged into the root point; `(0,)` is hand3d's wrist-root variant.
        RHD order: `(0, 12)`.
      bone: `(b0, b1)` the scale bone. RHD order: `(12, 11)`.
      root_slot: the keypoint replaced by the root point before centring (hand3d's keypoint 0 is the
        palm centre in place of the wrist, so that keypoint's error is identically 0 here; it still
        counts among the 21 averaged keypoints, as in hand3d). `None` keeps every keypoint as given,
        e.g. for STB data whose slot 0 already holds the annotated palm.

    Returns:
      `(pred_aligned, gt_aligned)`, both (N, K, 3) root-relative, in gt's unit.

    Raises:
      ValueError: on bad shapes or indices, non-finite input, or a zero-length prediction bone.
    """
    pred, gt = _as_keypoints(pred, gt, dims=(3,))
    k = pred.shape[1]
    root = tuple(_check_index("root", i, k) for i in root)
    if not root:
        raise ValueError("root must name at least one keypoint")
    bone = (_check_index("bone[0]", bone[0], k), _check_index("bone[1]", bone[1], k))
    if bone[0] == bone[1]:
        raise ValueError(f"bone must join two different keypoints, got {bone}")
    _check_finite("pred", pred)
    _check_finite("gt", gt)
    out = []
    for x in (pred, gt):
        r = x[:, list(root)].mean(axis=1, keepdims=True)
        x = x.copy()
        if root_slot is not None:
            x[:, _check_index("root_slot", root_slot, k)] = r[:, 0]
        out.append(x - r)
    pred_rel, gt_rel = out
    pred_bone = _bone_lengths(pred_rel, bone)
    _check_nonzero("the prediction's scale bone", pred_bone)
    scale = _bone_lengths(gt_rel, bone) / pred_bone
    return pred_rel * scale[:, None, None], gt_rel


def align_root_scale_minimal_hand(
    pred: Any, gt: Any, *, root: int = OPENPOSE_MIDDLE_MCP,
    scale_bone: tuple[int, int] = (OPENPOSE_WRIST, OPENPOSE_MIDDLE_MCP),
) -> tuple[np.ndarray, np.ndarray]:
    """Minimal-hand's STB / RHD alignment: the prediction moved to the GT root and scaled to the GT.

        pred' = gt[root] + s (pred - pred[root]),   s = |gt[b0] - gt[b1]| / |pred[b0] - pred[b1]|

    with `root` = 9 and `(b0, b1)` = (0, 9), the wrist -> middle-MCP length, in Minimal-hand's order
    (which puts the middle MCP at 9, as OpenPose order does). The ground truth is left in its frame.

    Args:
      pred: (N, K, 3) predicted keypoints.
      gt: (N, K, 3) ground truth, same unit, finite everywhere.
      root: the keypoint whose position is taken from the ground truth.
      scale_bone: the two keypoints whose distance sets the scale.

    Returns:
      `(pred_aligned, gt)`, both (N, K, 3), in gt's frame and unit.
    """
    pred, gt = _as_keypoints(pred, gt, dims=(3,))
    k = pred.shape[1]
    root = _check_index("root", root, k)
    b = (_check_index("scale_bone[0]", scale_bone[0], k), _check_index("scale_bone[1]", scale_bone[1], k))
    if b[0] == b[1]:
        raise ValueError(f"scale_bone must join two different keypoints, got {scale_bone}")
    _check_finite("pred", pred)
    _check_finite("gt", gt)
    pred_len = _bone_lengths(pred, b)
    _check_nonzero("the prediction's scale bone", pred_len)
    s = _bone_lengths(gt, b) / pred_len
    return gt[:, root:root + 1] + s[:, None, None] * (pred - pred[:, root:root + 1]), gt


def procrustes_transform(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample least-squares similarity transform taking pred onto gt (Umeyama, proper rotation).

    Minimises `sum_p |s R pred_p + t - gt_p|^2` over scale s >= 0, rotation R with det R = +1 and
    translation t. FreiHAND's `align_w_scale` (centre, Frobenius-normalise, `orthogonal_procrustes`)
    gives the same optimum except that it allows a reflection when that fits better; here the last
    singular direction is flipped instead, so the result is never mirrored. A prediction whose points
    all coincide gets s = 0, R = I (every point is sent to gt's centroid).

    Args:
      pred: (N, P, D) points, D = 2 or 3 (keypoints or vertices), finite.
      gt: (N, P, D) corresponding points, same unit, finite.

    Returns:
      `(scale (N,), rotation (N, D, D), translation (N, D))`; apply with `apply_similarity`.
    """
    pred, gt = _as_keypoints(pred, gt)
    _check_finite("pred", pred)
    _check_finite("gt", gt)
    mu_x = pred.mean(axis=1)
    mu_y = gt.mean(axis=1)
    x = pred - mu_x[:, None]
    y = gt - mu_y[:, None]
    cov = np.einsum("npi,npj->nij", y, x)  # sum_p y_p x_p^T
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones_like(sig)
    d[:, -1] = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    rotation = np.einsum("nij,nj,njk->nik", u, d, vt)
    var_x = np.sum(x * x, axis=(1, 2))
    scale = np.where(var_x > 0, np.sum(sig * d, axis=1) / np.where(var_x > 0, var_x, 1.0), 0.0)
    rotation[var_x == 0] = np.eye(pred.shape[-1])
    translation = mu_y - scale[:, None] * np.einsum("nij,nj->ni", rotation, mu_x)
    return scale, rotation, translation


def apply_similarity(points: Any, scale: Any, rotation: Any, translation: Any) -> np.ndarray:
    """`s R p + t` for each sample: points (N, P, D), scale (N,), rotation (N, D, D), translation (N, D)."""
    points = np.asarray(points, dtype=np.float64)
    scale, rotation, translation = (np.asarray(a, dtype=np.float64) for a in (scale, rotation, translation))
    n, dim = (points.shape[0], points.shape[-1]) if points.ndim == 3 else (-1, -1)
    if (points.ndim != 3 or scale.shape != (n,) or rotation.shape != (n, dim, dim)
            or translation.shape != (n, dim)):
        raise ValueError(
            f"expected points (N, P, D), scale (N,), rotation (N, D, D), translation (N, D); got "
            f"{points.shape}, {scale.shape}, {rotation.shape}, {translation.shape}")
    return scale[:, None, None] * np.einsum("nij,npj->npi", rotation, points) + translation[:, None]


def procrustes_align(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample similarity (Procrustes) alignment of pred onto gt, FreiHAND's protocol.

    Args:
      pred: (N, P, D) points, D = 2 or 3.
      gt: (N, P, D) corresponding points, same unit.

    Returns:
      `(pred_aligned, gt)`, both (N, P, D) in gt's frame; see `procrustes_transform`.
    """
    s, r, t = procrustes_transform(pred, gt)
    return apply_similarity(pred, s, r, t), np.asarray(gt, dtype=np.float64)


def no_alignment(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    """The identity "alignment" (2D benchmarks): `(pred, gt)` as float64 (N, K, D) arrays."""
    pred, gt = _as_keypoints(pred, gt)
    return pred, gt


ALIGNMENTS: dict[str, Callable[..., tuple[np.ndarray, np.ndarray]]] = {
    "none": no_alignment,
    "hand3d": align_root_scale_hand3d,
    "minimal_hand": align_root_scale_minimal_hand,
    "procrustes": procrustes_align,
}
"""The named alignments; record the name with every result."""


def align(pred: Any, gt: Any, alignment: str, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
    """Apply the alignment named `alignment` (a key of `ALIGNMENTS`); kwargs go to that function.

    Returns:
      `(pred_aligned, gt_aligned)`, (N, K, D) each.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {alignment!r}; expected one of {sorted(ALIGNMENTS)}")
    return ALIGNMENTS[alignment](pred, gt, **kwargs)


# --- FreiHAND -------------------------------------------------------------------------------------


def pa_mpjpe(pred: Any, gt: Any) -> float:
    """Procrustes-aligned mean per-joint position error (FreiHAND), in the coordinates' unit.

    Each sample is similarity-aligned on all its joints, then the Euclidean errors are averaged over
    samples and joints (all joints count; equal to hand3d's per-keypoint-averaged mean EPE then).

    Args:
      pred: (N, K, 3) predicted joints.
      gt: (N, K, 3) ground-truth joints, same unit.
    """
    aligned, gt = procrustes_align(pred, gt)
    return float(np.mean(np.linalg.norm(aligned - gt, axis=-1)))


def pa_mpvpe(pred_verts: Any, gt_verts: Any, transform: tuple[Any, Any, Any] | None = None) -> float:
    """Procrustes-aligned mean per-vertex position error (FreiHAND), in the coordinates' unit.

    FreiHAND aligns a MANO-topology mesh with its own Procrustes (`transform=None`); a mesh without
    vertex correspondence to the GT gets the keypoints' transform instead: pass
    `transform=procrustes_transform(pred_joints, gt_joints)` (then the vertices still need the same
    count as the GT's for this error; use `f_score` otherwise).

    Args:
      pred_verts: (N, V, 3) predicted vertices.
      gt_verts: (N, V, 3) ground-truth vertices, same unit.
      transform: `(scale (N,), rotation (N, 3, 3), translation (N, 3))` or None.
    """
    aligned, gt = aligned_vertices(pred_verts, gt_verts, transform)
    if aligned.shape != gt.shape:
        raise ValueError(f"pred and gt vertex arrays differ: {aligned.shape} vs {gt.shape}")
    return float(np.mean(np.linalg.norm(aligned - gt, axis=-1)))


def aligned_vertices(
    pred_verts: Any, gt_verts: Any, transform: tuple[Any, Any, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """`(pred_aligned, gt)` vertices: own Procrustes if `transform` is None, else the given transform."""
    if transform is None:
        return procrustes_align(pred_verts, gt_verts)
    gt = np.asarray(gt_verts, dtype=np.float64)
    return apply_similarity(pred_verts, *transform), gt


def precision_recall(pred_points: Any, gt_points: Any, threshold: float) -> tuple[float, float]:
    """Nearest-neighbour precision and recall between two point sets (no correspondence needed).

    precision = fraction of predicted points whose nearest GT point is closer than `threshold`;
    recall = fraction of GT points whose nearest predicted point is closer than `threshold` (strict
    `<`, as FreiHAND's evaluation).

    Args:
      pred_points: (P, D) points.
      gt_points: (Q, D) points, same D and unit.
      threshold: distance, > 0, in the points' unit (FreiHAND: 5 mm and 15 mm).
    """
    pred = np.asarray(pred_points, dtype=np.float64)
    gt = np.asarray(gt_points, dtype=np.float64)
    if pred.ndim != 2 or gt.ndim != 2 or pred.shape[1] != gt.shape[1] or pred.shape[1] not in (2, 3):
        raise ValueError(f"expected point sets (P, D) and (Q, D), D = 2 or 3, got {pred.shape} and {gt.shape}")
    if len(pred) == 0 or len(gt) == 0:
        raise ValueError(f"empty point set: {pred.shape}, {gt.shape}")
    if not (np.isfinite(pred).all() and np.isfinite(gt).all()):
        raise ValueError("point sets must be finite")
    if not np.isfinite(threshold) or not threshold > 0:
        raise ValueError(f"threshold must be a positive distance, got {threshold}")
    d_pred, _ = cKDTree(gt).query(pred)
    d_gt, _ = cKDTree(pred).query(gt)
    return float(np.mean(d_pred < threshold)), float(np.mean(d_gt < threshold))


def f_score(pred_points: Any, gt_points: Any, threshold: float) -> float:
    """F-score at `threshold` (FreiHAND's F@5 / F@15 mm): `2 P R / (P + R)`, 0 when P = R = 0.

    Args: as in `precision_recall`; one sample's point sets (average over samples yourself, or use
    `freihand_benchmark`).
    """
    p, r = precision_recall(pred_points, gt_points, threshold)
    return 0.0 if p + r == 0 else 2.0 * p * r / (p + r)


# --- reports --------------------------------------------------------------------------------------


def evaluate_keypoints(
    pred: Any, gt: Any, *, alignment: str, lo: float, hi: float, steps: int, visible: Any = None,
    align_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Align by name, then AUC and EPE over `linspace(lo, hi, steps)`; the report names the alignment.

    Returns:
      `{"alignment", "alignment_args", "thresholds": (lo, hi, steps), "auc", "epe_mean",
      "epe_median"}` (errors in the coordinates' unit).
    """
    align_kwargs = dict(align_kwargs or {})
    p, g = align(pred, gt, alignment, **align_kwargs)
    epe = end_point_errors(p, g, visible)
    return {
        "alignment": alignment,
        "alignment_args": align_kwargs,
        "thresholds": (float(lo), float(hi), int(steps)),
        "auc": auc_pck(p, g, lo, hi, steps, visible),
        "epe_mean": epe["epe_mean"],
        "epe_median": epe["epe_median"],
    }


def hand_benchmark_3d(
    pred: Any, gt: Any, visible: Any = None, *, alignment: str = "hand3d", to_mm: float = 1.0,
    align_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The STB / RHD 3D numbers, both 20-50 mm AUC conventions, with the alignment recorded.

    Args:
      pred, gt: (N, 21, 3) keypoints (OpenPose order unless `align_kwargs` give other indices).
      visible: (N, 21) bool, default all.
      alignment: a key of `ALIGNMENTS` ("hand3d" reproduces hand3d; "minimal_hand" Minimal-hand).
      to_mm: factor taking the coordinates to millimetres (1000.0 for metres).
      align_kwargs: keyword arguments of the alignment (joint indices).

    Returns:
      A dict: `"alignment"`, `"alignment_args"`, `"auc_0_50"` (hand3d, linspace(0, 50, 20)),
      `"auc_20_50_hand3d_slice"` (that curve from 21.05 mm), `"auc_20_50_linspace"`
      (linspace(20, 50, 15), Minimal-hand), `"epe_mean_mm"`, `"epe_median_mm"` (hand3d-style).
    """
    align_kwargs = dict(align_kwargs or {})
    p, g = align(np.asarray(pred, dtype=np.float64) * to_mm, np.asarray(gt, dtype=np.float64) * to_mm,
                 alignment, **align_kwargs)
    epe = end_point_errors(p, g, visible)
    return {
        "alignment": alignment,
        "alignment_args": align_kwargs,
        "auc_0_50": auc_pck(p, g, 0.0, 50.0, HAND3D_STEPS, visible),
        "auc_20_50_hand3d_slice": auc_pck_hand3d_slice(p, g, visible),
        "auc_20_50_linspace": auc_pck(p, g, 20.0, 50.0, MINIMAL_HAND_STEPS, visible),
        "epe_mean_mm": epe["epe_mean"],
        "epe_median_mm": epe["epe_median"],
    }


def hand_benchmark_2d(pred: Any, gt: Any, visible: Any = None) -> dict[str, Any]:
    """The 2D numbers (RHD at 320x240, MPII+NZSL in original pixels): no alignment, 0-30 px.

    Args:
      pred, gt: (N, K, 2) pixel coordinates in the benchmark's frame.
      visible: (N, K) bool, default all.

    Returns:
      `{"alignment": "none", "auc_0_30": AUC over linspace(0, 30, 20) px, "epe_mean_px",
      "epe_median_px"}`.
    """
    pred, gt = _as_keypoints(pred, gt, dims=(2,))
    epe = end_point_errors(pred, gt, visible)
    return {
        "alignment": "none",
        "auc_0_30": auc_pck(pred, gt, 0.0, 30.0, HAND3D_STEPS, visible),
        "epe_mean_px": epe["epe_mean"],
        "epe_median_px": epe["epe_median"],
    }


def freihand_benchmark(
    pred_joints: Any, gt_joints: Any, pred_verts: Any = None, gt_verts: Any = None, *,
    to_mm: float = 1.0, mesh_alignment: str = "own",
) -> dict[str, Any]:
    """FreiHAND's numbers: PA-MPJPE, 3D AUC 0-50 mm (100 steps) on aligned joints, PA-MPVPE, F@5/F@15.

    Args:
      pred_joints, gt_joints: (N, 21, 3) joints (FreiHAND: metres, so `to_mm=1000.0`).
      pred_verts, gt_verts: (N, V, 3) / (N, V', 3) vertices, or None to skip the mesh metrics.
      to_mm: factor taking the coordinates to millimetres.
      mesh_alignment: "own" (the mesh's own Procrustes; needs V = V', MANO topology) or "keypoints"
        (the joints' transform; any topology, PA-MPVPE then only if V = V').

    Returns:
      `{"alignment": "procrustes", "pa_mpjpe_mm", "auc_0_50"}` and, with vertices,
      `"mesh_alignment", "pa_mpvpe_mm", "f_at_5mm", "f_at_15mm"` (F averaged over samples).
    """
    pj = np.asarray(pred_joints, dtype=np.float64) * to_mm
    gj = np.asarray(gt_joints, dtype=np.float64) * to_mm
    transform = procrustes_transform(pj, gj)
    aligned = apply_similarity(pj, *transform)
    out: dict[str, Any] = {
        "alignment": "procrustes",
        "pa_mpjpe_mm": float(np.mean(np.linalg.norm(aligned - gj, axis=-1))),
        "auc_0_50": auc_pck(aligned, gj, 0.0, 50.0, FREIHAND_STEPS),
    }
    if (pred_verts is None) != (gt_verts is None):
        raise ValueError("pass both pred_verts and gt_verts, or neither")
    if pred_verts is None:
        return out
    if mesh_alignment not in ("own", "keypoints"):
        raise ValueError(f"mesh_alignment must be 'own' or 'keypoints', got {mesh_alignment!r}")
    pv = np.asarray(pred_verts, dtype=np.float64) * to_mm
    gv = np.asarray(gt_verts, dtype=np.float64) * to_mm
    if pv.ndim != 3 or gv.ndim != 3 or len(pv) != len(pj) or len(gv) != len(pj):
        raise ValueError(f"expected vertices (N, V, 3) for N = {len(pj)}, got {pv.shape} and {gv.shape}")
    pv, gv = aligned_vertices(pv, gv, None if mesh_alignment == "own" else transform)
    out["mesh_alignment"] = mesh_alignment
    if pv.shape == gv.shape:
        out["pa_mpvpe_mm"] = float(np.mean(np.linalg.norm(pv - gv, axis=-1)))
    out["f_at_5mm"] = float(np.mean([f_score(a, b, 5.0) for a, b in zip(pv, gv)]))
    out["f_at_15mm"] = float(np.mean([f_score(a, b, 15.0) for a, b in zip(pv, gv)]))
    return out
