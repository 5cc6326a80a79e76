"""Frames per second of the whole pipeline on CPU, by stage, with both ResNet-50 regressors running.

Command:   .venv/bin/python experiments/bench_pipeline.py [--frames 48] [--size 480 640]
               [--chunks 8 16] [--modes copy-paste optimize] [--rounds 1] [--net-rounds 3]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 4-5 minutes with the defaults (writing the clip, a warm-up run and `--rounds`
           timed runs per mode and chunk size, the network comparison, the GEMM rate).

Input: the demo's synthetic clip (`pipeline.demo_clip.write_demo_clip`: one person waving, rendered
at 480x640, mp4, OpenPose JSON keypoints with 2 px noise), run through `run_pipeline` with the
OpenPose detector, both networks (`init_body_regressor` / `init_hand_regressor`: random weights,
the same compute as trained ones; one body crop and two hand crops per frame, checked in the
records), no exports or rendering, synchronous dispatch (as `fmocap run`).

Method: per mode (copy-paste, optimize) and chunk size, one warm-up run compiles every program
(its frames/s after the first chunk, `RunReport.steady_frames_per_second`, is printed too), then
`--rounds` runs into fresh folders are timed, all chunks warm. Per stage (decode, detect, regress,
integrate, write) the table gives milliseconds per frame (`RunReport.seconds` / frames, the median
over rounds) and the frames/s of the per-frame stages together; "finalize" is the rest of the run's
wall time (tracking, `summary.json`), once per run, not in frames/s.

Reference (the regress stage): the torch CPU versions of the same networks (`HandNet`, `HMR` from
`tests/torch_reference.py`, random weights, `eval()`, `inference_mode`, 2 threads, in a worker
process of their own: `_timing.Worker`) doing the same network work per chunk as the pipeline: one
body batch of `chunk` crops and one hand batch of `2 * chunk` (the pipeline pads batches to
multiples of `modules.BATCH_QUANTUM` = 4: no padding here). Beside it the same two calls of our
jitted `body_regressor` / `hand_regressor`, taking turns with torch round by round (median over
`--net-rounds`); so the table shows torch's network frames/s, ours, and our whole regress stage
(crops and host transfers included); ratio = ours / torch.

Compute floor: the three ResNet-50 networks' FLOPs per frame (XLA's count of the lowered programs
at the pipeline's batch sizes, ~7.9 GFLOP each) over the best float32 GEMM rate measured here (a
2048^2 matmul: numpy, XLA and torch, median of 5): the most frames/s any float32 implementation of
these networks could reach on this CPU; and that floor combined with our other stages as measured.

Goal (the issue): >= 5 frames/s in copy-paste mode with both regressors (the paper: 9.5 frames/s
on a GPU).

Result (load average 1.2-2.1 during the run, 48 frames; ms per frame):
  (filled in from the run below)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import Worker, serve, start_jax, time_calls  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
STAGES = ("decode", "detect", "regress", "integrate", "write")
GEMM_N = 2048
GEMM_REPS = 5
BATCH_QUANTUM = 4
"""`fmocap_jax.pipeline.modules.BATCH_QUANTUM` (checked in main; the torch worker imports no JAX)."""
CROP = 224


def _batches(chunk: int) -> tuple[int, int]:
    """(body, hand) network batch sizes for a chunk of one-person frames, padded as the pipeline does."""
    pad = lambda n: -(-n // BATCH_QUANTUM) * BATCH_QUANTUM  # noqa: E731
    return pad(chunk), pad(2 * chunk)


def _crops(n: int) -> np.ndarray:
    return np.random.default_rng(n).standard_normal((n, CROP, CROP, 3)).astype(np.float32)


def _gemm_operands() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return (rng.standard_normal((GEMM_N, GEMM_N), np.float32), rng.standard_normal((GEMM_N, GEMM_N), np.float32))


def _median_time(fn, reps: int) -> float:
    fn()
    return statistics.median(time_calls(fn, 1) for _ in range(reps))


# --- torch side (the worker imports only numpy and torch) -----------------------------------------


def torch_worker(chunks: list[int]) -> None:
    """Serve `net-{chunk}` (one body batch and one hand batch) and `gemm` (one 2048^2 matmul)."""
    import torch

    sys.path.insert(0, str(REPO / "tests"))
    from torch_reference import HMR, HandNet

    torch.set_num_threads(2)
    torch.manual_seed(0)
    eye6 = torch.tensor([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]).repeat(24)
    body = HMR(eye6, torch.zeros(10), torch.tensor([0.9, 0.0, 0.0])).eval()
    hand = HandNet(torch.zeros(61)).eval()
    nchw = lambda a: torch.from_numpy(a.transpose(0, 3, 1, 2).copy())  # noqa: E731
    inputs = {c: tuple(nchw(_crops(n)) for n in _batches(c)) for c in chunks}
    a, b = (torch.from_numpy(x) for x in _gemm_operands())

    def net(c):
        with torch.inference_mode():
            body(inputs[c][0])
            hand(inputs[c][1])

    calls = {f"net-{c}": (lambda c=c: net(c)) for c in chunks}
    calls["gemm"] = lambda: torch.mm(a, b)
    serve(calls, {"torch": torch.__version__, "threads": torch.get_num_threads()})


# --- JAX side ---------------------------------------------------------------------------------------


def _records_crops(out: Path) -> tuple[float, float]:
    """(body crops, hand crops) per frame, from the run's `summary.json`."""
    frames = json.loads((out / "summary.json").read_text())["frames"]
    modules = [m for f in frames for p in f["people"] for m in p["modules"]]
    return (modules.count("body_regressor") / len(frames),
            sum(modules.count(f"{s}_hand_regressor") for s in ("left", "right")) / len(frames))


def _pipeline_runs(run_pipeline, RunOptions, regressors, model, clip, mode, chunk, rounds, work: Path) -> dict:
    """A warm-up run, then `rounds` timed runs; per-frame stage seconds (medians) and frames/s."""
    options = RunOptions(mode=mode, detector="openpose", keypoints=clip.keypoints_dir, chunk=chunk, progress=False)
    runs = []
    for r in range(rounds + 1):
        out = work / f"{mode}-{chunk}-{r}"
        start = time.perf_counter()
        report = run_pipeline(clip.video, out, options, regressors=regressors, model=model)
        wall = time.perf_counter() - start
        if r == 0:
            warm = {"first_run_fps": report.frames_per_second, "first_run_steady_fps": report.steady_frames_per_second,
                    "crops_per_frame": _records_crops(out)}
        else:
            runs.append((report, wall))
        shutil.rmtree(out)
    n = runs[0][0].num_frames
    per_frame = {s: statistics.median(rep.seconds[s] for rep, _ in runs) / n for s in STAGES}
    return {**warm, "frames": n, "seconds_per_frame": per_frame,
            "fps": statistics.median(rep.frames_per_second for rep, _ in runs),
            "finalize_s": statistics.median(wall - sum(rep.seconds.values()) for rep, wall in runs)}


def _network_comparison(jax, worker, nets, chunks, rounds) -> dict:
    """Per chunk: median seconds per chunk of torch's and our body + hand batches, taking turns."""
    from fmocap_jax.regressors import body_regressor, hand_regressor

    hand_net, body_net = nets
    inputs = {c: tuple(jax.numpy.asarray(_crops(n)) for n in _batches(c)) for c in chunks}

    def ours(c):
        jax.block_until_ready(body_regressor(body_net, inputs[c][0]))
        jax.block_until_ready(hand_regressor(hand_net, inputs[c][1]))

    times = {(who, c): [] for who in ("torch", "jax") for c in chunks}
    for c in chunks:
        ours(c)  # compiled by the pipeline runs already; a warm call
    for _ in range(rounds):
        for c in chunks:
            times[("torch", c)].append(worker.time(f"net-{c}", 1))
            times[("jax", c)].append(time_calls(lambda c=c: ours(c), 1))
    return {key: statistics.median(v) for key, v in times.items()}


def _gemm_rates(jax, worker) -> dict[str, float]:
    """GFLOP/s of one float32 2048^2 matmul: numpy, XLA, torch (median of `GEMM_REPS`)."""
    a, b = _gemm_operands()
    flops = 2.0 * GEMM_N**3
    xa, xb = jax.numpy.asarray(a), jax.numpy.asarray(b)
    dot = jax.jit(jax.numpy.matmul)
    return {"numpy": flops / _median_time(lambda: a @ b, GEMM_REPS) / 1e9,
            "xla": flops / _median_time(lambda: jax.block_until_ready(dot(xa, xb)), GEMM_REPS) / 1e9,
            "torch": flops / statistics.median(worker.time("gemm", 1) for _ in range(GEMM_REPS)) / 1e9}


def _network_flops(jax, nets, chunk) -> float:
    """XLA's FLOP count of the body and hand programs at a chunk's batch sizes, per frame."""
    from fmocap_jax.regressors import body_regressor, hand_regressor

    hand_net, body_net = nets
    nb, nh = _batches(chunk)
    crops = lambda n: jax.ShapeDtypeStruct((n, CROP, CROP, 3), np.float32)  # noqa: E731
    flops = sum(fn.lower(net, crops(n)).cost_analysis()["flops"]
                for fn, net, n in ((body_regressor, body_net, nb), (hand_regressor, hand_net, nh)))
    return flops / chunk


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    ap.add_argument("--chunks", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--modes", nargs="+", default=["copy-paste", "optimize"])
    ap.add_argument("--rounds", type=int, default=1, help="timed pipeline runs per mode and chunk")
    ap.add_argument("--net-rounds", type=int, default=3, help="rounds of the torch / JAX network comparison")
    ap.add_argument("--torch-worker", nargs="*", help="(internal) run as the torch worker")
    args = ap.parse_args()
    if args.torch_worker is not None:
        torch_worker([int(c) for c in args.torch_worker])
        return

    worker = Worker(__file__, *map(str, args.chunks))
    jax = start_jax(sync_dispatch=True)
    sys.path.insert(0, str(REPO))
    from fmocap_jax.body_model import load_smplx
    from fmocap_jax.pipeline import modules
    from fmocap_jax.pipeline.demo_clip import write_demo_clip
    from fmocap_jax.pipeline.run import RunOptions, run_pipeline
    from fmocap_jax.regressors import init_body_regressor, init_hand_regressor

    assert modules.BATCH_QUANTUM == BATCH_QUANTUM, modules.BATCH_QUANTUM
    load_before = os.getloadavg()[0]
    print(f"jax {jax.__version__}, torch {worker.info['torch']} ({worker.info['threads']} threads), "
          f"{os.cpu_count()} CPUs, {args.frames} frames {args.size[0]}x{args.size[1]}, chunks {args.chunks}, "
          f"rounds={args.rounds} net-rounds={args.net_rounds}, sync dispatch, load average before: {load_before:.2f}")
    model = load_smplx(None)
    t = time.perf_counter()
    nets = (init_hand_regressor(jax.random.PRNGKey(0)), init_body_regressor(jax.random.PRNGKey(1)))
    regressors = modules.NetworkRegressors(model, body=nets[1], hand=nets[0])
    print(f"  networks initialised in {time.perf_counter() - t:.1f} s")

    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        work = Path(tmp)
        t = time.perf_counter()
        clip = write_demo_clip(work / "clip", model, num_frames=args.frames, size=tuple(args.size))
        print(f"  demo clip written in {time.perf_counter() - t:.1f} s")
        results = {}
        for mode in args.modes:
            for chunk in args.chunks:
                t = time.perf_counter()
                results[(mode, chunk)] = _pipeline_runs(run_pipeline, RunOptions, regressors, model, clip, mode, chunk,
                                                        args.rounds, work)
                print(f"  {mode} chunk {chunk}: {time.perf_counter() - t:.1f} s "
                      f"(crops per frame, body / hands: {results[(mode, chunk)]['crops_per_frame']})")
    nets_t = _network_comparison(jax, worker, nets, args.chunks, args.net_rounds)
    gemm = _gemm_rates(jax, worker)
    flops_per_frame = _network_flops(jax, nets, args.chunks[0])
    worker.close()
    load_after = os.getloadavg()[0]
    print(f"load average after: {load_after:.2f}")

    print("\nsteady state, ms per frame (median of timed runs); fps = frames / per-frame stages")
    print(f"{'mode':11s} {'chunk':>5s} " + "".join(f"{s:>10s}" for s in STAGES)
          + f"{'fps':>8s} {'finalize s':>11s} {'warm-up steady fps':>19s}")
    for (mode, chunk), r in results.items():
        print(f"{mode:11s} {chunk:5d} " + "".join(f"{1e3 * r['seconds_per_frame'][s]:10.1f}" for s in STAGES)
              + f"{r['fps']:8.2f} {r['finalize_s']:11.2f} {r['first_run_steady_fps']:19.2f}")

    print("\nregress stage, frames/s (1 body + 2 hand crops per frame); ratio = ours / torch")
    print(f"{'chunk':>5s} {'torch nets':>11s} {'our nets':>9s} {'ratio':>6s} {'our stage':>10s} {'ratio':>6s}")
    regress = {}
    for chunk in args.chunks:
        torch_fps, jax_fps = chunk / nets_t[("torch", chunk)], chunk / nets_t[("jax", chunk)]
        stage = [r["seconds_per_frame"]["regress"] for (m, c), r in results.items() if c == chunk]
        stage_fps = 1.0 / statistics.median(stage) if stage else float("nan")
        regress[chunk] = {"torch_fps": torch_fps, "jax_net_fps": jax_fps, "jax_stage_fps": stage_fps}
        print(f"{chunk:5d} {torch_fps:11.2f} {jax_fps:9.2f} {jax_fps / torch_fps:5.2f}x {stage_fps:10.2f} "
              f"{stage_fps / torch_fps:5.2f}x")

    best = max(gemm.values())
    floor_fps = best * 1e9 / flops_per_frame
    print(f"\ncompute floor: {flops_per_frame / 1e9:.1f} GFLOP per frame (3 ResNet-50 networks, XLA's count) / "
          f"{best:.0f} GFLOP/s (float32 {GEMM_N}^2 GEMM: " + ", ".join(f"{k} {v:.0f}" for k, v in gemm.items())
          + f") = {floor_fps:.2f} frames/s for the networks alone")
    for (mode, chunk), r in results.items():
        others = sum(v for s, v in r["seconds_per_frame"].items() if s != "regress")
        print(f"  {mode} chunk {chunk}: with the other stages as measured ({1e3 * others:.0f} ms/frame): "
              f"{1.0 / (1.0 / floor_fps + others):.2f} frames/s at best; measured {r['fps']:.2f}")
    cp = [r["fps"] for (m, _), r in results.items() if m == "copy-paste"]
    if cp:
        print(f"goal: copy-paste >= 5 frames/s: best measured {max(cp):.2f}")

    print(json.dumps({
        "frames": args.frames, "size": list(args.size), "load_before": round(load_before, 2),
        "load_after": round(load_after, 2),
        "runs": [{"mode": m, "chunk": c, "fps": round(r["fps"], 3),
                  "ms_per_frame": {s: round(1e3 * v, 1) for s, v in r["seconds_per_frame"].items()},
                  "finalize_s": round(r["finalize_s"], 2), "warmup_steady_fps": round(r["first_run_steady_fps"], 3)}
                 for (m, c), r in results.items()],
        "regress": {str(c): {k: round(v, 3) for k, v in d.items()} for c, d in regress.items()},
        "gemm_gflops": {k: round(v, 1) for k, v in gemm.items()},
        "gflop_per_frame": round(flops_per_frame / 1e9, 2), "floor_fps": round(floor_fps, 2),
    }))


if __name__ == "__main__":
    main()
