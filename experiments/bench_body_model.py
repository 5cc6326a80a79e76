"""Bodies per second: fmocap_jax's SMPL-X forward and joints-only path vs `smplx` on torch CPU.

Command:   .venv/bin/python experiments/bench_body_model.py   (or `make bench`)
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 1-2 minutes (building the full-size file, compiling, then timing).

Both sides load the same random-valued file of the full official shapes (10475 vertices, 400 shape
directions, 486 pose directions, 1-4 skinning joints per vertex like the official files) and get the
same random parameters. smplx runs `SMPLX.forward` (use_pca=False) under `torch.no_grad()`;
fmocap_jax runs `jax.jit(jax.vmap(smplx_forward | smplx_joints, in_axes=(None, 0)))`. Compile time
is reported apart from run time. Each figure is the median of several timed rounds, the rounds
alternating between implementations so that background load hits both alike.

Goals (issue 2): full forward >= 1.5x smplx at batch 1 and >= 2.5x at batch 64; joints-only
>= 20x and >= 50x smplx's full forward.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import torch

import smplx

from fmocap_jax import SmplxParams, load_smplx, smplx_forward, smplx_joints

REPO = Path(__file__).resolve().parents[1]

GOALS = {("full", 1): 1.5, ("full", 64): 2.5, ("joints", 1): 20.0, ("joints", 64): 50.0}


def random_params(rng: np.random.Generator, batch: int) -> SmplxParams:
    r = lambda *shape, scale=0.4: rng.normal(0.0, scale, (batch, *shape)).astype(np.float32)  # noqa: E731
    return SmplxParams(r(3), r(21, 3), r(3), r(3), r(3), r(15, 3), r(15, 3), r(10, scale=1.0), r(10, scale=1.0))


def torch_kwargs(params: SmplxParams) -> dict[str, torch.Tensor]:
    batch = params.betas.shape[0]
    return {name: torch.tensor(np.asarray(value).reshape(batch, -1)) for name, value in params._asdict().items()}


def time_call(fn, rounds: int, calls: int) -> list[float]:
    """Seconds per call, one figure per round."""
    out = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            result = fn()
        jax.block_until_ready(result)
        out.append((time.perf_counter() - start) / calls)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(2)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "random_full_smplx.npz"
        # In a subprocess: numpy's BLAS threads, left spinning in this process by building the
        # file, would otherwise slow torch down tenfold.
        subprocess.run([sys.executable, "-c", "import sys; from tests.helpers import write_random_smplx; "
                        "write_random_smplx(sys.argv[1], seed=0)", str(path)], cwd=REPO, check=True)
        reference = smplx.SMPLX(model_path=str(path), ext="npz", use_pca=False, num_betas=10,
                                num_expression_coeffs=10)
        model = load_smplx(path)

    print(f"jax {jax.__version__} ({jax.devices()[0].platform}), torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), smplx {smplx.__version__ if hasattr(smplx, '__version__') else '0.1.28'}, "
          f"{os.cpu_count()} CPUs")
    rng = np.random.default_rng(0)
    rows = []
    for batch in (1, 64):
        params = random_params(rng, batch)
        jparams = jax.tree.map(jnp.asarray, params)
        kwargs = torch_kwargs(params)
        calls = 40 if batch == 1 else 4
        fns = {}
        compile_s = {}
        for name, fn in (("full", smplx_forward), ("joints", smplx_joints)):
            batched = jax.jit(jax.vmap(fn, in_axes=(None, 0)))
            start = time.perf_counter()
            jax.block_until_ready(batched(model, jparams))
            compile_s[name] = time.perf_counter() - start
            fns[name] = lambda b=batched: b(model, jparams)

        def run_smplx():
            with torch.no_grad():
                return reference(**kwargs).vertices

        run_smplx()
        times = {"smplx": [], "full": [], "joints": []}
        for _ in range(args.rounds):  # alternate, so that load from elsewhere hits all alike
            for name, fn, n in (("smplx", run_smplx, calls), ("full", fns["full"], calls),
                                ("joints", fns["joints"], calls * 10)):
                time.sleep(0.1)  # let the other library's worker threads go idle first
                times[name] += time_call(fn, 1, n)
        med = {k: statistics.median(v) for k, v in times.items()}
        for name in ("full", "joints"):
            ratio = med["smplx"] / med[name]
            rows.append((name, batch, batch / med["smplx"], batch / med[name], ratio,
                         GOALS[(name, batch)], compile_s[name]))

    print(f"\n{'path':<8}{'batch':>6}{'smplx bodies/s':>16}{'ours bodies/s':>15}{'ratio':>8}"
          f"{'goal':>7}{'compile s':>11}")
    for name, batch, ref, ours, ratio, goal, comp in rows:
        mark = "ok" if ratio >= goal else "BELOW GOAL"
        print(f"{name:<8}{batch:>6}{ref:>16.0f}{ours:>15.0f}{ratio:>7.1f}x{goal:>6.1f}x{comp:>11.2f}  {mark}")


if __name__ == "__main__":
    main()
