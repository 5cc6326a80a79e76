"""The paper's hand-module experiments as named presets (tables 2, 3, 4) and the synthetic `smoke` run.

Every preset is a `HandTrainConfig`. The paper's settings are used where it gives them (Adam 1e-4,
224x224 crops, the loss weights 10/100/10/0.1, the datasets of each row, the augmentation switches of
each row, betas fixed to zero for "no-shape-params"); where it is silent the choice is ours and said
here: batch 64; 100 epochs of the mixture's largest dataset is not defined for a weighted mixture, so
a fixed 200k steps; every dataset of a row sampled with equal weight; evaluation on STB (test sequence
B1, 3D AUC 20-50 mm), RHD (evaluation split, 3D AUC 20-50 mm) and MPII+NZSL (manual_test, 2D AUC
0-30 px), the three columns of table 2 (tables 3 and 4 report the last).

The body module's recipe (section 4.1) has `body-eft` (SPIN's network fine-tuned on EFT's COCO fits, Adam
5e-5; `init_from` FrankMocap's / SPIN's body checkpoint) and `body-smoke` (synthetic bodies, from scratch).

`smoke` trains on the synthetic hands (`datasets.SyntheticHands`, rendered from the embedded model) at
64x64, a few CPU minutes, evaluated on a held-out synthetic set (another seed).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from ..body.body_model import load_smplx
from ..body.synthetic import default_model_path
from .body_recipe import BodyTrainConfig, open_body_dataset, train_body
from .datasets import open_hand_dataset, open_hand_eval_samples
from .hand_recipe import HandTrainConfig, train_hand

__all__ = ["BODY_PRESETS", "HAND_PRESETS", "TABLE_ROWS", "run_body_preset", "run_hand_preset"]

_ALL = ("freihand", "ho3d", "mtc", "stb", "rhd")
_BENCHMARKS = ("stb:test", "rhd:evaluation", "mpii_nzsl:manual_test")


def _paper(name: str, datasets=_ALL, **kw) -> HandTrainConfig:
    return HandTrainConfig(name=name, datasets=tuple((d, 1.0) for d in datasets), eval_datasets=_BENCHMARKS,
                           image_size=224, batch_size=64, steps=200_000, eval_every=10_000,
                           checkpoint_every=1000, log_every=50, **kw)


_TABLE3 = {
    "freihand": ("freihand",),
    "ho3d": ("ho3d",),
    "freihand+ho3d": ("freihand", "ho3d"),
    "mtc+stb+rhd": ("mtc", "stb", "rhd"),
    "freihand+ho3d+mtc": ("freihand", "ho3d", "mtc"),
    "freihand+ho3d+mtc+stb": ("freihand", "ho3d", "mtc", "stb"),
    "freihand+ho3d+mtc+rhd": ("freihand", "ho3d", "mtc", "rhd"),
    "full": _ALL,
}

HAND_PRESETS: dict[str, HandTrainConfig] = {
    "table2-full": _paper("table2-full"),
    "table2-less-datasets": _paper("table2-less-datasets", ("mtc", "stb", "rhd")),
    "table2-no-data-augment": _paper("table2-no-data-augment", augmentation="none"),
    "table2-no-shape-params": _paper("table2-no-shape-params", use_shape=False),
    **{f"table3-{k}": _paper(f"table3-{k}", v) for k, v in _TABLE3.items()},
    **{f"table4-{k}": _paper(f"table4-{k}", augmentation=k)
       for k in ("none", "position+rescale", "position+rescale+color", "position+rescale+color+rotation", "full")},
    "smoke": HandTrainConfig(
        name="smoke", datasets=(("synthetic", 1.0),), eval_datasets=("synthetic:val",),
        augmentation="position+rescale", image_size=64, batch_size=16, steps=240, learning_rate=3e-4,
        log_every=10, eval_every=80, checkpoint_every=80, synthetic_samples=768, eval_samples=128,
        synthetic_options=(("orientation", "palm_cone"), ("palm_cone_deg", 45.0), ("roll_range_deg", (-45.0, 45.0)))),
}
"""Every runnable experiment, by name."""

TABLE_ROWS: dict[str, list[tuple[str, str]]] = {
    "table2": [("Ours-less-datasets", "table2-less-datasets"), ("Ours-no-data-augment", "table2-no-data-augment"),
               ("Ours-no-shape-params", "table2-no-shape-params"), ("Ours", "table2-full")],
    "table3": [(k, f"table3-{k}") for k in _TABLE3],
    "table4": [(k, f"table4-{k}") for k in ("none", "position+rescale", "position+rescale+color",
                                             "position+rescale+color+rotation", "full")],
}
"""The rows of each table: (the paper's row label, preset)."""


def _eval_value(evals: list[dict], dataset: str, key: str, step: int | None) -> float | None:
    """`key` of the evaluation of `dataset` at `step` (None: its last evaluation)."""
    rows = [e for e in evals if e["dataset"] == dataset and (step is None or e["step"] == step)]
    value = rows[0 if step is not None else -1].get(key) if rows else None
    return None if value in (None, "") else float(value)


def _preset(presets: dict, name: str, model_path: str | None, **overrides):
    """The preset (with the `overrides` that are not None, e.g. `steps`, `resnet_layers`) and the body model."""
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; `--list` shows them")
    config = dataclasses.replace(presets[name], **{k: v for k, v in overrides.items() if v is not None})
    return config, load_smplx(model_path or default_model_path())


def _summary_json(name: str, summary: dict, config, run_dir: Path, key: str, label: str) -> dict:
    """The `--json` line: steps, first/last loss, and `key` on the first held-out set at step 0 and last."""
    evals, first_set = summary["evals"], (config.eval_datasets or ("",))[0]
    return {"preset": name, "steps": summary["steps"], "loss_first": summary["loss_first"],
            "loss_last": summary["loss_last"], f"{label}_first": _eval_value(evals, first_set, key, 0),
            f"{label}_last": _eval_value(evals, first_set, key, None), "devices": summary["devices"],
            "steps_per_s": summary["steps_per_s"], "run_dir": str(run_dir)}


def run_hand_preset(name: str, *, out: str | os.PathLike | None = None, data_root: str | None = None,
                    model_path: str | None = None, num_devices: int | None = None, steps: int | None = None,
                    resnet_layers: tuple[int, ...] | None = None, progress: bool = True,
                    stop_after: int | None = None) -> dict[str, Any]:
    """Run (or resume) a preset; returns the summary with a `"json"` entry for `--json` (`auc_first`,
    `auc_last`: the 3D AUC 20-50 mm, linspace, on the first held-out set). `steps` and `resnet_layers`
    (the trunk's bottlenecks per stage), where given, override the preset's.

    Raises:
        ValueError: unknown preset. `FmocapError`s: missing datasets, a bad model file, a checkpoint of
        another configuration.
    """
    config, model = _preset(HAND_PRESETS, name, model_path, steps=steps, resnet_layers=resnet_layers)
    synthetic = dict(model=model, seed=config.seed, synthetic_options=config.synthetic_options)
    datasets = [open_hand_dataset(d, data_root, synthetic_samples=config.synthetic_samples, **synthetic)
                for d, _ in config.datasets]
    eval_sets = {d: open_hand_eval_samples(d, data_root, limit=config.eval_samples, **synthetic)
                 for d in config.eval_datasets}
    run_dir = Path(out) if out else Path("runs") / name
    summary = train_hand(config, run_dir, model, datasets, eval_sets, num_devices=num_devices,
                         progress=progress, stop_after=stop_after)
    summary["json"] = _summary_json(name, summary, config, run_dir, "auc_20_50_linspace", "auc")
    return summary


BODY_PRESETS: dict[str, BodyTrainConfig] = {
    "body-eft": BodyTrainConfig(
        name="body-eft", datasets=(("eft:eft_fitting/COCO2014-All-ver01.json:coco/train2014", 1.0),),
        init_from="smplx_spin/body_module.pt", image_size=224, batch_size=64, steps=50_000, learning_rate=5e-5),
    "body-smoke": BodyTrainConfig(
        name="body-smoke", datasets=(("synthetic", 1.0),), eval_datasets=("synthetic:val",), image_size=64,
        batch_size=16, steps=120, learning_rate=2e-4, log_every=10, eval_every=60, checkpoint_every=60,
        synthetic_samples=256, eval_samples=64),
}
"""The body fine-tuning runs. `body-eft` reads, under the data root, EFT's fits, COCO's images and the
starting network (FrankMocap's `extra_data/body_module/pretrained_weights/SMPLX-...pt` or SPIN's)."""


def run_body_preset(name: str, *, out=None, data_root: str | None = None, model_path: str | None = None,
                    num_devices: int | None = None, steps: int | None = None,
                    resnet_layers: tuple[int, ...] | None = None, progress: bool = True,
                    stop_after: int | None = None) -> dict[str, Any]:
    """Run (or resume) a body preset; the summary's `"json"` has steps, losses and MPJPE first/last
    (`steps`, `resnet_layers` as for `run_hand_preset`)."""
    config, model = _preset(BODY_PRESETS, name, model_path, steps=steps, resnet_layers=resnet_layers)
    if config.init_from and data_root:
        config = dataclasses.replace(config, init_from=str(Path(data_root) / config.init_from))
    kw = dict(model=model, image_size=config.image_size, seed=config.seed)
    datasets = [open_body_dataset(d, data_root, synthetic_samples=config.synthetic_samples, **kw)
                for d, _ in config.datasets]
    eval_sets = {}
    for spec in config.eval_datasets:
        ds = open_body_dataset(spec.split(":")[0], data_root, synthetic_samples=config.eval_samples,
                               split="val", **kw)
        eval_sets[spec] = [ds[i] for i in range(min(len(ds), config.eval_samples))]
    run_dir = Path(out) if out else Path("runs") / name
    summary = train_body(config, run_dir, model, datasets, eval_sets, num_devices=num_devices,
                         progress=progress, stop_after=stop_after)
    summary["json"] = _summary_json(name, summary, config, run_dir, "mpjpe_mm", "mpjpe")
    return summary
