"""Bodies per second: fmocap_jax's SMPL-X forward and joints-only path vs `smplx` on torch CPU.

Command:   .venv/bin/python experiments/bench_body_model.py   (or `make bench`)
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 1-2 minutes (building the full-size file, compiling, then timing).

Both sides load the same random-valued file of the full official shapes (10475 vertices, 400 shape
directions, 486 pose directions, 1-4 skinning joints per vertex like the official files) and get the
same random parameters. smplx runs `SMPLX.forward` (use_pca=False) under `torch.no_grad()`;
fmocap_jax runs `jax.jit(jax.vmap(smplx_forward | smplx_joints, in_axes=(None, 0)))`. Compile time
is reported apart from run time.

smplx runs in a worker process of its own that holds nothing but torch and smplx: in a process that
has also built large numpy/JAX arrays, torch's CPU forward was seen to run up to ten times slower,
which would flatter us. The two processes take turns, round by round (each waits while the other
runs), so that background load on this shared machine hits both alike; each figure is the median
over rounds.

Goals: full forward >= 1.5x smplx at batch 1 and >= 2.5x at batch 64; joints-only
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

import numpy as np

from _timing import Worker, serve, start_jax, time_calls

REPO = Path(__file__).resolve().parents[1]
BATCHES = (1, 64)
GOALS = {("full", 1): 1.5, ("full", 64): 2.5, ("joints", 1): 20.0, ("joints", 64): 50.0}
FIELDS = {"global_orient": (3,), "body_pose": (21, 3), "jaw_pose": (3,), "leye_pose": (3,), "reye_pose": (3,),
          "left_hand_pose": (15, 3), "right_hand_pose": (15, 3), "betas": (10,), "expression": (10,)}


def random_params(batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """The same random parameters in both processes, as {SmplxParams field: (batch, ...) float32}."""
    rng = np.random.default_rng(seed + batch)
    return {name: rng.normal(0.0, 1.0 if name in ("betas", "expression") else 0.4, (batch, *shape)).astype(np.float32)
            for name, shape in FIELDS.items()}


def calls_for(batch: int) -> int:
    return 40 if batch == 1 else 4


def smplx_worker(model_path: str) -> None:
    """The smplx side (see `_timing.serve`): key = batch size."""
    import smplx
    import torch

    torch.set_num_threads(2)
    model = smplx.SMPLX(model_path=model_path, ext="npz", use_pca=False, num_betas=10, num_expression_coeffs=10)
    inputs = {b: {k: torch.from_numpy(v.reshape(b, -1)) for k, v in random_params(b).items()} for b in BATCHES}

    def run(batch: int) -> None:
        with torch.no_grad():
            model(**inputs[batch])

    serve({str(b): (lambda b=b: run(b)) for b in BATCHES},
          {"torch": torch.__version__, "threads": torch.get_num_threads(),
           "smplx": getattr(smplx, "__version__", "0.1.28")})


def start_jax_on(cores: int | None, async_dispatch: bool):
    """Import JAX for this benchmark; both settings only take effect before JAX starts.

    Synchronous dispatch runs each computation on the calling thread: on this 2-core machine the
    hand-over to JAX's worker thread costs ~100-150 us per call, which dominates batch-1 calls (README,
    "Speed", recommends it for CPU use). `cores` pins this process; XLA sizes its thread pool from it.
    """
    if cores:
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[:cores]))
    return start_jax(sync_dispatch=not async_dispatch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--async-dispatch", action="store_true",
                        help="keep JAX's asynchronous CPU dispatch (the default outside this script)")
    parser.add_argument("--jax-cores", type=int, default=None,
                        help="pin the JAX process to this many cores (smplx keeps all); XLA sizes its "
                             "thread pool from the affinity, so this must happen before JAX starts")
    parser.add_argument("--torch-worker", nargs=1, metavar="MODEL_PATH", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.torch_worker:
        smplx_worker(args.torch_worker[0])
        return

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "random_full_smplx.npz"
        subprocess.run([sys.executable, "-c", "import sys; from tests.helpers import write_random_smplx; "
                        "write_random_smplx(sys.argv[1], seed=0)", str(path)], cwd=REPO, check=True)
        worker = Worker(__file__, str(path))
        versions = worker.info
        jax = start_jax_on(args.jax_cores, args.async_dispatch)
        import jax.numpy as jnp

        from fmocap_jax import SmplxParams, load_smplx, smplx_forward, smplx_joints

        model = load_smplx(path)

    print(f"jax {jax.__version__} ({jax.devices()[0].platform}), torch {versions['torch']} "
          f"({versions['threads']} threads), smplx {versions['smplx']}, {os.cpu_count()} CPUs, "
          f"{args.rounds} rounds, {'asynchronous' if args.async_dispatch else 'synchronous'} CPU dispatch, "
          f"JAX on {len(os.sched_getaffinity(0))} core(s)")
    rows = []
    for batch in BATCHES:
        params = SmplxParams(**{k: jnp.asarray(v) for k, v in random_params(batch).items()})
        fns, compile_s = {}, {}
        for name, fn in (("full", smplx_forward), ("joints", smplx_joints)):
            batched = jax.jit(jax.vmap(fn, in_axes=(None, 0)))
            start = time.perf_counter()
            jax.block_until_ready(batched(model, params))
            compile_s[name] = time.perf_counter() - start
            fns[name] = lambda b=batched: jax.block_until_ready(b(model, params))
        times = {"smplx": [], "full": [], "joints": []}
        for _ in range(args.rounds):
            times["smplx"].append(worker.time(str(batch), calls_for(batch)))
            for name, repeat in (("full", 1), ("joints", 10)):
                time.sleep(0.05)
                times[name].append(time_calls(fns[name], calls_for(batch) * repeat))
        med = {k: statistics.median(v) for k, v in times.items()}
        for name in ("full", "joints"):
            rows.append((name, batch, batch / med["smplx"], batch / med[name], med["smplx"] / med[name],
                         GOALS[(name, batch)], compile_s[name]))
    worker.close()

    print(f"\n{'path':<8}{'batch':>6}{'smplx bodies/s':>16}{'ours bodies/s':>15}{'ratio':>8}"
          f"{'goal':>7}{'compile s':>11}")
    for name, batch, ref, ours, ratio, goal, comp in rows:
        mark = "ok" if ratio >= goal else "BELOW GOAL"
        print(f"{name:<8}{batch:>6}{ref:>16.0f}{ours:>15.0f}{ratio:>7.1f}x{goal:>6.1f}x{comp:>11.2f}  {mark}")


if __name__ == "__main__":
    main()
