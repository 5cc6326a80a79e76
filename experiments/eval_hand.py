"""Evaluate a hand network on the hand benchmarks (paper section 4.3; tables 2-4's columns).

    python experiments/eval_hand.py --preset table2-full --data-root /data/hands
        # runs/table2-full/hand_regressor.npz on the preset's sets -> runs/table2-full/eval_final.json
    python experiments/eval_hand.py --checkpoint pose_shape_best.pth --mean-params mean_mano_params.pkl \
        --sets stb:test rhd:evaluation mpii_nzsl:manual_test --data-root /data/hands --json
    python experiments/eval_hand.py --preset smoke          # the synthetic held-out set, no download

Protocols (`fmocap_jax.evaluation`; `docs/frankmocap-conventions.md` §7): STB and RHD 3D AUC over
20-50 mm, reported both ways (hand3d's slice of its 0-50 mm curve, and linspace(20, 50, 15)), after
the named alignment (`--alignment hand3d`: root-relative, prediction scaled to the ground truth's
middle-finger bone; `minimal_hand`); MPII+NZSL 2D AUC over 0-30 px in original-image pixels, no
alignment. Crops come from the ground-truth keypoints (the training-time rule; the paper's test-time
crops came from OpenPose, which is not available here). Every result records its alignment.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", help="evaluate runs/<preset> (or --run) on the preset's evaluation sets")
    p.add_argument("--run", help="the run folder (default runs/<preset>)")
    p.add_argument("--checkpoint", help="a hand network: our .npz or FrankMocap's pose_shape_best.pth")
    p.add_argument("--mean-params", help="mean_mano_params.pkl (for a FrankMocap .pth)")
    p.add_argument("--sets", nargs="*", help="name:split evaluation sets")
    p.add_argument("--data-root", default=os.environ.get("FMOCAP_DATA"))
    p.add_argument("--model", help="SMPL-X model file (default: the embedded synthetic model)")
    p.add_argument("--image-size", type=int, help="crop side (default: the preset's, else 224)")
    p.add_argument("--alignment", default="hand3d", choices=("hand3d", "minimal_hand"))
    p.add_argument("--limit", type=int, help="at most this many samples per set")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from fmocap_jax.files.atomic_files import atomic_write_json
    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.errors import FmocapError
    from fmocap_jax.body.hand_model import make_hand_model
    from fmocap_jax.regressors.frankmocap import load_frankmocap_hand
    from fmocap_jax.body.synthetic import default_model_path
    from fmocap_jax.training.datasets import open_hand_eval_samples
    from fmocap_jax.training.experiments import HAND_PRESETS
    from fmocap_jax.training.hand_recipe import evaluate_hand_network

    try:
        config = None
        if args.preset:
            if args.preset not in HAND_PRESETS:
                raise ValueError(f"unknown preset {args.preset!r}")
            config = HAND_PRESETS[args.preset]
        run = Path(args.run or (Path("runs") / args.preset if args.preset else "."))
        checkpoint = Path(args.checkpoint) if args.checkpoint else run / "hand_regressor.npz"
        sets = args.sets or (list(config.eval_datasets) if config else [])
        if not sets:
            raise ValueError("no evaluation sets: give --sets or --preset")
        image_size = args.image_size or (config.image_size if config else 224)
        limit = args.limit if args.limit is not None else (config.eval_samples if config else None)
        model = load_smplx(args.model or default_model_path())
        hand = make_hand_model(model, "right")
        net = load_frankmocap_hand(checkpoint, args.mean_params)
        results = {"checkpoint": str(checkpoint), "image_size": image_size, "sets": {}}
        for spec in sets:
            samples = open_hand_eval_samples(spec, args.data_root, model=model, limit=limit,
                                             seed=config.seed if config else 0,
                                             synthetic_options=config.synthetic_options if config else ())
            results["sets"][spec] = evaluate_hand_network(net, model, hand, samples, image_size=image_size,
                                                          alignment=args.alignment)
            print(f"eval_hand: {spec}: " + ", ".join(f"{k} {v:.4f}" for k, v in results["sets"][spec].items()
                                                      if isinstance(v, float)), file=sys.stderr)
    except (FmocapError, ValueError, OSError) as exc:
        print(f"eval_hand: {exc}", file=sys.stderr)
        return 2
    if args.preset or args.run:
        atomic_write_json(run / "eval_final.json", results)
    print(json.dumps(results) if args.json else json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
