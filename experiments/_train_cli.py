"""The command line shared by `train_hand.py` and `train_body.py` (imports JAX only after `--devices`
has set up the host devices)."""

from __future__ import annotations

import argparse
import json
import os
import sys


def _depths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(n) for n in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 1,1,1,1, got {text!r}") from None


def parse(argv, description: str, default_preset: str):
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--preset", default=default_preset)
    p.add_argument("--list", action="store_true", help="print the presets and exit")
    p.add_argument("--out", help="run folder (default runs/<preset>)")
    p.add_argument("--data-root", default=os.environ.get("FMOCAP_DATA"), help="datasets' parent folder")
    p.add_argument("--model", help="SMPL-X model file (default: the embedded synthetic model)")
    p.add_argument("--devices", type=int, help="data-parallel devices (default: one, no mesh)")
    p.add_argument("--steps", type=int, help="override the preset's number of steps")
    p.add_argument("--resnet-layers", type=_depths, metavar="N,N,N,N",
                   help="a fresh network's bottlenecks per ResNet stage (default ResNet-50's 3,4,6,3)")
    p.add_argument("--json", action="store_true", help="end with one JSON line of results")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--coordinator", help="multi-host: the coordinator's host:port")
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--process-id", type=int, default=0)
    return p.parse_args(argv)


def main(argv, *, kind: str, description: str, default_preset: str) -> int:
    args = parse(argv, description, default_preset)
    if args.devices and args.devices > 1 and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        # Read by the host (CPU) platform only: on CPU it provides the devices, on GPU hosts it is inert.
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + f" --xla_force_host_platform_device_count={args.devices}").strip()
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from fmocap_jax.errors import FmocapError
    from fmocap_jax.training import experiments

    presets = experiments.HAND_PRESETS if kind == "hand" else experiments.BODY_PRESETS
    run = experiments.run_hand_preset if kind == "hand" else experiments.run_body_preset
    if args.list:
        for name, config in presets.items():
            print(f"{name:40s} {', '.join(n for n, _ in config.datasets)}")
        return 0
    if args.coordinator:
        import jax

        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
    try:
        summary = run(args.preset, out=args.out, data_root=args.data_root, model_path=args.model,
                      num_devices=args.devices, steps=args.steps, resnet_layers=args.resnet_layers,
                      progress=not args.no_progress)
    except (FmocapError, ValueError, OSError, FloatingPointError) as exc:
        print(f"{os.path.basename(sys.argv[0])}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(json.dumps(summary["json"]) if args.json else json.dumps(summary["json"], indent=1))
    return 0 if summary["finished"] else 130
