"""Images per second: fmocap_jax's ResNet-50 trunk + global pool vs an equivalent torch CPU model.

Command:   .venv/bin/python experiments/bench_resnet.py [--rounds 3] [--reps 2]
               [--variants 'unfolded,xla-conv (old)'] [--xla-flags '--xla_cpu_use_onednn=true']
               [--sync-dispatch]
Hardware:  the project's 2-core x86-64 CPU machine (Xeon with AVX-512/AMX, no GPU); torch limited
           to 2 threads.
Runtime:   about 3-4 minutes with all 10 variants (estimated) (about 1 minute with two).

torch side: torchvision's resnet50 trunk re-created with the same module names (torchvision is not
installed), random weights and BN stats, `eval()` under `torch.inference_mode()`, NCHW, followed by
`AvgPool2d(7)`. It runs in a worker process of its own (`_timing.Worker`, holding nothing but
torch): torch's CPU speed was seen to suffer in processes that also run XLA. The two processes take
turns, round by round, so background load hits both alike; each figure is the median (and, apart,
the minimum) over rounds of the mean of `reps` calls. The load average is printed: on the shared
machine other jobs slow torch's OpenMP far more than XLA (torch batch 1 was seen anywhere from 70 ms
to 2.5 s per call under load ~3), so ratios are only meaningful when the load is low.

JAX variants, all `jax.jit(jax.vmap(resnet50_features, in_axes=(None, 0)))` on NHWC float32 input
with the same weights (converted with `resnet50_params_from_state_dict`):
  unfolded          the library as is: BN from running stats, 1x1 convs as matmuls (dot_general)
  folded            `fold_batch_norm` (conv + bias)
  folded-bf16       folded, params and image in bfloat16 (accuracy printed)
  xla-conv (old)    every conv through `lax.conv_general_dilated` (the library before the change)
  im2col all convs  also the 3x3s and the 7x7 stem as one matmul on a patch matrix
  nchw 3x3          the 3x3 stride-1 convs with NCHW/OIHW dimension numbers (transposes around)
  s2d stem+3x3/2    stride-2 convs (7x7 stem, 3x3/2s) as stride-1 ceil(k/2)^2 convs on a
                    space-to-depth input (kernel zero-padded to even size); `s2d stem`, `s2d 3x3/2`:
                    one kind only
  im2col stem       only the 7x7 stem as a patch-matrix matmul
`--xla-flags` appends to XLA_FLAGS and `--sync-dispatch` sets `jax_cpu_enable_async_dispatch=False`,
both before JAX starts (they have no effect later). Compile time is reported apart.

Results (2-core machine, load average 1.5-2.5 from other jobs, --rounds 3 --reps 2; median / min):
  default flags     torch 140 / 91 ms (batch 1), 704 / 575 ms (batch 8);
                    unfolded 125 / 115 ms, 677 / 613 ms; xla-conv (old) 173 / 125 ms, 931 / 902 ms.
  Writing the 1x1 convs as matmuls is the one thing that helped: 1.2-1.4x over XLA's conv path in
  every run (batch 8 ~900 -> ~650 ms), taking JAX from 0.6-0.8x torch to ~0.8-1.3x (noisy).
  No measurable effect (same numerics to the last bit, timings within noise):
  --xla_cpu_use_onednn=true, --xla_cpu_use_xnnpack=true,
  --xla_cpu_experimental_xnn_graph_fusion_mode=XNN_GRAPH_FUSION_MODE_GREEDY,
  --xla_cpu_experimental_onednn_custom_call=true, --sync-dispatch. Folding BN: no gain (XLA fuses
  the scale/shift into the conv/dot output). bf16: slower (no fast path used) and 5e-3 accurate.
  im2col for the 3x3s/stem: slower at batch 1, no better at batch 8, compiles 2-3x longer.
Layout / stride-2 experiments (same machine, load 1.0-1.6, --rounds 3-4 --reps 2; ms per call,
median / min, batch 1 and batch 8; all variants within 1e-6 of the default's output):
  run A (rounds 3): torch 121/100, 612/505; unfolded 109/96, 668/618; nchw 3x3 96/88, 677/641;
    s2d stem+3x3/2 136/116, 903/864; s2d stem 123/110, 770/747; s2d 3x3/2 146/110, 797/745;
    im2col stem 119/98, 679/674.
  run B (rounds 4): torch 116/105, 678/532; unfolded 101/99, 618/575; nchw 3x3 107/104, 670/604;
    s2d stem+3x3/2 128/123, 828/705; im2col stem 112/90, 650/578.
  * Under vmap the batch already is XLA's conv batch dimension (one `b01f_01io->b01f` convolution
    per layer, no loop) and each 1x1 matmul is one (B*h*w, C) @ (C, C') dot after optimisation
    (e.g. f32[6272,256] for layer1 at batch 8), so no einsum rewrite is needed.
  * NCHW/OIHW: XLA's layout assignment turns it back into the same NHWC convolution (the compiled
    HLO has the same 17 `b01f_01io->b01f` convs and no transposes); differences are noise.
  * space-to-depth: 8-35% slower (the zero-padded even kernel does 16/9 (3x3) and 64/49 (7x7) the
    FLOPs, and XLA's 2x2-kernel conv is not faster per FLOP). im2col stem: no gain.
  Per-conv micro-timings at batch 8 (3x3 via NHWC conv vs im2col vs a sum of 9 shifted matmuls)
  changed winner from one run to the next: no consistent per-shape choice either.
Winograd F(2x2, 3x3) for the 3x3 stride-1 convs (measured per layer, batch 8, load ~1, not kept):
  XLA's convolution already runs these at 85-120 GFLOP/s (a 4096^2 GEMM: 120 GFLOP/s here), so the
  2.25x fewer multiplies have little to win; written in jnp (tile transforms as strided slices and
  adds, 16 batched GEMMs) it was 1.7-6x *slower* (56x56x64: 15-21 ms -> 55 ms; 28x28x128: 13 -> 22;
  14x14x256: 15 -> 27; 7x7x512: 20 -> 87), with transforms as einsums slower still; same numbers to
  1e-6. The whole trunk runs at ~84 GFLOP/s at batch 8 (70% of that GEMM peak).
Goals (>= 1.0x at batch 1, >= 1.2x at batch 8): batch 1 met in the medians at moderate load, batch 8
at ~1.0-1.1x, i.e. NOT reliably met.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from _timing import Worker, add_jax_args, print_tables, serve, start_jax, time_calls

BATCHES = (1, 8)
SIZE = 224


# --- torch side (the worker imports only this part's dependencies) --------------------------------


REPO = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def _torch_model():
    """The tests' torchvision-named ResNet-50 trunk (random weights and BN statistics) + AvgPool2d(7)."""
    import torch

    sys.path.insert(0, os.path.join(REPO, "tests"))
    from torch_reference import ResNet50Trunk, randomise

    torch.manual_seed(0)
    trunk = randomise(ResNet50Trunk(), seed=0)

    class Pooled(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.trunk = trunk

        def forward(self, x):
            return torch.nn.functional.avg_pool2d(self.trunk(x), 7).flatten(1)

    return Pooled().eval()


def _images(n: int) -> np.ndarray:
    return np.random.default_rng(n).standard_normal((n, SIZE, SIZE, 3)).astype(np.float32)


def torch_worker() -> None:
    """The torch side (see `_timing.serve`): key = batch size."""
    import torch

    torch.set_num_threads(2)
    model = _torch_model()
    inputs = {b: torch.from_numpy(_images(b).transpose(0, 3, 1, 2).copy()) for b in BATCHES}

    def call(b):
        with torch.inference_mode():
            model(inputs[b])

    serve({str(b): (lambda b=b: call(b)) for b in BATCHES}, {"torch": torch.__version__})


# --- JAX side ---------------------------------------------------------------------------------------


def _im2col_conv(orig):
    """Every conv as one matmul on an (h*w, kh*kw*I) patch matrix (1x1 ones without the copy)."""
    import jax
    import jax.numpy as jnp

    def conv(x, w, stride, pad):
        kh, kw, c, o = w.shape
        if kh == 1 and kw == 1 and pad == 0:
            return orig(x, w, stride, pad)
        h, wd, _ = x.shape
        xp = jnp.pad(x, ((pad, pad), (pad, pad), (0, 0)))
        ho, wo = (h + 2 * pad - kh) // stride + 1, (wd + 2 * pad - kw) // stride + 1
        cols = [xp[i:i + stride * (ho - 1) + 1:stride, j:j + stride * (wo - 1) + 1:stride]
                for i in range(kh) for j in range(kw)]
        patches = jnp.concatenate(cols, axis=-1).reshape(ho * wo, kh * kw * c)
        y = jax.lax.dot_general(patches, w.reshape(kh * kw * c, o).astype(x.dtype),
                                (((1,), (0,)), ((), ())))
        return y.reshape(ho, wo, o)

    return conv


def _nchw_3x3_conv(orig):
    """3x3 stride-1 convs with NCHW/OIHW dimension numbers (transposed around the conv)."""
    import jax

    def conv(x, w, stride, pad):
        kh, kw, _, _ = w.shape
        if kh == 3 and kw == 3 and stride == 1:
            y = jax.lax.conv_general_dilated(
                x.transpose(2, 0, 1)[None], w.transpose(3, 2, 0, 1).astype(x.dtype),
                window_strides=(1, 1), padding=((pad, pad), (pad, pad)),
                dimension_numbers=("NCHW", "OIHW", "NCHW"))
            return y[0].transpose(1, 2, 0)
        return orig(x, w, stride, pad)

    return conv


def _s2d_conv(orig, stem=True, s2=True):
    """Stride-2 kxk convs (the 7x7 stem, the 3x3/2s) as stride-1 ceil(k/2)^2 convs on a
    space-to-depth (2x2 -> channels) input, the kernel zero-padded to even size."""
    import jax.numpy as jnp

    def conv(x, w, stride, pad):
        kh, kw, c, o = w.shape
        if stride == 2 and kh > 1 and ((kh == 7 and stem) or (kh == 3 and s2)):
            h, wd, _ = x.shape
            ho, wo = (h + 2 * pad - kh) // 2 + 1, (wd + 2 * pad - kw) // 2 + 1
            eh, ew = (h + 2 * pad) % 2, (wd + 2 * pad) % 2
            xp = jnp.pad(x, ((pad, pad + eh), (pad, pad + ew), (0, 0)))
            h2, w2 = xp.shape[0] // 2, xp.shape[1] // 2
            xs = xp.reshape(h2, 2, w2, 2, c).transpose(0, 2, 1, 3, 4).reshape(h2, w2, 4 * c)
            k2h, k2w = (kh + 1) // 2, (kw + 1) // 2
            wp = jnp.pad(w, ((0, 2 * k2h - kh), (0, 2 * k2w - kw), (0, 0), (0, 0)))
            ws = wp.reshape(k2h, 2, k2w, 2, c, o).transpose(0, 2, 1, 3, 4, 5)
            ws = ws.reshape(k2h, k2w, 4 * c, o)
            return orig(xs, ws, 1, 0)[:ho, :wo]
        return orig(x, w, stride, pad)

    return conv


def _im2col_stem_conv(orig):
    """Only the 7x7 stem as one matmul on a (112*112, 147) patch matrix."""
    im2col = _im2col_conv(orig)

    def conv(x, w, stride, pad):
        if w.shape[0] == 7:
            return im2col(x, w, stride, pad)
        return orig(x, w, stride, pad)

    return conv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--variants", default="",
                    help="comma-separated subset of the JAX variants to run (default: all)")
    add_jax_args(ap)
    args = ap.parse_args()
    if args.torch_worker is not None:
        torch_worker()
        return

    import torch

    torch.set_num_threads(2)
    model = _torch_model()
    sd = {k: v.detach().numpy().copy() for k, v in model.trunk.state_dict().items()}
    with torch.inference_mode():
        ref = model(torch.from_numpy(_images(1).transpose(0, 3, 1, 2).copy())).numpy()
    del model

    worker = Worker(__file__)
    jax = start_jax(args.xla_flags, args.sync_dispatch)
    import jax.numpy as jnp

    sys.path.insert(0, REPO)
    from fmocap_jax.regressors import resnet as R

    params, _ = R.resnet50_params_from_state_dict(sd)
    folded = R.fold_batch_norm(params)
    folded_bf16 = jax.tree.map(lambda a: a.astype(jnp.bfloat16), folded)
    default_conv = R._conv
    # name: (params, dtype, the `resnet._conv` in force while tracing)
    variants = {"unfolded": (params, jnp.float32, default_conv),
                "folded": (folded, jnp.float32, default_conv),
                "folded-bf16": (folded_bf16, jnp.bfloat16, default_conv),
                "xla-conv (old)": (params, jnp.float32, R._conv_xla),
                "im2col all convs": (params, jnp.float32, _im2col_conv(default_conv)),
                "nchw 3x3": (params, jnp.float32, _nchw_3x3_conv(default_conv)),
                "s2d stem+3x3/2": (params, jnp.float32, _s2d_conv(default_conv)),
                "s2d stem": (params, jnp.float32, _s2d_conv(default_conv, s2=False)),
                "s2d 3x3/2": (params, jnp.float32, _s2d_conv(default_conv, stem=False)),
                "im2col stem": (params, jnp.float32, _im2col_stem_conv(default_conv))}
    if args.variants:
        variants = {k: variants[k] for k in args.variants.split(",")}
    inputs = {b: jnp.asarray(_images(b)) for b in BATCHES}
    fns = {}

    print(f"jax {jax.__version__}, torch {worker.info['torch']} (2 threads), {os.cpu_count()} CPUs, "
          f"{SIZE}x{SIZE}, rounds={args.rounds} reps={args.reps}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, "
          f"{'sync' if args.sync_dispatch else 'async'} dispatch, "
          f"load average before: {os.getloadavg()[0]:.2f}")
    for name, (p, dt, conv) in variants.items():
        fn = jax.jit(jax.vmap(lambda p, x: R.resnet50_features(p, x), in_axes=(None, 0)))
        R._conv = conv
        try:
            t = time.perf_counter()
            out = np.asarray(fn(p, inputs[1].astype(dt)).astype(jnp.float32))
            first = time.perf_counter() - t
            t = time.perf_counter()
            for b in BATCHES[1:]:
                fn(p, inputs[b].astype(dt)).block_until_ready()
            first_b8 = time.perf_counter() - t
        finally:
            R._conv = default_conv
        err = np.abs(out - ref).max() / np.abs(ref).max()
        print(f"  {name:18s} compile+first call: batch 1 {first:5.2f} s, batch {BATCHES[-1]} "
              f"{first_b8:5.2f} s; max rel err vs torch {err:.1e}")
        fns[name] = fn

    results: dict[tuple[str, int], list[float]] = {}
    for _ in range(args.rounds):
        for b in BATCHES:
            results.setdefault(("torch", b), []).append(worker.time(str(b), args.reps))
            for name, (p, dt, _) in variants.items():
                x = inputs[b].astype(dt)
                fns[name](p, x).block_until_ready()
                t = time_calls(lambda: fns[name](p, x).block_until_ready(), args.reps)
                results.setdefault((name, b), []).append(t)
    worker.close()
    assert all(f._cache_size() == len(BATCHES) for f in fns.values()), "recompiled while timing"

    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print_tables(results, BATCHES)


if __name__ == "__main__":
    main()
