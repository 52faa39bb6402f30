"""Training loop: learning on a tiny batch, determinism, resumption after an interruption."""

from __future__ import annotations

import pytest
import torch

from evidence.model import ViTConfig, build_model
from evidence.training.loop import CHECKPOINT_NAME, TrainSettings, fit, param_groups, predict
from evidence.training.synthetic import QuadDataset

S = 32

pytestmark = pytest.mark.usefixtures("one_thread")



def _mc():
    return {"backbone": ViTConfig(img_size=S, patch_size=8, embed_dim=32, depth=1, num_heads=2).to_dict(),
            "n_keypoints": 4, "pretrained": None}


def _model(seed=0):
    return build_model(_mc(), generator=torch.Generator().manual_seed(seed))


def _settings(**kw):
    base = dict(epochs=3, warmup_epochs=0.5, batch_size=8, lr=2e-3, huber_delta=8 / S, seed=0)
    base.update(kw)
    return TrainSettings(**base)


class _Stop(Exception):
    pass


def test_a_few_steps_reduce_the_loss_on_a_tiny_batch():
    ds = QuadDataset(8, S, seed=0)
    model = _model()
    hist = fit(model, ds, _settings(epochs=25, warmup_epochs=1, batch_size=8, lr=3e-3), _mc(), log=lambda m: None)
    assert len(hist) == 25
    assert hist[-1]["loss"] < 0.3 * hist[0]["loss"]
    assert all(h["images_per_s"] > 0 and h["lr"] >= 0 for h in hist)


def test_resume_after_interruption_equals_uninterrupted_run(tmp_path):
    ds = QuadDataset(20, S, seed=1)
    st = _settings()
    ref = _model()
    ref_hist = fit(ref, ds, st, _mc(), log=lambda m: None)

    work = tmp_path / "work"

    def stop_after_first(epoch, entry):
        if epoch == 1:
            raise _Stop

    m1 = _model()
    with pytest.raises(_Stop):
        fit(m1, ds, st, _mc(), work_dir=work, log=lambda m: None, on_epoch_end=stop_after_first)
    assert (work / CHECKPOINT_NAME).is_file()
    logs = []
    m2 = _model(seed=123)  # fresh process state: different init, everything must come from the checkpoint
    hist = fit(m2, ds, st, _mc(), work_dir=work, log=logs.append)
    assert any("resuming" in l and "after epoch 1" in l for l in logs)
    for k, v in ref.state_dict().items():
        assert torch.equal(m2.state_dict()[k], v), k
    assert [h["loss"] for h in hist] == [h["loss"] for h in ref_hist]
    ck = torch.load(work / CHECKPOINT_NAME, weights_only=True)
    assert ck["epoch"] == 3 and set(ck) >= {"model", "optimizer", "history", "settings", "model_config"}


def test_checkpoint_of_another_configuration_is_not_resumed(tmp_path):
    ds = QuadDataset(8, S, seed=2)
    fit(_model(), ds, _settings(epochs=1), _mc(), work_dir=tmp_path, log=lambda m: None)
    logs = []
    hist = fit(_model(), ds, _settings(epochs=1, lr=1e-3), _mc(), work_dir=tmp_path, log=logs.append)
    assert len(hist) == 1 and any("different configuration" in l for l in logs)


def test_same_seed_same_weights_different_seed_different_order():
    ds = QuadDataset(16, S, seed=3)
    a, b, c = _model(), _model(), _model()
    fit(a, ds, _settings(epochs=1), _mc(), log=lambda m: None)
    fit(b, ds, _settings(epochs=1), _mc(), log=lambda m: None)
    fit(c, ds, _settings(epochs=1, seed=7), _mc(), log=lambda m: None)
    w = "backbone.blocks.0.attn.qkv.weight"
    assert torch.equal(a.state_dict()[w], b.state_dict()[w])
    assert not torch.equal(a.state_dict()[w], c.state_dict()[w])


def test_backbone_lr_multiplier_and_no_decay_groups():
    m = _model()
    groups = {g["name"]: g for g in param_groups(m, 1e-3, 0.1, 1e-4)}
    assert groups["backbone"]["lr"] == pytest.approx(1e-4) and groups["head"]["lr"] == pytest.approx(1e-3)
    assert groups["backbone_nodecay"]["lr"] == pytest.approx(1e-4)
    assert groups["backbone_nodecay"]["weight_decay"] == 0.0 and groups["backbone"]["weight_decay"] == 1e-4
    nd = {id(p) for p in groups["backbone_nodecay"]["params"]}
    assert id(m.backbone.pos_embed) in nd and id(m.backbone.cls_token) in nd
    assert id(m.backbone.blocks[0].ls1.gamma) in nd and id(m.backbone.norm.weight) in nd
    assert [id(p) for p in groups["head"]["params"]] == [id(m.head.W)]
    # every parameter is in exactly one group
    ids = [id(p) for g in groups.values() for p in g["params"]]
    assert sorted(ids) == sorted(id(p) for p in m.parameters())
    # the schedule scales every group from its own base lr
    groups_list = param_groups(m, 1e-3, 0.1, 1e-4)
    assert all(g["base_lr"] == g["lr"] for g in groups_list)


def test_predict_returns_dataset_order():
    ds = QuadDataset(5, S, seed=4)
    pr = predict(_model(), ds, batch_size=2)
    assert pr["pred"].shape == (5, 4, 2) and pr["images_px"] == S
    assert pr["domain"].tolist() == [ds[i]["domain"] for i in range(5)]
    torch.testing.assert_close(torch.from_numpy(pr["target"][3]), ds[3]["keypoints"])


def test_nan_target_at_invisible_keypoint_leaks_nowhere():
    from evidence.training.losses import masked_huber_loss

    pred = torch.full((1, 4, 2), 0.5, requires_grad=True)
    target = torch.tensor([[[0.4, 0.4], [float("nan"), float("nan")], [0.6, 0.6], [0.5, 0.5]]])
    visible = torch.tensor([[True, False, True, True]])
    loss = masked_huber_loss(pred, target, visible, delta=8 / 64)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(pred.grad).all()
    assert (pred.grad[0, 1] == 0).all() and (pred.grad[0, 0] != 0).all()
