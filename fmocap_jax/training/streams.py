"""The data order: an endless, seeded, resumable stream of training examples from mixed datasets.

Each example `k` of a run picks its dataset by the per-dataset sampling weights (`rng([seed, 1, k])`),
and each dataset is walked in epochs, a fresh permutation per epoch (`rng([seed, 2, d, epoch])`). The
stream's position (`DataOrder`: examples drawn, draws per dataset, samples skipped) is what a
checkpoint stores, and example `k`'s own random draws (augmentation) use `rng([seed, 3, k])`, so a
resumed run sees exactly the batches an uninterrupted one would. A sample that `prepare` rejects
(returns None: e.g. no visible keypoint) is skipped and counted, the next draw taking its place.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["DataOrder", "MixedStream"]


@dataclasses.dataclass(frozen=True)
class DataOrder:
    """The position of a `MixedStream` (JSON-able, stored in checkpoints)."""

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


class MixedStream:
    """Several datasets mixed by sampling weights; a deterministic function of the seed.

    Args:
        datasets: sized, indexable collections of samples.
        weights: one sampling weight per dataset (normalised here).
        prepare: `(sample, rng) -> example or None`, one training example from one sample.
        stack: examples -> a batch (numpy arrays with a leading axis).
        seed: the run's data seed.
    """

    def __init__(self, datasets: Sequence[Any], weights: Sequence[float],
                 prepare: Callable[[Any, np.random.Generator], Any], stack: Callable[[list], Any], *, seed: int = 0):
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
        self.prepare, self.stack = prepare, stack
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

    def next_batch(self, order: DataOrder, batch_size: int) -> tuple[Any, DataOrder]:
        """`batch_size` examples from `order` on, and the order after them.

        Raises:
            ValueError: more than half of over 1000 draws were unusable (the data is broken).
        """
        draws, k, skipped = list(order.draws), order.examples, order.skipped
        examples: list = []
        while len(examples) < batch_size:
            if skipped > 1000 and skipped > k // 2:
                raise ValueError(f"{skipped} of {k} samples were unusable (no visible keypoint); check the datasets")
            d, i = self._draw(k, draws)
            example = self.prepare(self.datasets[d][i], np.random.default_rng([self.seed, 3, k]))
            k += 1
            if example is None:
                skipped += 1
                continue
            examples.append(example)
        return self.stack(examples), DataOrder(k, tuple(draws), skipped)
