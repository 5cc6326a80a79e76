"""The `fmocap` command line. Input problems end with one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import FmocapError


def _make_model(args: argparse.Namespace) -> None:
    from .synthetic import write_synthetic_smplx

    path = write_synthetic_smplx(args.out, seed=args.seed)
    print(f"wrote the embedded synthetic SMPL-X model (seed {args.seed}) to {path}")


def _demo(args: argparse.Namespace) -> None:
    from .demo import run_demo

    for path in run_demo(args.out, args.smplx_model):
        print(f"wrote {path}")


def _convert_checkpoint(args: argparse.Namespace) -> None:
    from .regressors import load_frankmocap_body, load_frankmocap_hand, save_regressor

    if args.out.suffix != ".npz":
        raise FmocapError(f"--out must name a .npz file, got {args.out}")
    load = load_frankmocap_hand if args.kind == "hand" else load_frankmocap_body
    net = load(args.checkpoint, args.mean_params)
    save_regressor(args.out, net)
    print(f"wrote the {args.kind} regressor converted from {args.checkpoint} to {args.out}")
    if args.kind == "body" and net.unexpected_keys:
        print(f"ignored {len(net.unexpected_keys)} unexpected checkpoint key(s): {', '.join(net.unexpected_keys)}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fmocap", description="FrankMocap in JAX: whole-body SMPL-X motion capture.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    make = sub.add_parser("make-model", help="write the embedded synthetic SMPL-X-format model (.npz)")
    make.add_argument("--out", type=Path, required=True, help="output .npz path")
    make.add_argument("--seed", type=int, default=0, help="generator seed (default 0, the embedded default)")
    make.set_defaults(func=_make_model)

    demo = sub.add_parser("demo", help="pose the body model, export meshes and a picture")
    demo.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output/)")
    demo.add_argument("--smplx-model", type=Path, default=None,
                      help="an SMPL-X .npz/.pkl file (default: the embedded synthetic model)")
    demo.set_defaults(func=_demo)

    convert = sub.add_parser("convert-checkpoint",
                             help="convert FrankMocap's released hand or body network to our .npz")
    convert.add_argument("kind", choices=("hand", "body"), help="which network the checkpoint holds")
    convert.add_argument("checkpoint", type=Path,
                         help="pose_shape_best.pth (hand) or the SPIN-style body .pt (weights under 'model')")
    convert.add_argument("--mean-params", type=Path, default=None,
                         help="mean_mano_params.pkl (hand, required) or smpl_mean_params.npz (body, used "
                              "when the checkpoint lacks the init_* buffers)")
    convert.add_argument("--out", type=Path, required=True, help="output .npz path")
    convert.set_defaults(func=_convert_checkpoint)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    # The command owns its process: run computations on the calling thread, which on small CPU
    # machines saves 0.1 ms of thread hand-over per call (see README, "Speed").
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    try:
        args.func(args)
    except (FmocapError, OSError) as err:  # bad input or an unwritable output: one line
        print(f"fmocap: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fmocap: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
