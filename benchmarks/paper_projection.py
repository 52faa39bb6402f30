"""Project a paper-scale run from throughputs measured here on a small run (docs/paper-scale.md).

    nice python benchmarks/paper_projection.py           # ~3-5 min on 2 cores
    nice python benchmarks/paper_projection.py --json out.json

Measured (each phase in a fresh child process, which reports its own peak RSS ``VmHWM``):

* ``train``: ViT-S/14 at 224 px (d 384, depth 12, 6 heads, random weights) + head, AdamW
  steps of 4 crops (forward, Huber loss, backward, step), s per crop; and the activation
  bytes autograd saves per crop, in float32 and under bf16 autocast (the CUDA setting),
  counted with ``saved_tensors_hooks`` (device-independent: what backward keeps);
* ``forward``: inference of batches of 8 crops, s per crop (embeddings, codes, ablation,
  ooms each forward the test crops);
* ``mp``: matching pursuit at K 512, k 8 (numpy + numba), tokens/s;
* ``ksvd``: K-SVD (batch 8192, record_after) on 32,768 tokens, s per token-epoch.

Projected (paper scale, ``configs/lardv2_dinov2s.yaml``): 66,000 training crops x 30
epochs, 47,472 test crops (256 tokens per crop, 255 non-cue tokens coded), the pool of
237,360 tokens, K 512, d 384, 5 seeds. Sizes are computed from the artifact formats.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

VITS = {"img_size": 224, "patch_size": 14, "embed_dim": 384, "depth": 12, "num_heads": 6}
TRAIN_CROPS, EPOCHS, TEST_CROPS, TOKENS, SEEDS = 66_000, 30, 47_472, 256, 5
POOL, K, D, NNZ, BATCH, EVAL_BATCH = 237_360, 512, 384, 8, 64, 256
CODED = TEST_CROPS * (TOKENS - 1)  # non-cue tokens of the test split


def peak_rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _model():
    import torch

    from evidence.model import build_model

    return build_model({"backbone": VITS, "n_keypoints": 4, "pretrained": None},
                       generator=torch.Generator().manual_seed(0))


def saved_bytes(model, x, autocast: bool) -> int:
    """Bytes of the distinct tensors autograd saves for backward in one forward of ``x``."""
    import torch

    seen: dict[int, int] = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            out = model(x)
    del out
    params = {p.untyped_storage().data_ptr() for p in model.parameters()}
    return sum(b for p, b in seen.items() if p not in params)


def phase_train(steps: int = 3, batch: int = 4) -> dict:
    import torch

    from evidence.training.losses import masked_huber_loss

    model = _model().train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(batch, 3, 224, 224, generator=g)
    kp, vis = torch.rand(batch, 4, 2, generator=g), torch.ones(batch, 4, dtype=torch.bool)
    times = []
    for s in range(steps + 1):  # the first step is a warm-up
        t = time.perf_counter()
        loss = masked_huber_loss(model(x)["keypoints"], kp, vis, 8 / 224)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if s:
            times.append(time.perf_counter() - t)
    xs = x[:2]
    act32 = saved_bytes(model, xs, False) / 2
    act16 = saved_bytes(model, xs, True) / 2
    n_par = sum(p.numel() for p in model.parameters())
    return {"s_per_crop": float(np.median(times)) / batch, "act_bytes_fp32": act32, "act_bytes_bf16": act16,
            "n_params": n_par, "peak_rss_mb": peak_rss_mb(), "batch": batch}


def phase_forward(batches: int = 3, batch: int = 8) -> dict:
    import torch

    model = _model().eval()
    x = torch.randn(batch, 3, 224, 224, generator=torch.Generator().manual_seed(2))
    times = []
    with torch.inference_mode():
        for b in range(batches + 1):
            t = time.perf_counter()
            model(x)
            if b:
                times.append(time.perf_counter() - t)
    return {"s_per_crop": float(np.median(times)) / batch, "peak_rss_mb": peak_rss_mb(), "batch": batch}


def phase_mp(n: int = 65_536) -> dict:
    from evidence.sparse import matching_pursuit, planted_problem

    P = planted_problem(n, D, K, NNZ, noise_std=0.01, seed=1)
    matching_pursuit(P.Z[:4096], P.D, NNZ)
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        matching_pursuit(P.Z, P.D, NNZ)
        best = min(best, time.perf_counter() - t)
    return {"tokens_per_s": n / best, "peak_rss_mb": peak_rss_mb(), "n": n}


def phase_ksvd(n: int = 32_768, epochs: int = 2) -> dict:
    from evidence.sparse import KSVD, planted_problem

    P = planted_problem(n, D, K, NNZ, noise_std=0.01, seed=2)
    m = KSVD(n_atoms=K, nnz=NNZ, batch_size=8192, epochs=epochs, seed=0, record_after=True).fit(P.Z)
    return {"s_per_token_epoch": m.fit_seconds_ / (n * epochs), "peak_rss_mb": peak_rss_mb(), "n": n}


PHASES = {"train": phase_train, "forward": phase_forward, "mp": phase_mp, "ksvd": phase_ksvd}


def measure() -> dict:
    out = {}
    for name in PHASES:
        t = time.perf_counter()
        r = subprocess.run([sys.executable, __file__, "--phase", name], check=True, capture_output=True, text=True)
        out[name] = json.loads(r.stdout.strip().splitlines()[-1])
        out[name]["load"] = os.getloadavg()[0]
        print(f"  [{name}: {time.perf_counter() - t:.0f} s wall, load {os.getloadavg()[0]:.1f}] {out[name]}",
              flush=True)
    return out


def sizes() -> dict:
    """Bytes of the paper-scale artifacts, from their formats (evidence/artifacts)."""
    codes = CODED * (NNZ * (2 + 2) + 4 + 2)  # uint16 idx + float16 val per entry, int32 image, int16 patch
    atom_stats = K * 4 * (8 + 8) + K * 4 * (4 + 4 + 2)  # 4 domains: counts, abs_sums; n_viz 4 top val/image/patch
    return {"pool": POOL * D * 4 + POOL * (1 + 8 + 8 + 8), "dictionary": D * K * 4, "codes": codes,
            "atom_stats": atom_stats}


def project(m: dict) -> dict:
    tr, fw, mp, ks = m["train"], m["forward"], m["mp"], m["ksvd"]
    fwd = fw["s_per_crop"]
    stages = {  # seconds of one seed on this CPU
        "training": TRAIN_CROPS * EPOCHS * tr["s_per_crop"] + (TRAIN_CROPS + TEST_CROPS) * fwd,
        "embeddings": TEST_CROPS * fwd,
        "ksvd": POOL * 3 * ks["s_per_token_epoch"],
        "codes": TEST_CROPS * fwd + CODED / mp["tokens_per_s"],
        "ablation": TEST_CROPS * fwd + CODED / mp["tokens_per_s"],
        "ooms (forwards only)": 2 * TEST_CROPS * fwd,
    }
    p_bytes = tr["n_params"] * 4
    mem = {  # bytes at paper scale
        "training (GPU, bf16, batch 64)": BATCH * tr["act_bytes_bf16"] + 4 * p_bytes,
        "training (CPU, fp32, batch 64)": BATCH * tr["act_bytes_fp32"] + 4 * p_bytes,
        "ksvd": sizes()["pool"] + 3 * 8192 * K * 4,
        "codes": sizes()["codes"] + EVAL_BATCH * TOKENS * D * 4 * 2,
    }
    return {"cpu_seconds_per_seed": stages, "cpu_seconds_5_seeds": {k: 5 * v for k, v in stages.items()},
            "memory_bytes": mem, "sizes_bytes": sizes()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phase", choices=sorted(PHASES), help=argparse.SUPPRESS)
    ap.add_argument("--json", help="write the measured and projected figures here")
    a = ap.parse_args()
    if a.phase:
        print(json.dumps(PHASES[a.phase]()))
        return
    import torch

    print(f"paper projection on {len(os.sched_getaffinity(0))} cores, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), CUDA {'yes' if torch.cuda.is_available() else 'no'}; "
          f"GPU figures: not measured here", flush=True)
    m = measure()
    p = project(m)
    day = 86_400
    print("\nprojected CPU time per stage (one seed / 5 seeds):")
    for k, v in p["cpu_seconds_per_seed"].items():
        print(f"  {k:24s} {v / 3600:10.2f} h  {5 * v / day:8.2f} d")
    print("projected peak memory:")
    for k, v in p["memory_bytes"].items():
        print(f"  {k:34s} {v / 2**30:6.2f} GiB")
    print("artifact sizes (from the formats):")
    for k, v in p["sizes_bytes"].items():
        print(f"  {k:12s} {v / 2**20:10.2f} MiB")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"measured": m, "projected": p}, f, indent=1)


if __name__ == "__main__":
    main()
