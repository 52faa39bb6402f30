"""The embeddings stage: dictionary pool = CLS + top-alpha non-cue patches of the real model."""

import numpy as np
import torch

from evidence.bundle.items import validate_item
from evidence.config import config_from_dict
from evidence.data.dataset import load_stage_dataset, stage_crop_dataset
from evidence.model import build_model, load_trained
from evidence.runners.base import StageContext
from evidence.runners.data import DataRunner
from evidence.runners.embeddings import EmbeddingsRunner
from evidence.assurance.trace import load_trace

PROV = {"seed": 0, "config_sha256": "0" * 64, "code_version": "t", "software": {}, "started": "", "finished": ""}


def _ctx(runner, cfg, out, upstream):
    out.mkdir(parents=True)
    return StageContext(runner=runner, config=cfg, seed=0, out_dir=out, work_dir=out.parent / "work",
                        upstream_dirs=upstream, input_hashes={}, provenance_base=dict(PROV), quiet=True)


def test_pool_matches_direct_forward(tmp_path):
    cfg = config_from_dict({
        "run": {"stages": ["data", "training", "embeddings"]},
        "data": {"source": "synth", "images_per_domain": 3, "synth_size": [96, 64], "crop_size": 42,
                 "patch": 14, "margin": 4, "samples_per_domain": 1},
        "embeddings": {"splits": ["test", "val"], "pool_patches": 3, "batch_size": 2},
    })
    data_dir = tmp_path / "data"
    DataRunner().run(_ctx("data", cfg, data_dir, {}))
    # a small random model stands in for the training stage's output
    mc = {"backbone": {"img_size": 42, "patch_size": 14, "embed_dim": 16, "depth": 1, "num_heads": 2},
          "n_keypoints": 4, "pretrained": None}
    model = build_model(mc, generator=torch.Generator().manual_seed(0))
    train_dir = tmp_path / "training"
    train_dir.mkdir()
    torch.save({"model": model.state_dict(), "model_config": mc, "epoch": 0, "metrics": {}},
               train_dir / "model.pt")

    ctx = _ctx("embeddings", cfg, tmp_path / "emb", {"data": data_dir, "training": train_dir})
    EmbeddingsRunner().run(ctx)
    pool = np.load(tmp_path / "emb" / "pool.npz", allow_pickle=False)
    ds = load_stage_dataset(data_dir)
    crops = {s: stage_crop_dataset(data_dir, s, dataset=ds) for s in ("test", "val")}
    n_img = len(crops["test"]) + len(crops["val"])
    assert pool["Z"].shape == (n_img * 4, 16) and pool["Z"].dtype == np.float32
    assert pool["is_cls"].sum() == n_img
    assert set(pool["patch"][~pool["is_cls"]]) <= set(range(1, 9))  # never the cue patch (0)

    # oracle: run the model on one crop directly and pick the patches by brute force
    m, _ = load_trained(train_dir / "model.pt")
    item = crops["val"][0]
    with torch.no_grad():
        out = m(item["image"][None])
    score = out.alpha[0].sum(-1).numpy()
    score[0] = -np.inf
    top = np.argsort(-score, kind="stable")[:3]
    img = list(pool["row_ids"]).index(item["row_id"])
    rows = np.flatnonzero(pool["image"] == img)
    np.testing.assert_allclose(pool["Z"][rows[0]], out.cls[0].numpy(), rtol=1e-5, atol=1e-6)
    assert list(pool["patch"][rows[1:]]) == list(top)
    np.testing.assert_allclose(pool["Z"][rows[1:]], out.patches[0, top].numpy(), rtol=1e-5, atol=1e-6)
    assert (pool["domain"][rows] == int(item["domain"])).all()
    assert list(pool["domains"]) == list(crops["val"].domains)

    [it] = ctx.items
    trace = load_trace()
    validate_item(it, objectives=trace.objectives, claims=trace.claims)
    assert it["metrics"]["n_tokens"]["value"] == n_img * 4
