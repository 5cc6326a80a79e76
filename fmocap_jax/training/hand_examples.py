"""From `HandSample`s to training batches: the paper's preprocessing, the crop, augmentation, mixing.

`prepare_hand_example` turns one loader sample into one `HandExample` (numpy, float32):

1. left hands mirrored to right (`hand_preprocess.mirror_sample_to_right`), as the network sees them;
2. the crop "given by 2D hand keypoints" (paper section 4.1): the box of the visible keypoints through
   FrankMocap's square-and-margin rule (`preprocess.hand_crop_box`), zero-padded to a square,
   resized to `image_size`;
3. augmentation (`augment.augment`, the configured switches), annotations carried along;
4. 3D keypoints rescaled about the wrist to our hand model's middle knuckle length
   (`hand_preprocess.rescale_to_knuckle`; paper section 3.2, preprocessing step 1), finger poses turned
   into offsets from the model's mean hand (what the network regresses);
5. keypoints leaving the crop become invisible; the image is normalised as the network expects.

`MixedHandStream` is the data order: an endless, seeded stream of `(dataset, index)` draws. Each
example picks its dataset by the per-dataset sampling weights (`rng([seed, 1, k])` for example `k`),
and each dataset is walked in epochs, a fresh permutation per epoch (`rng([seed, 2, d, epoch])`).
Its position (`DataOrder`: examples drawn, draws per dataset) is what a checkpoint stores, and the
example's augmentation seed is `[seed, 3, k]`, so a resumed run sees exactly the batches an
uninterrupted one would. Samples with no visible keypoint are skipped (and counted), the next draw
taking their place.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import cv2
import numpy as np

from ..preprocess import hand_crop_box
from .augment import NO_AUGMENTATION, Augmentation, augment
from .hand_losses import HandExample
from .hand_preprocess import mirror_sample_to_right, rescale_to_knuckle
from .samples import HandDataset, HandSample

__all__ = ["DataOrder", "HandReference", "MixedHandStream", "prepare_hand_example", "stack_examples"]


@dataclasses.dataclass(frozen=True)
class HandReference:
    """What the preprocessing needs of our hand model."""

    hand_mean: np.ndarray
    """(15, 3) the model's right mean hand (`SmplxModel.right_hand_mean`), radians."""
    knuckle_length: float
    """Middle-finger MCP->PIP length of our model's hand, metres (`hand_preprocess.reference_knuckle_length`)."""


def _keypoint_box(points: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return float(lo[0]), float(lo[1]), float(max(hi[0] - lo[0], 1.0)), float(max(hi[1] - lo[1], 1.0))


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
    x0, y0, x1, y1 = hand_crop_box(sample.image.shape, _keypoint_box(kp2d[visible]))
    if x1 <= x0 or y1 <= y0:
        return None
    side = max(x1 - x0, y1 - y0)
    square = np.zeros((side, side, 3), np.uint8)
    square[: y1 - y0, : x1 - x0] = sample.image[y0:y1, x0:x1]
    crop = cv2.resize(square, (image_size, image_size), interpolation=cv2.INTER_AREA
                      if side > image_size else cv2.INTER_LINEAR)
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
        image=((out.image.astype(f32) / 255.0 - 0.5) / 0.5).astype(f32),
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


@dataclasses.dataclass(frozen=True)
class DataOrder:
    """The position of a `MixedHandStream` (JSON-able, stored in checkpoints)."""

    examples: int = 0
    """Draws taken so far (skipped samples included)."""
    draws: tuple[int, ...] = ()
    """Draws taken from each dataset."""
    skipped: int = 0

    def to_json(self) -> dict:
        return {"examples": self.examples, "draws": list(self.draws), "skipped": self.skipped}

    @classmethod
    def from_json(cls, obj: dict) -> DataOrder:
        return cls(int(obj["examples"]), tuple(int(d) for d in obj["draws"]), int(obj.get("skipped", 0)))


class MixedHandStream:
    """Several hand datasets mixed by sampling weights; a deterministic function of the seed.

    Args:
        datasets: the training datasets (`HandDataset`s).
        weights: one sampling weight per dataset (normalised here).
        reference: for `prepare_hand_example`.
        image_size: the crop side.
        augmentation: the augmentation switches.
        seed: the run's data seed.
    """

    def __init__(self, datasets: Sequence[HandDataset], weights: Sequence[float], reference: HandReference, *,
                 image_size: int, augmentation: Augmentation, seed: int = 0):
        if not datasets or len(datasets) != len(weights):
            raise ValueError("one weight per dataset, at least one dataset")
        w = np.asarray(weights, np.float64)
        if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"sampling weights must be >= 0 with a positive sum, got {list(weights)}")
        for ds in datasets:
            if len(ds) == 0:
                raise ValueError(f"dataset {getattr(ds, 'name', ds)!r} is empty")
        self.datasets = list(datasets)
        self.probabilities = w / w.sum()
        self.reference = reference
        self.image_size = int(image_size)
        self.augmentation = augmentation
        self.seed = int(seed)

    def start(self) -> DataOrder:
        return DataOrder(0, (0,) * len(self.datasets), 0)

    @functools.lru_cache(maxsize=16)
    def _permutation(self, dataset: int, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, 2, dataset, epoch]).permutation(len(self.datasets[dataset]))

    def _draw(self, k: int, draws: list[int]) -> tuple[int, int]:
        d = 0 if len(self.datasets) == 1 else int(
            np.random.default_rng([self.seed, 1, k]).choice(len(self.datasets), p=self.probabilities))
        j = draws[d]
        draws[d] += 1
        n = len(self.datasets[d])
        return d, int(self._permutation(d, j // n)[j % n])

    def next_batch(self, order: DataOrder, batch_size: int) -> tuple[HandExample, DataOrder]:
        """`batch_size` examples from `order` on, and the order after them."""
        draws, k, skipped = list(order.draws), order.examples, order.skipped
        examples: list[HandExample] = []
        while len(examples) < batch_size:
            if skipped > 1000 and skipped > k // 2:  # mostly unusable data: stop, do not loop forever
                raise ValueError(f"{skipped} of {k} samples had no visible keypoint; check the datasets")
            d, i = self._draw(k, draws)
            example = prepare_hand_example(self.datasets[d][i], np.random.default_rng([self.seed, 3, k]),
                                           self.reference, image_size=self.image_size,
                                           augmentation=self.augmentation)
            k += 1
            if example is None:
                skipped += 1
                continue
            examples.append(example)
        return stack_examples(examples), DataOrder(k, tuple(draws), skipped)
