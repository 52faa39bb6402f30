"""Throughput of the ``codes`` stage's inner loop: ViT forward + streamed matching pursuit.

    python benchmarks/codes.py             # demo-size and DINOv2-S-size models, 3 batches each
    python benchmarks/codes.py --batches 5 --threads 2

For each model size, random weights and random crops (the timing does not depend on
the values), the loop the runner runs per batch: forward pass, drop the cue patch,
feed a :class:`StreamingEncoder` (per-domain counts, top-4, uint16/float16 codes kept,
the VE sums). Crop loading (PNG decode) is not included: the runner's figure
``tokens_per_s`` includes it. One warm-up batch is not timed.

Printed: tokens/s of forward, coding and both; the projection of the wall time (and of
the coding alone, what remains on the CPU when the forward runs on a GPU) and of the code storage to the paper's scale (47,472 test images x 255 non-cue tokens).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from evidence.model import build_model
from evidence.sparse import StreamingEncoder, random_dictionary

PAPER_IMAGES, PAPER_TOKENS_PER_IMAGE = 47_472, 255
SIZES = {
    # name: backbone, dictionary size K, sparsity k, images per batch
    "demo (64 px, patch 8, d=96, depth 4)":
        ({"img_size": 64, "patch_size": 8, "embed_dim": 96, "depth": 4, "num_heads": 3}, 192, 8, 64),
    "DINOv2-S size (224 px, patch 14, d=384, depth 12)":
        ({"img_size": 224, "patch_size": 14, "embed_dim": 384, "depth": 12, "num_heads": 6}, 512, 8, 32),
}


def bytes_per_token(k: int, value_bytes: int) -> int:
    """Stored bytes per coded token: k uint16 indices, k values, int32 image, int16 patch."""
    return k * (2 + value_bytes) + 4 + 2


def bench(name: str, backbone: dict, K: int, k: int, batch: int, n_batches: int, device: str) -> float:
    model = build_model({"backbone": backbone, "n_keypoints": 4, "pretrained": None},
                        generator=torch.Generator().manual_seed(0)).eval().to(device)
    side = backbone["img_size"]
    x = torch.randn(batch, 3, side, side, generator=torch.Generator().manual_seed(1)).to(device)
    D = random_dictionary(backbone["embed_dim"], K, seed=0)
    enc = StreamingEncoder(D, k, 4, top_k=4, store_codes=True, index_dtype="uint16", value_dtype="float16",
                           track_fit=True)
    t_fwd = t_code = 0.0
    n_tok = 0
    for b in range(n_batches + 1):
        t0 = time.perf_counter()
        with torch.inference_mode():
            patches = model(x).patches
        Z = patches[:, 1:].float().cpu().numpy()
        t1 = time.perf_counter()
        B, n, dim = Z.shape
        enc.update(Z.reshape(B * n, dim), domain=np.repeat(np.arange(B) % 4, n),
                   image=np.repeat(np.arange(B), n), patch=np.tile(np.arange(1, n + 1), B))
        t2 = time.perf_counter()
        if b:  # batch 0 warms up (allocations, thread pools)
            t_fwd += t1 - t0
            t_code += t2 - t1
            n_tok += B * n
    enc.finalize()
    total = t_fwd + t_code
    tps = n_tok / total
    print(f"\n{name}: K={K}, k={k}, {n_batches} batches x {batch} images x {n} non-cue tokens "
          f"= {n_tok} tokens, device {device}, {torch.get_num_threads()} torch threads")
    print(f"  forward  {t_fwd:7.2f} s  {n_tok / t_fwd:10.0f} tokens/s")
    print(f"  coding   {t_code:7.2f} s  {n_tok / t_code:10.0f} tokens/s")
    print(f"  both     {total:7.2f} s  {tps:10.0f} tokens/s  ({n_tok / n / total:.1f} images/s)")
    return tps, n_tok / t_code


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=3, help="timed batches per model size")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    a, b, c = os.getloadavg()
    print(f"load average {a:.1f}/{b:.1f}/{c:.1f}, {os.cpu_count()} CPUs")
    results = {name: bench(name, bb, K, k, batch, args.batches, args.device)
               for name, (bb, K, k, batch) in SIZES.items()}
    n = PAPER_IMAGES * PAPER_TOKENS_PER_IMAGE
    tps, code_tps = results[list(SIZES)[1]]
    print(f"\nprojection to the paper's scale: {PAPER_IMAGES:,} test images x {PAPER_TOKENS_PER_IMAGE} "
          f"= {n:,} tokens (DINOv2-S size, k=8)")
    print(f"  wall time at {tps:.0f} tokens/s: {n / tps / 3600:.2f} h (crop loading not included)")
    print(f"  coding alone at {code_tps:.0f} tokens/s: {n / code_tps / 60:.1f} min (the CPU share when the "
          f"forward runs on a GPU)")
    for label, vb in (("float16 values", 2), ("float32 values", 4)):
        size = n * bytes_per_token(8, vb)
        print(f"  codes.npz with {label}: {size / 2 ** 20:,.0f} MiB ({bytes_per_token(8, vb)} bytes/token)")


if __name__ == "__main__":
    main()
