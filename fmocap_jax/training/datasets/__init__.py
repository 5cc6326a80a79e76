"""Hand dataset loaders: each reads its official layout into `training.samples.HandSample`.

| name        | class        | folder under the data root | annotations                  |
|-------------|--------------|----------------------------|------------------------------|
| `freihand`  | `FreiHand`   | `FreiHAND/`                | 2D, 3D, MANO pose            |
| `ho3d`      | `Ho3d`       | `HO3D/`                    | 2D, 3D, MANO pose            |
| `stb`       | `Stb`        | `STB/`                     | 2D, 3D (left hands)          |
| `rhd`       | `Rhd`        | `RHD_published_v2/`        | 2D, 3D                       |
| `mtc`       | `Mtc`        | `MTC/`                     | 2D, 3D (Panoptic hands)      |
| `mpii_nzsl` | `MpiiNzsl`   | `hand_labels/`             | 2D only (evaluation)         |
| `synthetic` | `SyntheticHands` | none: rendered from the body model | 2D, 3D, pose, orientation |

`open_hand_dataset(name, data_root)` gives a training set, `open_hand_eval_samples("name:split", ...)`
a held-out list. The paper's splits (`splits.py`): FreiHAND 80/20 by annotated hand (its four image
versions of one hand stay on one side), HO-3D 80/20 by sequence, from a fixed seed; STB trains on
B2-B6 and tests on B1; RHD and MPII+NZSL use their own training/evaluation splits.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...errors import DatasetError
from .freihand import FreiHand
from .ho3d import Ho3d
from .mpii_nzsl import MpiiNzsl
from .mtc import Mtc
from .rhd import Rhd
from .splits import Subset, split_by_group, split_by_sample
from .stb import Stb
from .synthetic_hands import SyntheticHandConfig, SyntheticHands

__all__ = [
    "DATASET_FOLDERS",
    "FreiHand",
    "Ho3d",
    "MpiiNzsl",
    "Mtc",
    "Rhd",
    "Stb",
    "Subset",
    "SyntheticHandConfig",
    "SyntheticHands",
    "open_hand_dataset",
    "open_hand_eval_samples",
    "split_by_group",
    "split_by_sample",
]

DATASET_FOLDERS = {"freihand": "FreiHAND", "ho3d": "HO3D", "stb": "STB", "rhd": "RHD_published_v2",
                   "mtc": "MTC", "mpii_nzsl": "hand_labels"}
MANO_HANDS_MEAN_FILE = "mano_right_hands_mean.npy"
"""Under the data root, optional: MANO's right `hands_mean` (45,), taken by the user from the licensed
`MANO_RIGHT.pkl`. FreiHAND's MANO poses are relative to it; without it FreiHAND gives no pose labels."""
SPLIT_SEED = 0
"""The seed of the FreiHAND and HO-3D 80/20 splits (fixed: every experiment uses the same split)."""
SYNTHETIC_VAL_SEED_OFFSET = 1000
"""The held-out synthetic set is the generator with seed `seed + this` (disjoint draws)."""


def _root(name: str, data_root: str | os.PathLike | None) -> Path:
    if data_root is None:
        raise DatasetError(f"dataset {name!r} needs --data-root (or $FMOCAP_DATA): the folder holding "
                           f"{DATASET_FOLDERS[name]}/")
    path = Path(data_root) / DATASET_FOLDERS[name]
    if not path.is_dir():
        raise DatasetError(f"dataset {name!r}: no folder {path}")
    return path


def _split(name: str, split: str, data_root, *, model=None, synthetic_samples: int = 1024, seed: int = 0,
           synthetic_options=()):
    if name == "synthetic":
        if model is None:
            raise ValueError("the synthetic dataset needs the body model")
        s = seed if split == "train" else seed + SYNTHETIC_VAL_SEED_OFFSET
        # rendered once, then kept (a few MB at 128 px): every epoch re-reads the same samples
        return SyntheticHands(model, num_samples=synthetic_samples, seed=s, cache_size=min(synthetic_samples, 8192),
                              config=SyntheticHandConfig(**dict(synthetic_options)))
    if name not in DATASET_FOLDERS:
        raise DatasetError(f"unknown dataset {name!r}; known: {', '.join(['synthetic', *DATASET_FOLDERS])}")
    root = _root(name, data_root)
    if name == "freihand":
        mean_file = Path(data_root) / MANO_HANDS_MEAN_FILE
        mean = _mano_hands_mean(mean_file) if mean_file.exists() else None
        if split == "test":
            return FreiHand(root, "evaluation", mano_hands_mean=mean)
        ds = FreiHand(root, "training", mano_hands_mean=mean)
        train, val = split_by_group(ds.annotation_ids, 0.2, SPLIT_SEED)
        return Subset(ds, train if split == "train" else val)
    if name == "ho3d":
        ds = Ho3d(root, "train")
        train, val = split_by_group(ds.sequences, 0.2, SPLIT_SEED)
        return Subset(ds, train if split == "train" else val)
    if name == "stb":
        return Stb(root, "train" if split == "train" else "test")
    if name == "rhd":
        return Rhd(root, "training", hands="all") if split == "train" else Rhd(root, "evaluation", hands="dominant")
    if name == "mtc":
        return Mtc(root, "training" if split == "train" else "testing")
    return MpiiNzsl(root, "manual_train" if split == "train" else "manual_test")


def _mano_hands_mean(path: Path):
    try:
        mean = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable .npy ({exc.__class__.__name__})") from None
    if mean.size != 45 or not np.all(np.isfinite(mean)):
        raise DatasetError(f"{path}: MANO's hands_mean must hold 45 finite numbers, got shape {mean.shape}")
    return mean.reshape(45).astype(np.float64)


_EVAL_SPLITS = {"val", "test", "evaluation", "manual_test", "testing"}


def open_hand_dataset(name: str, data_root: str | os.PathLike | None, *, model=None,
                      synthetic_samples: int = 1024, seed: int = 0, synthetic_options=()):
    """A training set by name (the table above): its training split.

    Raises:
        DatasetError: unknown name, no data root, or the dataset's folder or files missing (one line).
    """
    return _split(name, "train", data_root, model=model, synthetic_samples=synthetic_samples, seed=seed,
                  synthetic_options=synthetic_options)


def open_hand_eval_samples(spec: str, data_root: str | os.PathLike | None, *, model=None,
                           limit: int | None = None, seed: int = 0, synthetic_options=()) -> list:
    """A held-out set as a list of samples: `"name:split"` with split one of val (the 20% of FreiHAND
    / HO-3D, the synthetic held-out seed), test / evaluation / manual_test / testing (the dataset's
    own test split). `limit` keeps the first samples (a fixed subset)."""
    name, _, split = spec.partition(":")
    if split not in _EVAL_SPLITS:
        raise DatasetError(f"evaluation set {spec!r}: give name:split with split one of {sorted(_EVAL_SPLITS)}")
    ds = _split(name, "val" if split == "val" else "test", data_root, model=model,
                synthetic_samples=limit or 128, seed=seed, synthetic_options=synthetic_options)
    n = len(ds) if limit is None else min(limit, len(ds))
    return [ds[i] for i in range(n)]
