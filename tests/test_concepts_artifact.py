"""A planted spurious feature: the generator's shared artifact passes the CV rule as content, and the
concept labels expose the atoms that respond to it (issue 23, item 5a)."""

import numpy as np

from evidence.analysis.concept_coverage import patch_coverage, presence_thresholds
from evidence.analysis.concepts import chance_iou, concept_iou_sparse
from evidence.analysis.content_style import cv_split
from evidence.data.concept_maps import BIT, CONCEPTS, concept_map_for, read_legend
from evidence.data.lard import read_image
from evidence.data.lard_reader import load_lard
from evidence.data.synth.writer import generate_dataset
from evidence.sparse import KSVD, matching_pursuit

P, SIDE, K = 8, 128, 12


def _tokens(root):
    """Per 8 px patch of every image: mean RGB, luminance spread and the strongest green excess (a stand-in
    for an embedding that sees colour), with the concepts present in the patch."""
    ds = load_lard(root, verify="header")
    legend = read_legend(root)
    assert legend is not None and "shared_artifact" in legend.names
    domains = sorted({s.domain for s in ds.samples})
    G = SIDE // P
    thr = presence_thresholds(CONCEPTS, 0.25, 0.02, 0.5)
    Z, present, dom = [], [], []
    for s in ds.samples:
        p = (read_image(s).astype(np.float32) / 255).reshape(G, P, G, P, 3).transpose(0, 2, 1, 3, 4)
        p = p.reshape(G * G, P * P, 3)
        green = np.clip(p[..., 1] - np.maximum(p[..., 0], p[..., 2]) - 0.25, 0, None).max(1)
        Z.append(np.column_stack([p.mean(1), p.mean(2).std(1), 4 * green]))
        cov = patch_coverage(concept_map_for(root, s, legend), len(CONCEPTS), (SIDE, SIDE), 0, 0, SIDE, P)
        present.append(cov >= thr)
        dom += [domains.index(s.domain)] * (G * G)
    return np.concatenate(Z), np.concatenate(present), np.array(dom), len(domains)


def test_atoms_on_the_shared_artifact_are_contentful_and_labelled_with_it(tmp_path):
    generate_dataset(tmp_path, 6, 0, size=(SIDE, SIDE), artifact="hud_symbol")
    Z, present, dom, S = _tokens(tmp_path)
    art = BIT["shared_artifact"]
    assert present[:, art].sum() > 20  # the symbol is in every image, a few patches each
    D = KSVD(n_atoms=K, nnz=1, batch_size=4096, epochs=3, seed=0).fit(Z).dictionary_
    idx, val = matching_pursuit(Z, D, 1)
    fires = np.zeros((Z.shape[0], K), bool)
    fires[np.arange(Z.shape[0])[:, None], idx] = val != 0
    split = cv_split(np.stack([fires[dom == s].mean(0) for s in range(S)], axis=1))
    labels = concept_iou_sparse(idx, val, present, K)
    on_artifact = (labels.best == art) & (labels.best_iou >= 0.04)
    assert on_artifact.any()
    # the symbol is drawn alike in every domain, so the CV rule calls its atoms content
    assert split.contentful[on_artifact].all()
    best = labels.iou[split.contentful, art].max()
    chance = chance_iou(labels.atom_count, labels.concept_count, Z.shape[0])[split.contentful, art].max()
    assert best > 0.3 and best > 10 * chance
