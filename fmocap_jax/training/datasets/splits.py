"""The paper's train / validation splits (section 4.2) and a `Subset` view of a dataset.

* FreiHAND: "we randomly select 80% of samples from original training set as training data and use the
  remaining 20% of samples for validation". FreiHAND's training images are 4 versions of each annotated
  sample (`freihand.FreiHand`), so split the *annotations*, not the images, or the same hand lands on both
  sides: `split_by_group(dataset.annotation_ids)` (every group has the same size, so the fraction is
  the same as by sample); with one version, `split_by_sample(len(dataset))` is equivalent.
* HO-3D: "we randomly choose 80% of sequences from the original training set as training data and use the
  remaining 20% of sequences for validation": `split_by_group(dataset.sequences)`, whole sequences on one
  side.

Both draw from `numpy.random.default_rng(seed)`: the same arguments give the same split on any machine
(numpy's PCG64 permutation is stable across versions). Validation takes `round(val_fraction * n)` samples
(or groups), rounding halves up. Index arrays are int64, sorted ascending, disjoint, and together cover
`range(num_samples)`.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np

from ..samples import HandDataset, HandSample
from .readers import dataset_index

__all__ = ["Subset", "split_by_group", "split_by_sample"]


def _check_fraction(val_fraction: float) -> float:
    fraction = float(val_fraction)
    if not (0.0 <= fraction <= 1.0):
        raise ValueError(f"val_fraction must be in [0, 1], got {val_fraction!r}")
    return fraction


def _num_val(fraction: float, count: int) -> int:
    return int(np.floor(fraction * count + 0.5))


def split_by_sample(num_samples: int, val_fraction: float = 0.2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random split of `range(num_samples)`: `round(val_fraction * num_samples)` go to validation.

    Returns:
      train_idx, val_idx: (num_samples - n_val,) and (n_val,) int64, each sorted ascending.
    Raises:
      ValueError: `num_samples` negative or not an integer, `val_fraction` outside [0, 1].
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 0:
        raise ValueError(f"num_samples must be a non-negative integer, got {num_samples!r}")
    fraction = _check_fraction(val_fraction)
    order = np.random.default_rng(seed).permutation(int(num_samples))
    n_val = _num_val(fraction, int(num_samples))
    return np.sort(order[n_val:]).astype(np.int64), np.sort(order[:n_val]).astype(np.int64)


def split_by_group(groups: Sequence[Hashable], val_fraction: float = 0.2,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random split of whole groups (HO-3D sequences): every sample of a group lands on one side.

    The distinct groups are sorted (so the split does not depend on the samples' order), permuted with
    the seed, and the first `round(val_fraction * num_groups)` go to validation.

    Args:
      groups: (N,) per-sample group labels, e.g. `Ho3d.sequences` (str) or `FreiHand.annotation_ids`
        (int); labels of one kind, so that they sort.
    Returns:
      train_idx, val_idx: int64 sample indices into `groups`, each sorted ascending.
    Raises:
      ValueError: `val_fraction` outside [0, 1], or labels that do not sort.
    """
    fraction = _check_fraction(val_fraction)
    labels = list(groups)
    try:
        distinct = sorted(set(labels))
    except TypeError as error:
        raise ValueError(f"group labels must be of one sortable kind ({error})") from None
    order = np.random.default_rng(seed).permutation(len(distinct))
    val_groups = {distinct[i] for i in order[:_num_val(fraction, len(distinct))]}
    is_val = np.fromiter((label in val_groups for label in labels), dtype=bool, count=len(labels))
    return np.flatnonzero(~is_val).astype(np.int64), np.flatnonzero(is_val).astype(np.int64)


class Subset:
    """The samples `indices` of a dataset, in that order (a `HandDataset` itself).

    Attributes:
      dataset: the underlying dataset.
      indices: (M,) int64 indices into it.
      name: the underlying dataset's name.
    """

    def __init__(self, dataset: HandDataset, indices):
        index_array = np.asarray(indices)
        if index_array.ndim != 1 or (index_array.size and index_array.dtype.kind not in "iu"):
            raise ValueError(f"Subset indices must be a 1-d integer array, got shape {index_array.shape} "
                             f"of {index_array.dtype}")
        index_array = index_array.astype(np.int64)
        size = len(dataset)
        if index_array.size and (index_array.min() < 0 or index_array.max() >= size):
            raise ValueError(f"Subset indices must lie in [0, {size}) for {getattr(dataset, 'name', 'the dataset')}, "
                             f"got {index_array.min()}..{index_array.max()}")
        self.dataset = dataset
        self.indices = index_array
        self.name = dataset.name

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> HandSample:
        return self.dataset[int(self.indices[dataset_index(index, len(self), "subset")])]
