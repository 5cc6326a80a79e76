"""Frames per second of the whole pipeline on CPU, by stage, with both ResNet-50 regressors running.

Command:   .venv/bin/python experiments/bench_pipeline.py [--frames 48] [--size 480 640]
               [--chunks 8 16] [--modes copy-paste optimize] [--rounds 1] [--net-rounds 3]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 3 minutes with the defaults on an idle machine, 4+ beside other jobs
           (initialising the networks, writing the clip, one pipeline run per mode and chunk
           size, the network comparison with the GEMM rates).

Input: the demo's synthetic clip (`pipeline.demo_clip.write_demo_clip`: one person waving, rendered
at 480x640, mp4, OpenPose JSON keypoints with 2 px noise), run through `run_pipeline` with the
OpenPose detector, both networks (`init_body_regressor` / `init_hand_regressor`: random weights,
the same compute as trained ones; one body crop and two hand crops per frame, checked in the
records), no exports or rendering, synchronous dispatch (as `fmocap run`).

Method: per mode (copy-paste, optimize) and chunk size, `--rounds` runs (the first compiles every
program). Steady state is what comes after each run's first chunk: per stage (decode, detect,
regress, integrate) the mean over those frames of the `timings_s` in `summary.json` (each frame
holds its chunk's per-frame share), write the run's `RunReport.seconds["write"]` / frames (nothing
compiles there); the median over runs. The table gives milliseconds per frame by stage and the
frames/s of their sum, beside `RunReport.steady_frames_per_second` (the same quantity, run.py's
own sums) and the first run's frames/s (compiling included); "finalize" is the rest of a run's
wall time (tracking, `summary.json`), once per run, not in frames/s.

Reference (the regress stage): the torch CPU versions of the same networks (`HandNet`, `HMR` from
`tests/torch_reference.py`, random weights, `eval()`, `inference_mode`, 2 threads, in a worker
process of their own: `_timing.Worker`) doing the same network work per chunk as the pipeline: one
body batch of `chunk` crops and one hand batch of `2 * chunk` (the pipeline pads batches to
multiples of `modules.BATCH_QUANTUM` = 4: no padding here). Beside it the same two calls of our
jitted `body_regressor` / `hand_regressor`, taking turns with torch round by round (median over
`--net-rounds`; every round's figure is printed too); so the table shows torch's network frames/s,
ours, and our whole regress stage (crops and host transfers included); ratio = ours / torch.

Compute floor: the three ResNet-50 networks' FLOPs per frame (XLA's count of the lowered programs
at the pipeline's batch sizes, ~7.9 GFLOP each) over the best float32 GEMM rate measured here (one
2048^2 matmul in numpy, XLA and torch in each round of the network comparison, the median over
rounds): the most frames/s any float32 implementation of these networks could reach on this CPU;
that floor combined with our other stages as measured; and each side's networks as a share of it.

Goal (the issue): >= 5 frames/s in copy-paste mode with both regressors (the paper: 9.5 frames/s
on a GPU).

Result (two runs with the defaults, load average 1.1-1.9, i.e. this benchmark's own processes;
ranges over the runs):
  steady frames/s: copy-paste 3.7-4.5 (chunk 8), 3.8-4.4 (chunk 16); optimize 3.6-3.9 (8),
    4.0-4.5 (16); the first run, compiling, 1.9-2.9.
  ms per frame (copy-paste, chunk 8): decode 0.9-1.0, detect 0.4-0.5, regress 214-260, integrate
    0.7-1.3 (optimize: 18-21), write 5-7: the networks are 93-97% of the time.
  regress, frames/s, same batches taking turns: chunk 8: torch 3.6, ours 4.1-4.3 (1.12-1.18x), our
    whole stage 4.1-4.3 (crops cost ~4 ms a frame); chunk 16: torch 2.8-3.1, ours 4.25-4.5
    (1.47-1.54x), our stage 4.4.
  floor: 23.8 GFLOP per frame / 232-246 GFLOP/s (numpy's or torch's 2048^2 GEMM; XLA's own is
    143-150) = 9.8-10.3 frames/s; our networks run at 97-107 GFLOP/s (41-44% of it), torch's at
    66-87 (28-37%). With the other stages as measured no implementation could pass ~9-10 frames/s.
  Chunk 8 vs 16: within the run-to-run noise for the pipeline (our networks ~4% faster at 16,
    torch's ~20% slower). Goal not met: 3.7-4.5 frames/s; 5 needs the networks at ~124 GFLOP/s,
    half the best float32 GEMM rate and ~85% of XLA's. Earlier runs beside other jobs (load 2.4-3.5)
    gave 1.8-3.2 frames/s, torch suffering most (1.1-2.6).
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


def _steady(out: Path, chunk: int, write_s: float) -> tuple[dict[str, float], tuple[float, float]]:
    """From a run's `summary.json`: seconds per frame by stage after the first chunk (each frame's
    `timings_s` holds its chunk's per-frame share; `write` is not in them: the run's mean, `write_s`),
    and the body and hand crops per frame."""
    frames = json.loads((out / "summary.json").read_text())["frames"]
    later = frames[chunk:]
    if not later:
        raise SystemExit(f"--frames must exceed the chunk size ({chunk}) to leave frames after the first chunk")
    per_frame = {s: statistics.fmean(f["timings_s"][s] for f in later) for s in STAGES if s != "write"}
    per_frame["write"] = write_s
    modules = [m for f in frames for p in f["people"] for m in p["modules"]]
    hands = sum(modules.count(f"{side}_hand_regressor") for side in ("left", "right"))
    return per_frame, (modules.count("body_regressor") / len(frames), hands / len(frames))


def _pipeline_runs(run_pipeline, RunOptions, regressors, model, clip, mode, chunk, rounds, work: Path) -> dict:
    """`rounds` runs (the first compiles); per-frame stage seconds after each run's first chunk
    (medians over runs), frames/s of those, and the rest of each run's wall time."""
    options = RunOptions(mode=mode, detector="openpose", keypoints=clip.keypoints_dir, chunk=chunk, progress=False)
    runs = []
    for r in range(rounds):
        out = work / f"{mode}-{chunk}-{r}"
        start = time.perf_counter()
        report = run_pipeline(clip.video, out, options, regressors=regressors, model=model)
        wall = time.perf_counter() - start
        per_frame, crops = _steady(out, chunk, report.seconds["write"] / report.num_frames)
        runs.append({"per_frame": per_frame, "crops": crops, "report_steady_fps": report.steady_frames_per_second,
                     "first_run_fps": report.frames_per_second, "finalize_s": wall - sum(report.seconds.values())})
        shutil.rmtree(out)
    per_frame = {s: statistics.median(run["per_frame"][s] for run in runs) for s in STAGES}
    return {"seconds_per_frame": per_frame, "fps": 1.0 / sum(per_frame.values()), "crops_per_frame": runs[0]["crops"],
            "report_steady_fps": statistics.median(run["report_steady_fps"] for run in runs),
            "first_run_fps": runs[0]["first_run_fps"],
            "finalize_s": statistics.median(run["finalize_s"] for run in runs)}


def _comparison(jax, worker, nets, chunks, rounds) -> tuple[dict, dict]:
    """Taking turns, round by round: torch's and our body + hand batches for each chunk size, and one
    float32 GEMM in numpy, XLA and torch.

    Returns:
        `(seconds, gflops)`: per `(who, chunk)` the seconds per chunk of each round, and per library
        the GEMM GFLOP/s of each round.
    """
    from fmocap_jax.regressors.frankmocap import body_regressor, hand_regressor

    hand_net, body_net = nets
    inputs = {c: tuple(jax.numpy.asarray(_crops(n)) for n in _batches(c)) for c in chunks}
    a, b = _gemm_operands()
    xa, xb = jax.numpy.asarray(a), jax.numpy.asarray(b)
    dot = jax.jit(jax.numpy.matmul)
    gemm = {"numpy": lambda: a @ b, "xla": lambda: jax.block_until_ready(dot(xa, xb))}

    def ours(c):
        jax.block_until_ready(body_regressor(body_net, inputs[c][0]))
        jax.block_until_ready(hand_regressor(hand_net, inputs[c][1]))

    for fn in [*gemm.values(), *(lambda c=c: ours(c) for c in chunks)]:
        fn()  # warm (the networks were compiled by the pipeline runs)
    seconds = {(who, c): [] for who in ("torch", "jax") for c in chunks}
    gflops = {name: [] for name in (*gemm, "torch")}
    flops = 2.0 * GEMM_N**3 / 1e9
    for _ in range(rounds):
        for c in chunks:
            seconds[("torch", c)].append(worker.time(f"net-{c}", 1))
            seconds[("jax", c)].append(time_calls(lambda c=c: ours(c), 1))
        for name, fn in gemm.items():
            gflops[name].append(flops / time_calls(fn, 1))
        gflops["torch"].append(flops / worker.time("gemm", 1))
    return seconds, gflops


def _network_flops(jax, nets, chunk) -> float:
    """XLA's FLOP count of the body and hand programs at a chunk's batch sizes, per frame."""
    from fmocap_jax.regressors.frankmocap import body_regressor, hand_regressor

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
    ap.add_argument("--rounds", type=int, default=1, help="pipeline runs per mode and chunk (the first compiles)")
    ap.add_argument("--net-rounds", type=int, default=3, help="rounds of the torch / JAX network comparison")
    ap.add_argument("--torch-worker", nargs="*", help="(internal) run as the torch worker")
    args = ap.parse_args()
    if args.torch_worker is not None:
        torch_worker([int(c) for c in args.torch_worker])
        return

    worker = Worker(__file__, *map(str, args.chunks))
    jax = start_jax(sync_dispatch=True)
    sys.path.insert(0, str(REPO))
    from fmocap_jax.body.body_model import load_smplx
    from fmocap_jax.pipeline import modules
    from fmocap_jax.pipeline.demo_clip import write_demo_clip
    from fmocap_jax.pipeline.run import RunOptions, run_pipeline
    from fmocap_jax.regressors.frankmocap import init_body_regressor, init_hand_regressor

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
    seconds, gflops = _comparison(jax, worker, nets, args.chunks, args.net_rounds)
    nets_t = {key: statistics.median(v) for key, v in seconds.items()}
    gemm = {name: statistics.median(v) for name, v in gflops.items()}
    flops_per_frame = _network_flops(jax, nets, args.chunks[0])
    worker.close()
    load_after = os.getloadavg()[0]
    print(f"load average after: {load_after:.2f}")

    print("\nsteady state (after the first chunk), ms per frame; fps = 1 / their sum; run.py's own "
          "steady_frames_per_second and the first run's fps (compiling) beside them")
    print(f"{'mode':11s} {'chunk':>5s} " + "".join(f"{s:>10s}" for s in STAGES)
          + f"{'fps':>8s} {'report':>7s} {'first':>6s} {'finalize s':>11s}")
    for (mode, chunk), r in results.items():
        print(f"{mode:11s} {chunk:5d} " + "".join(f"{1e3 * r['seconds_per_frame'][s]:10.1f}" for s in STAGES)
              + f"{r['fps']:8.2f} {r['report_steady_fps']:7.2f} {r['first_run_fps']:6.2f} {r['finalize_s']:11.2f}")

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
    for (who, chunk), v in seconds.items():
        print(f"  rounds, {who} chunk {chunk}: " + " ".join(f"{chunk / t:.2f}" for t in v) + " frames/s")

    best = max(gemm.values())
    floor_fps = best * 1e9 / flops_per_frame
    print(f"\ncompute floor: {flops_per_frame / 1e9:.1f} GFLOP per frame (3 ResNet-50 networks, XLA's count) / "
          f"{best:.0f} GFLOP/s (float32 {GEMM_N}^2 GEMM, median of the rounds: "
          + ", ".join(f"{k} {v:.0f} ({' '.join(f'{x:.0f}' for x in gflops[k])})" for k, v in gemm.items())
          + f") = {floor_fps:.2f} frames/s for the networks alone")
    for chunk in args.chunks:
        for who in ("torch", "jax"):
            rate = flops_per_frame * chunk / nets_t[(who, chunk)] / 1e9
            print(f"  {who} networks, chunk {chunk}: {rate:.0f} GFLOP/s, {rate / best:.0%} of the GEMM rate")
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
                  "finalize_s": round(r["finalize_s"], 2), "report_steady_fps": round(r["report_steady_fps"], 3),
                  "first_run_fps": round(r["first_run_fps"], 3)}
                 for (m, c), r in results.items()],
        "regress": {str(c): {k: round(v, 3) for k, v in d.items()} for c, d in regress.items()},
        "gemm_gflops": {k: round(v, 1) for k, v in gemm.items()},
        "gflop_per_frame": round(flops_per_frame / 1e9, 2), "floor_fps": round(floor_fps, 2),
    }))


if __name__ == "__main__":
    main()
