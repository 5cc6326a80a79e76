"""Images per second: fmocap_jax's ResNet-50 trunk + global pool vs an equivalent torch CPU model.

Command:   .venv/bin/python experiments/bench_resnet.py [--rounds 3] [--reps 3]
Hardware:  the project's 2-core x86-64 CPU machine (no GPU); torch limited to 2 threads.
Runtime:   about 2.5 minutes (compiling 6 variants, then timing 224x224 at batch 1 and 8).

torch side: torchvision's resnet50 trunk re-created with the same module names (torchvision is not
installed), random weights and BN stats, `eval()` under `torch.inference_mode()`, NCHW, followed by
`AvgPool2d(7)`. It runs in a worker process of its own (holding nothing but torch): torch's CPU
speed was seen to suffer in processes that also run XLA. The two processes take turns, round by
round, so background load hits both alike; each figure is the median (and, apart, the best) over
rounds of the mean of `reps` calls. The load average is printed: on the shared machine other jobs
slow torch's OpenMP far more than XLA (torch batch 1 was seen anywhere from 70 ms to 2.5 s per
call under load ~3), so ratios are only meaningful when the load before and after is low.

JAX variants, all `jax.jit(jax.vmap(resnet50_features, in_axes=(None, 0)))` on NHWC float32 input
with the same weights (converted with `resnet50_params_from_state_dict`):
  unfolded    BN applied from running stats (scale/shift after every conv)
  folded      `fold_batch_norm` (conv + bias)
  folded-bf16 folded, params and image in bfloat16 (accuracy printed; used only if it holds)
each with `jax_cpu_enable_async_dispatch` on (default) and off. Compile time is reported apart.

Result (2-core machine, load average ~2.8 from other jobs throughout, --rounds 4 --reps 2), best
round: torch 67 ms/img at batch 1, 563 ms per batch of 8; unfolded 103 ms (0.65x) and 725 ms
(0.78x); folded 110 / 778 ms (0.61x / 0.72x); bf16 slower still (137 / 904 ms) and only 5e-3
accurate. Medians under that load favour JAX 3-5x only because torch degrades badly under load.
What helped: nothing measurable yet. Folding BN gives no gain (XLA already fuses the per-channel
scale/shift into the conv's output fusion), the sync-dispatch flag is within noise, and bf16 has no
fast path on this CPU. Goals (>= 1.0x at batch 1, >= 1.2x at batch 8) are NOT met.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

BATCHES = (1, 8)
SIZE = 224


# --- torch side (the worker imports only this part's dependencies) --------------------------------


def _torch_model():
    import torch
    from torch import nn

    class Bottleneck(nn.Module):
        def __init__(self, inplanes, planes, stride=1, downsample=None):
            super().__init__()
            self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(planes * 4)
            self.relu = nn.ReLU(inplace=True)
            self.downsample = downsample

        def forward(self, x):
            idt = x if self.downsample is None else self.downsample(x)
            out = self.relu(self.bn1(self.conv1(x)))
            out = self.relu(self.bn2(self.conv2(out)))
            return self.relu(self.bn3(self.conv3(out)) + idt)

    class ResNet50(nn.Module):
        def __init__(self):
            super().__init__()
            self.inplanes = 64
            self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
            self.layer1 = self._make(64, 3)
            self.layer2 = self._make(128, 4, 2)
            self.layer3 = self._make(256, 6, 2)
            self.layer4 = self._make(512, 3, 2)
            self.avgpool = nn.AvgPool2d(7)

        def _make(self, planes, n, stride=1):
            down = None
            if stride != 1 or self.inplanes != planes * 4:
                down = nn.Sequential(
                    nn.Conv2d(self.inplanes, planes * 4, 1, stride=stride, bias=False),
                    nn.BatchNorm2d(planes * 4),
                )
            layers = [Bottleneck(self.inplanes, planes, stride, down)]
            self.inplanes = planes * 4
            layers += [Bottleneck(self.inplanes, planes) for _ in range(1, n)]
            return nn.Sequential(*layers)

        def forward(self, x):
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
            return self.avgpool(x).flatten(1)

    torch.manual_seed(0)
    m = ResNet50()
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.Conv2d):
                mod.weight.normal_(0.0, (2.0 / mod.weight[0].numel()) ** 0.5, generator=g)
            elif isinstance(mod, nn.BatchNorm2d):
                c = mod.num_features
                mod.weight.copy_(0.5 + torch.rand(c, generator=g))
                mod.bias.copy_(0.2 * torch.randn(c, generator=g))
                mod.running_mean.copy_(0.2 * torch.randn(c, generator=g))
                mod.running_var.copy_(0.5 + torch.rand(c, generator=g))
    return m.eval()


def _images(n: int) -> np.ndarray:
    return np.random.default_rng(n).standard_normal((n, SIZE, SIZE, 3)).astype(np.float32)


def torch_worker() -> None:
    """Line protocol on stdin/stdout: `<batch> <reps>` -> mean seconds per call (JSON)."""
    import torch

    torch.set_num_threads(2)
    model = _torch_model()
    inputs = {b: torch.from_numpy(_images(b).transpose(0, 3, 1, 2).copy()) for b in BATCHES}
    with torch.inference_mode():
        for b in BATCHES:  # warm-up
            model(inputs[b])
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            b, reps = map(int, line.split())
            t = time.perf_counter()
            for _ in range(reps):
                model(inputs[b])
            print(json.dumps({"t": (time.perf_counter() - t) / reps}), flush=True)


# --- JAX side ---------------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--torch-worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.torch_worker:
        torch_worker()
        return

    import torch

    torch.set_num_threads(2)
    model = _torch_model()
    sd = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
    with torch.inference_mode():
        ref = model(torch.from_numpy(_images(1).transpose(0, 3, 1, 2).copy())).numpy()
    del model

    worker = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--torch-worker"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    assert json.loads(worker.stdout.readline())["ready"]

    def torch_time(b: int) -> float:
        worker.stdin.write(f"{b} {args.reps}\n")
        worker.stdin.flush()
        return json.loads(worker.stdout.readline())["t"]

    import jax
    import jax.numpy as jnp

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    from fmocap_jax.resnet import fold_batch_norm, resnet50_features, resnet50_params_from_state_dict

    params, _ = resnet50_params_from_state_dict(sd)
    folded = fold_batch_norm(params)
    folded_bf16 = jax.tree.map(lambda a: a.astype(jnp.bfloat16), folded)
    variants = {"unfolded": (params, jnp.float32), "folded": (folded, jnp.float32),
                "folded-bf16": (folded_bf16, jnp.bfloat16)}
    fn = jax.jit(jax.vmap(resnet50_features, in_axes=(None, 0)))
    inputs = {b: jnp.asarray(_images(b)) for b in BATCHES}

    print(f"jax {jax.__version__}, torch {torch.__version__}, {os.cpu_count()} CPUs, "
          f"{SIZE}x{SIZE}, rounds={args.rounds} reps={args.reps}, "
          f"load average before: {os.getloadavg()[0]:.2f}")
    for name, (p, dt) in variants.items():
        t = time.perf_counter()
        out = np.asarray(fn(p, inputs[1].astype(dt)).astype(jnp.float32))
        err = np.abs(out - ref).max() / np.abs(ref).max()
        print(f"  {name:12s} compile+first (batch 1) {time.perf_counter() - t:6.2f} s, "
              f"max rel err vs torch {err:.1e}")
        for b in BATCHES[1:]:
            fn(p, inputs[b].astype(dt)).block_until_ready()
    n_compiled = fn._cache_size()
    print(f"  compilations: {n_compiled} (3 variants x {len(BATCHES)} batches)")

    results: dict[tuple[str, int], list[float]] = {}
    for _ in range(args.rounds):
        for b in BATCHES:
            results.setdefault(("torch", b), []).append(torch_time(b))
            for asyncd in (True, False):
                jax.config.update("jax_cpu_enable_async_dispatch", asyncd)
                for name, (p, dt) in variants.items():
                    x = inputs[b].astype(dt)
                    fn(p, x).block_until_ready()
                    t = time.perf_counter()
                    for _ in range(args.reps):
                        fn(p, x).block_until_ready()
                    key = (f"{name}{'' if asyncd else ' sync'}", b)
                    results.setdefault(key, []).append((time.perf_counter() - t) / args.reps)
    jax.config.update("jax_cpu_enable_async_dispatch", True)
    worker.stdin.close()
    worker.wait()
    assert fn._cache_size() == n_compiled, "recompiled while timing"

    print(f"load average after: {os.getloadavg()[0]:.2f}")
    names = list(dict.fromkeys(["torch"] + [n for n, _ in results if n != "torch"]))
    for label, stat in (("median over rounds", statistics.median), ("best round", min)):
        print(f"\n{label}:\n{'variant':20s}"
              + "".join(f"  batch {b}: ms/call  img/s  vs torch" for b in BATCHES))
        for name in names:
            row = f"{name:20s}"
            for b in BATCHES:
                t = stat(results[(name, b)])
                tt = stat(results[("torch", b)])
                row += f"  {1e3 * t:15.1f} {b / t:6.1f} {tt / t:8.2f}x"
            print(row)


if __name__ == "__main__":
    main()
