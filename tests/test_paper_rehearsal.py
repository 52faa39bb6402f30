"""The paper-scale pipeline rehearsed end to end at its smallest size (configs/paper_rehearsal.yaml).

Generated data written in the LARDv2 format and read back through ``data.source: lard``, a
checkpoint in the official DINOv2 ViT-S/14 layout from ``evidence model init-dinov2`` read
through ``model.pretrained``, 224 px crops and 14 px patches (256 patch tokens, d = 384), then
every configured stage and a bundle that verifies. Only the sizes are shrunk (images, epochs,
bootstrap and planted-problem sizes); the path is the paper configs' path.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from evidence.cli import main
from evidence.config import load_config

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"

#: sizes that keep the run to seconds; everything that decides the path (source, layout, crop
#: and patch size, the stage list) stays as the config has it
SHRINK = {
    "data": {"samples_per_domain": 1},
    "training": {"batch_size": 8, "eval_batch_size": 16, "curve_eval_samples": 0, "eval_train_max": 4,
                 "num_workers": 0},
    "embeddings": {"batch_size": 16},
    "ksvd": {"n_atoms": 64},
    "codes": {"batch_size": 16, "coverage_rows": 4},
    "content_style": {"n_bootstrap": 20},
    "reliance": {"n_bootstrap": 20, "n_permutations": 99},
    "gallery": {"top_n": 1, "quantiles": []},
    "ablation": {"batch_size": 16, "n_causal_atoms": 2, "n_random_splits": 5, "n_bootstrap": 20},
    # two poses of four domains in the test split: too few groups for the monitor's split, so its rows
    # are split one by one here (the config keeps group_by: pose)
    "concepts": {"n_bootstrap": 20},
    "ooms": {"bootstrap": 50, "lambdas": [1, 10, 100], "batch_size": 16, "group_by": "row"},
    "qualification": {"repeats": 1, "ksvd_samples": 2000, "ksvd_heldout": 500, "cv_atoms": 256,
                      "reliance_images": 20, "ooms_samples": 500, "auroc_samples": 500},
}


def _rehearsal_config(tmp_path: Path, data: Path, checkpoint: Path) -> Path:
    raw = yaml.safe_load((CONFIGS / "paper_rehearsal.yaml").read_text())
    raw["data"]["path"] = str(data)
    raw["model"]["pretrained"] = str(checkpoint)
    raw["run"]["threads"] = 2
    for section, values in SHRINK.items():
        raw.setdefault(section, {}).update(values)
    path = tmp_path / "rehearsal.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def test_paper_configs_run_every_stage_of_the_demo():
    """The paper configs and the rehearsal run the demo's whole pipeline, in its order."""
    demo = load_config(CONFIGS / "demo.yaml").run.stages
    for name in ("lardv2_dinov2s", "lardv2_scratch", "paper_rehearsal"):
        cfg = load_config(CONFIGS / f"{name}.yaml")
        assert cfg.run.stages == demo, name
        assert (cfg.ksvd.n_atoms, cfg.ksvd.nnz, cfg.codes.n_viz) == (512, 8, 4), name
        assert cfg.codes.splits == ["test"] and cfg.codes.stats_split == "test", name
        assert cfg.ooms.lambda_ref is None and abs(cfg.ooms.lambda_ref_per_sample * 66_460.8 - 300) < 0.01, name
        assert (cfg.data.source, cfg.data.crop_size, cfg.data.patch) == ("lard", 224, 14), name


def test_rehearsal_runs_every_stage_and_the_bundle_verifies(tmp_path, capsys):
    data, checkpoint, out = tmp_path / "lardv2", tmp_path / "dinov2_vits14_random.pth", tmp_path / "run"
    assert main(["data", "synth", "--out", str(data), "--images-per-domain", "4", "--images-per-split", "train=1",
                 "--images-per-split", "test=2",
                 "--seed", "0", "--size", "384x384"]) == 0
    assert main(["model", "init-dinov2", "--arch", "vits14", "--out", str(checkpoint)]) == 0
    config = _rehearsal_config(tmp_path, data, checkpoint)
    stages = load_config(config).run.stages
    assert main(["run", str(config), "--out", str(out), "--no-pdf", "--quiet"]) == 0
    capsys.readouterr()

    for stage in stages:  # every stage ran and left its record
        assert (out / "stages" / stage / "stage.json").is_file(), stage
    bundle = out / "bundle"
    items = {json.loads(p.read_text())["id"]: json.loads(p.read_text()) for p in (bundle / "items").glob("*.json")}
    assert {iid.split(".")[0] for iid in items} >= set(stages)
    assert main(["verify", str(bundle)]) == 0
    assert (bundle / "dossier.html").is_file()

    # the real-data path and the paper's layout, not the demo's
    dataset = json.loads((out / "stages" / "data" / "dataset.json").read_text())
    assert dataset["source"] == "lard" and Path(dataset["root"]) == data.resolve()
    model = items["training.model"]["metrics"]
    assert model["n_patches"]["value"] == 256 and model["embed_dim"]["value"] == 384
    ck = __import__("torch").load(out / "stages" / "training" / "model.pt", weights_only=True)
    backbone = ck["model_config"]["backbone"]
    assert ck["model_config"]["pretrained"] == str(checkpoint)
    assert (backbone["img_size"], backbone["patch_size"], backbone["pos_grid"], backbone["depth"]) == (224, 14, 37, 12)
    assert items["ksvd.fit"]["metrics"]["n_atoms"]["value"] == SHRINK["ksvd"]["n_atoms"]
