"""Crops per second: fmocap_jax's hand and body regressors vs the same networks in torch CPU.

Command:   .venv/bin/python experiments/bench_regressors.py [--rounds 4] [--reps 2]
               [--xla-flags '--xla_cpu_use_onednn=true'] [--sync-dispatch]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 1-1.5 minutes (building 4 torch models, compiling 4 JAX programs, then timing
           224x224 crops at batch 1 and 8).

Networks: the torch reference networks of the parity tests (`tests/torch_reference.py`): `HandNet`
(FrankMocap's hand module: ResNet-50 -> fc1 -> feat_encoder -> 3 regressor iterations) and `HMR`
(SPIN's body regressor: ResNet-50 -> 3 IEF iterations -> 6D -> rotation matrices), random weights
from `randomise(..., linear_scale=0.01)` (as in `tests/test_regressors.py`), `eval()` under
`torch.inference_mode()`, NCHW input. JAX side: the same weights converted with
`hand_regressor_from_state_dict` / `body_regressor_from_state_dict`, timed through the jitted
`hand_regressor` / `body_regressor` on NHWC float32 crops (the maximum relative deviation from torch
is printed first). Compile time is reported apart from run time.

torch runs in a worker process of its own (`_timing.Worker`), which builds the same models from the
same seeds; the two processes take turns, round by round, so that background load hits both alike.
Each figure is the median, and apart the minimum, over rounds of the mean of `reps` calls; ratio =
torch time / JAX time. The load average is printed before and after: on this shared machine other
jobs slow torch's OpenMP threads far more than XLA, so compare ratios only when the load is low.

Goal: JAX >= 1.0x torch at batch 1 and >= 1.2x at batch 8, for both networks.

Result (load average 1.0-1.4, defaults, with 1x1 convs as matmuls in `resnet.py`), median / min
ms per call: hand torch 137 / 132 (batch 1), 798 / 751 (batch 8), JAX 120 / 119, 702 / 664
(1.14x / 1.14x median); body torch 143 / 123, 821 / 737, JAX 135 / 118, 695 / 687 (1.06x / 1.18x).
Batch 1 met; batch 8 just short of 1.2x.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from _timing import Worker, add_jax_args, print_tables, serve, start_jax, time_calls

REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
BATCHES = (1, 8)
SIZE = 224
GOALS = {1: 1.0, 8: 1.2}
NETS = ("hand", "body")


# --- torch side (the worker imports only numpy and torch) -----------------------------------------


def _mean_pose() -> np.ndarray:
    return (0.3 * np.random.default_rng(1).standard_normal(48)).astype(np.float32)


def _hand_mean_params(mean_pose: np.ndarray) -> np.ndarray:
    """Same as `fmocap_jax.regressors.frankmocap.hand_mean_params` (checked in main), without importing JAX."""
    return np.concatenate([[5.0, 0, 0, 0, 0, 0], mean_pose[3:48], np.zeros(10)]).astype(np.float32)


def _body_init() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    return {k: (0.1 * rng.standard_normal(n)).astype(np.float32)
            for k, n in (("pose", 144), ("shape", 10), ("cam", 3))}


def _torch_models():
    import torch

    sys.path.insert(0, os.path.join(REPO, "tests"))
    from torch_reference import HMR, HandNet, randomise

    torch.set_num_threads(2)
    hand = randomise(HandNet(torch.from_numpy(_hand_mean_params(_mean_pose()))), seed=1, linear_scale=0.01)
    init = {k: torch.from_numpy(v) for k, v in _body_init().items()}
    body = randomise(HMR(init["pose"], init["shape"], init["cam"]), seed=3, linear_scale=0.01)
    return {"hand": hand, "body": body}


def _images(n: int) -> np.ndarray:
    return np.random.default_rng(n).standard_normal((n, SIZE, SIZE, 3)).astype(np.float32)


def _nchw(images: np.ndarray):
    import torch

    return torch.from_numpy(images.transpose(0, 3, 1, 2).copy())


def torch_worker() -> None:
    import torch

    models = _torch_models()
    inputs = {b: _nchw(_images(b)) for b in BATCHES}

    def call(net, b):
        with torch.inference_mode():
            models[net](inputs[b])

    serve({f"{net}-{b}": (lambda net=net, b=b: call(net, b)) for net in NETS for b in BATCHES},
          {"torch": torch.__version__, "threads": torch.get_num_threads()})


# --- JAX side ---------------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--reps", type=int, default=2)
    add_jax_args(ap)
    args = ap.parse_args()
    if args.torch_worker is not None:
        torch_worker()
        return

    import torch

    models = _torch_models()
    sds = {}
    refs = {}
    with torch.inference_mode():
        for net, m in models.items():
            sds[net] = {k: v.detach().cpu().numpy().copy() for k, v in m.state_dict().items()}
            refs[net] = m(_nchw(_images(1)))
    del models

    worker = Worker(__file__)
    jax = start_jax(args.xla_flags, args.sync_dispatch)
    import jax.numpy as jnp

    sys.path.insert(0, REPO)
    from fmocap_jax.regressors.frankmocap import (
        body_regressor,
        body_regressor_from_state_dict,
        hand_mean_params,
        hand_regressor,
        hand_regressor_from_state_dict,
    )

    np.testing.assert_array_equal(hand_mean_params(_mean_pose()), _hand_mean_params(_mean_pose()))
    nets = {"hand": hand_regressor_from_state_dict(sds["hand"], _mean_pose()),
            "body": body_regressor_from_state_dict(sds["body"])}
    fns = {"hand": hand_regressor, "body": body_regressor}
    inputs = {b: jnp.asarray(_images(b)) for b in BATCHES}

    print(f"jax {jax.__version__}, torch {worker.info['torch']} ({worker.info['threads']} threads), "
          f"{os.cpu_count()} CPUs, {SIZE}x{SIZE}, rounds={args.rounds} reps={args.reps}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, "
          f"{'sync' if args.sync_dispatch else 'async'} dispatch, "
          f"load average before: {os.getloadavg()[0]:.2f}")
    mean = np.asarray(hand_mean_params(_mean_pose()))
    for net in NETS:
        compile_s = {}
        for b in BATCHES:
            t = time.perf_counter()
            out = jax.block_until_ready(fns[net](nets[net], inputs[b]))
            compile_s[b] = time.perf_counter() - t
            if b == 1:
                if net == "hand":
                    ref = refs[net].numpy()
                    err = np.abs(np.asarray(out) - ref).max() / np.abs(ref - mean).max()
                else:
                    err = max(np.abs(np.asarray(o) - r.numpy()).max() / np.abs(r.numpy()).max()
                              for o, r in zip(out, refs[net], strict=True))
        print(f"  {net}: compile+first call " + ", ".join(f"batch {b} {s:.2f} s" for b, s in compile_s.items())
              + f"; max rel err vs torch {err:.1e}")

    results: dict[tuple[str, int], list[float]] = {}
    for _ in range(args.rounds):
        for net in NETS:
            for b in BATCHES:
                results.setdefault((f"{net} torch", b), []).append(worker.time(f"{net}-{b}", args.reps))
                call = lambda: jax.block_until_ready(fns[net](nets[net], inputs[b]))  # noqa: E731
                call()
                results.setdefault((f"{net} jax", b), []).append(time_calls(call, args.reps))
    worker.close()
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print_tables(results, BATCHES, baseline=lambda name: name.split()[0] + " torch")

    import statistics

    print("\ngoals (median ratio): " + ", ".join(
        f"{net} batch {b}: "
        f"{statistics.median(results[(f'{net} torch', b)]) / statistics.median(results[(f'{net} jax', b)]):.2f}x"
        f" (goal {GOALS[b]}x)" for net in NETS for b in BATCHES))


if __name__ == "__main__":
    main()
