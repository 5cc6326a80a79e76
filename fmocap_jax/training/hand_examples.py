"""From `HandSample`s to training examples: the paper's preprocessing, the crop, augmentation.

`prepare_hand_example` turns one loader sample into one `HandExample` (numpy, float32):

1. left hands mirrored to right (`hand_preprocess.mirror_sample_to_right`), as the network sees them;
2. the crop "given by 2D hand keypoints" (paper section 4.1): the box of the visible keypoints through
   FrankMocap's square-and-margin rule (`preprocess.hand_square_crop`), zero-padded to a square,
   resized to `image_size`;
3. augmentation (`augment.augment`, the configured switches), annotations carried along;
4. 3D keypoints rescaled about the wrist to our hand model's middle knuckle length
   (`hand_preprocess.rescale_to_knuckle`; paper section 3.2, preprocessing step 1), finger poses turned
   into offsets from the model's mean hand (what the network regresses);
5. keypoints leaving the crop become invisible; the image is normalised as the network expects.

`training.streams.MixedStream` mixes datasets and orders the draws; `prepare_hand_example` and
`stack_examples` are what it is given for hands.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..regressors.preprocess import hand_network_input, hand_square_crop
from .augment import NO_AUGMENTATION, Augmentation, augment
from .hand_losses import HandExample
from .hand_preprocess import mirror_sample_to_right, rescale_to_knuckle
from .samples import HandSample

__all__ = ["HandReference", "keypoint_box", "prepare_hand_example", "square_crop", "stack_examples"]


@dataclasses.dataclass(frozen=True)
class HandReference:
    """What the preprocessing needs of our hand model."""

    hand_mean: np.ndarray
    """(15, 3) the model's right mean hand (`SmplxModel.right_hand_mean`), radians."""
    knuckle_length: float
    """Middle-finger MCP->PIP length of our model's hand, metres (`hand_preprocess.reference_knuckle_length`)."""


def keypoint_box(points: np.ndarray) -> tuple[float, float, float, float]:
    """`(x0, y0, w, h)` of (N, 2) image points (at least 1 px each way)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return float(lo[0]), float(lo[1]), float(max(hi[0] - lo[0], 1.0)), float(max(hi[1] - lo[1], 1.0))


def square_crop(image: np.ndarray, points: np.ndarray, image_size: int) -> tuple[np.ndarray, int, int, int] | None:
    """The hand crop "given by 2D hand keypoints": FrankMocap's square-and-margin box around `points`
    (`preprocess.hand_square_crop`), resized to `image_size` (area-averaged when shrinking).

    Returns:
        `(crop (S, S, 3) uint8, x0, y0, side)`: crop pixel `u` is image pixel `x0 + u * side / S`;
        None if the box is empty.
    """
    return hand_square_crop(image, keypoint_box(points), image_size, interpolation=None)


def prepare_hand_example(
    sample: HandSample, rng: np.random.Generator, reference: HandReference, *, image_size: int,
    augmentation: Augmentation = NO_AUGMENTATION,
) -> HandExample | None:
    """One training example from one sample (module docstring); None if no keypoint is visible.

    Args:
        sample: a loader's sample (any side).
        rng: the example's generator (augmentation draws).
        reference: our model's mean hand and knuckle length.
        image_size: the crop side S (224 in the paper; smaller for quick runs).
        augmentation: which augmentations to apply.

    Returns:
        `HandExample` of numpy float32 arrays, or None.
    """
    sample = mirror_sample_to_right(sample)
    visible = np.asarray(sample.visible, bool)
    if not visible.any():
        return None
    kp2d = np.asarray(sample.keypoints_2d, np.float64)
    cropped = square_crop(sample.image, kp2d[visible], image_size)
    if cropped is None:
        return None
    crop, x0, y0, side = cropped
    kp_crop = (kp2d - np.array([x0, y0])) * (image_size / side)

    kp3d = None if sample.keypoints_3d is None else np.asarray(sample.keypoints_3d, np.float64)
    out = augment(rng, crop, kp_crop, kp3d, augmentation)
    visible = visible & np.all((out.keypoints_2d >= 0) & (out.keypoints_2d < image_size), axis=1)
    half = image_size / 2.0

    if out.keypoints_3d is None:
        kp3d_out, has_3d = np.zeros((21, 3)), 0.0
    else:
        kp3d_out, has_3d = rescale_to_knuckle(out.keypoints_3d, reference.knuckle_length, root=0), 1.0
    if sample.hand_pose is None:
        pose, has_pose = np.zeros((15, 3)), 0.0
    else:
        pose, has_pose = np.asarray(sample.hand_pose, np.float64) - reference.hand_mean, 1.0
    f32 = np.float32
    return HandExample(
        image=hand_network_input(out.image),
        keypoints_2d=((out.keypoints_2d - half) / half).astype(f32),
        visible=visible.astype(f32),
        keypoints_3d=np.asarray(kp3d_out, f32),
        has_3d=f32(has_3d),
        hand_pose=np.asarray(pose, f32),
        has_pose=f32(has_pose),
    )


def stack_examples(examples: Sequence[HandExample]) -> HandExample:
    """A batch: every field stacked along a new leading axis."""
    return HandExample(*(np.stack(fields) for fields in zip(*examples)))
