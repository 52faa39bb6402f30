"""model.pt has one owner: what the training stage writes, every reader gets back, byte for byte."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from _tiny_pipeline import MODEL_CONFIG
from evidence.artifacts.checkpoint import FILENAME, model_path, read_head_weights, read_model, write_model
from evidence.errors import ArtifactError, UserError
from evidence.model import build_model


def _model(seed=0):
    return build_model(MODEL_CONFIG, generator=torch.Generator().manual_seed(seed))


def test_round_trip_keeps_weights_config_and_head(tmp_path):
    model = _model()
    path = write_model(tmp_path, model, MODEL_CONFIG, epoch=3, metrics={"test_mae_px": 1.5})
    assert path == tmp_path / FILENAME == model_path(tmp_path) == model_path(path)
    back, mc = read_model(tmp_path)
    assert mc == MODEL_CONFIG and not back.training
    for (k, a), (k2, b) in zip(model.state_dict().items(), back.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    np.testing.assert_array_equal(read_head_weights(tmp_path), model.head.W.detach().double().numpy())
    # the head's readout is what the reliance score multiplies: [4 keypoints, d]
    assert read_head_weights(tmp_path).shape == (4, MODEL_CONFIG["backbone"]["embed_dim"])


def test_same_model_same_bytes(tmp_path):
    digests = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        p = write_model(tmp_path / name, _model(), MODEL_CONFIG, epoch=1, metrics={})
        digests.append(hashlib.sha256(p.read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_missing_and_damaged_checkpoints_name_the_file(tmp_path):
    with pytest.raises(ArtifactError, match=r"model\.pt: the trained model is missing \(did the training"):
        read_model(tmp_path)
    (tmp_path / FILENAME).write_bytes(b"not a torch archive")
    with pytest.raises(UserError, match=str(tmp_path / FILENAME)):
        read_model(tmp_path)
