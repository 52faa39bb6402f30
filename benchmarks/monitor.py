"""Cost of the out-of-model-scope monitor per image, against the model's forward pass.

    python benchmarks/monitor.py            # the demo model (d = 96, 4 blocks, 64 px / patch 8, K = 192, k = 8)
    python benchmarks/monitor.py --paper    # also ViT-S/14 at 224 px (d = 384, 12 blocks, K = 512, k = 8)

The monitor reuses the forward pass the model runs anyway; its own cost is the pooled
summary of the patch tokens (alpha renormalised over the non-cue patches), matching
pursuit of that one vector per image and a dot product over the selected atoms
(``evidence.analysis.monitor_score``). Both are timed on the same batches of random
images with a random model and dictionary (cost does not depend on the weights), best
of ``--repeats`` runs, and reported per image and as a ratio monitor / forward.
Timings on a shared machine are noisy: the load average is printed with each figure.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from evidence.analysis.monitor_score import p_ims, support_from_codes
from evidence.analysis.pooling import pooled_summary
from evidence.model import build_model
from evidence.sparse import matching_pursuit, random_dictionary

SETUPS = {
    "demo": dict(img=64, patch=8, d=96, depth=4, heads=3, K=192),
    "paper": dict(img=224, patch=14, d=384, depth=12, heads=6, K=512),
}


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench(name: str, batch: int, repeats: int, k: int = 8, n_selected: int = 34) -> None:
    s = SETUPS[name]
    mc = {"backbone": {"img_size": s["img"], "patch_size": s["patch"], "embed_dim": s["d"], "depth": s["depth"],
                       "num_heads": s["heads"]}, "n_keypoints": 4, "pretrained": None}
    model = build_model(mc, generator=torch.Generator().manual_seed(0)).eval()
    D = random_dictionary(s["d"], s["K"], seed=0)
    rng = np.random.default_rng(0)
    atoms = np.sort(rng.choice(s["K"], n_selected, replace=False))
    beta = rng.uniform(0.5, 2.0, n_selected)
    x = torch.from_numpy(rng.normal(size=(batch, 3, s["img"], s["img"])).astype(np.float32))
    with torch.inference_mode():
        out = model(x)

    def forward():
        with torch.inference_mode():
            model(x)

    def monitor():
        with torch.inference_mode():
            summary = pooled_summary(out.patches, out.alpha).numpy()
        idx, val = matching_pursuit(summary, D, k)
        p_ims(support_from_codes(idx, val, s["K"]), atoms, beta, -2.0)

    monitor()  # the first call compiles the MP kernel (numba); not part of the per-image cost
    t_fwd, t_mon = best_of(forward, repeats) / batch, best_of(monitor, repeats) / batch
    load = "/".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"{name:5s} {s['img']} px, d={s['d']}, depth {s['depth']}, K={s['K']}, k={k}, {n_selected} atoms, "
          f"batch {batch}, {torch.get_num_threads()} threads: forward {t_fwd * 1e3:.3f} ms/image, monitor "
          f"{t_mon * 1e3:.4f} ms/image, ratio {t_mon / t_fwd:.4f} (load {load})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paper", action="store_true", help="also the paper-sized ViT-S/14 at 224 px")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    bench("demo", a.batch, a.repeats)
    if a.paper:
        bench("paper", min(a.batch, 16), max(1, a.repeats // 2))


if __name__ == "__main__":
    main()
