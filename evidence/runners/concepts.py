"""``concepts`` runner: Network Dissection style concept labels of the dictionary's atoms.

For every coded (non-cue) patch token of one split, the concepts its patch shows are
read from the dataset's concept maps (:mod:`evidence.data.concept_maps`: the generator's
per-pixel maps, or maps derived from the labels for a dataset without them), carried
through exactly the resize and crop the model's input went through
(:mod:`evidence.analysis.concept_coverage`) and thresholded per concept. Each atom's
IoU with each concept over the tokens (:mod:`evidence.analysis.concepts`) gives its best
concept, with a bootstrap interval of the IoU over images (or poses); an atom whose best
IoU reaches ``concepts.min_iou`` is grounded in that concept. The labels are set beside
the atoms' classes (``content_style``), reliance scores (as the ``reliance`` stage
computes them) and causal effects (``ablation``). See docs/method.md, "Concept labels".

Artifact: ``atom_concepts.npz`` (:mod:`evidence.artifacts.concept_labels`). Evidence item
``concepts.labels`` (numbers, tables and a figure; no verdict).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..artifacts.codes import read_codes
from ..artifacts.concept_labels import ConceptLabels, write_concept_labels
from ..errors import ArtifactError, UserError
from ..fsutil import DirCache
from ..sections import config_section
from .base import Runner, register
from .concepts_report import METRICS, emit_labels
from .image_resampling import bootstrap_rng
from .reliance_inputs import read_reliance_inputs


@config_section("concepts")
@dataclass
class ConceptsConfig:
    split: str = field(default="", metadata={
        "help": "split whose tokens are labelled ('' = the codes stage's statistics split, codes.stats_split)"})
    presence_area: float = field(default=0.25, metadata={
        "gt": 0, "max": 1, "help": "patch fraction from which a surface concept (runway_surface, other_runways, "
                                   "airfield_strip, clouds) is present in a token"})
    presence_thin: float = field(default=0.02, metadata={
        "gt": 0, "max": 1, "help": "patch fraction from which a thin concept (markings, rubber, corner "
                                   "neighbourhoods, horizon band, shared_artifact) is present"})
    presence_region: float = field(default=0.5, metadata={
        "gt": 0, "max": 1, "help": "patch fraction from which sky or ground is present (most of the patch)"})
    min_iou: float = field(default=0.04, metadata={
        "gt": 0, "max": 1, "help": "an atom is grounded in its best concept when their IoU reaches this "
                                   "(0.04 as in Network Dissection)"})
    n_bootstrap: int = field(default=200, metadata={"min": 1, "max": 100_000,
                                                    "help": "bootstrap resamples of the best IoU"})
    seed_offset: int = field(default=23, metadata={"min": 0, "max": 2**31 - 1,
                                                   "help": "bootstrap stream: numpy Generator seeded with "
                                                           "[run.seed, seed_offset]"})
    resample: Literal["images", "pose", "scenario"] = field(default="images", metadata={
        "help": "bootstrap unit: images within each domain, or whole groups of images that are not independent "
                "('pose': one camera pose rendered in every domain; 'scenario': one approach)"})
    level: float = field(default=0.95, metadata={"gt": 0, "lt": 1, "help": "coverage of the bootstrap intervals"})
    top_causal: int = field(default=10, metadata={
        "min": 1, "max": 10_000, "help": "atoms with the largest removal effect (ablation.atoms) whose concepts "
                                         "are counted"})


class TokenConcepts:
    """The concepts of every token of one split (see :func:`token_concepts`).

    names [C] concept names then groups; family [C]; presence [C] thresholds (NaN for a
    group); present [T, C] bool; tokens [T] rows of the codes; images [n] codes image
    indices of the split; token_image [T] 0..n-1; samples [n] the dataset's samples.
    """

    def __init__(self, names, family, presence, present, tokens, images, token_image, samples, source):
        self.names, self.family, self.presence, self.present = names, family, presence, present
        self.tokens, self.images, self.token_image, self.samples = tokens, images, token_image, samples
        self.source = source


@register
class ConceptsRunner(Runner):
    name = "concepts"
    version = "1"
    requires = ("data", "training", "ksvd", "codes", "content_style", "ablation")
    description = "concept labels of the atoms (IoU with the concepts of the dataset's concept maps)"
    config_class = ConceptsConfig
    emits = {"concepts.labels": METRICS}

    def run(self, ctx) -> None:
        from ..analysis.concepts import bootstrap_best_iou, candidate_concepts, concept_iou_sparse, count_tables
        from ..analysis.reliance import reliance_scores
        from ..analysis.resampling import resample_weights

        cfg: ConceptsConfig = ctx.section
        W, D, stats, classes = read_reliance_inputs(ctx)
        codes = read_codes(ctx.upstream("codes"))
        split = cfg.split or stats.stats_split
        if split not in [str(s) for s in codes.splits]:
            raise UserError(f"concepts.split: {split!r} was not coded; the codes stage coded "
                            f"{', '.join(map(str, codes.splits))} (codes.splits)")
        tc = token_concepts(ctx, cfg, codes, split)
        idx, val = codes.idx[tc.tokens], codes.val[tc.tokens]
        K = codes.n_atoms
        ctx.log(f"IoU of {K} atoms with {len(tc.names)} concepts over {tc.tokens.size} tokens of "
                f"{tc.images.size} images")
        ciou = concept_iou_sparse(idx, val, tc.present, K)
        tables = count_tables(idx, val, tc.present, tc.token_image, tc.images.size, K,
                              candidate_concepts(ciou.iou))
        weights = resample_weights(*_domains(codes, tc.images), cfg.n_bootstrap,
                                   bootstrap_rng(ctx.seed, cfg.seed_offset), clusters=_clusters(tc, cfg.resample))
        boot = bootstrap_best_iou(tables, weights, cfg.level)
        labels = ConceptLabels(
            names=np.array(tc.names), family=np.array(tc.family), presence=tc.presence,
            n_present=tc.present.sum(0).astype(np.int64), n_fires=ciou.atom_count, iou=ciou.iou, best=ciou.best,
            best_iou=ciou.best_iou,
            best_iou_ci=np.clip(boot.ci, 0.0, 1.0), best_agreement=boot.agreement, precision=ciou.precision,
            grounded=(ciou.best >= 0) & (ciou.best_iou >= cfg.min_iou), min_iou=cfg.min_iou,
            n_resamples=cfg.n_bootstrap, split=split, n_tokens=int(tc.tokens.size))
        write_concept_labels(ctx.out_dir, labels)
        scores = reliance_scores(W, D, stats.mean_abs())
        effects = _causal_effects(ctx, K)
        emit_labels(ctx, cfg, labels, classes, scores, effects, tc)


def _domains(codes, images: np.ndarray) -> tuple[np.ndarray, int]:
    """Domain id per image renumbered over the domains present (every stratum must hold an image)."""
    _, dom = np.unique(codes.image_domain[images], return_inverse=True)
    return dom.astype(np.int64), int(dom.max()) + 1


def _clusters(tc: TokenConcepts, resample: str) -> np.ndarray | None:
    if resample == "images":
        return None
    from ..data.groups import dependence_groups

    return dependence_groups(tc.samples, resample)


def _causal_effects(ctx, K: int):
    """The ablation stage's per-atom effects (:mod:`evidence.artifacts.causal_effects`), checked against K."""
    from ..artifacts.causal_effects import read_causal_effects

    effects = read_causal_effects(ctx.upstream("ablation"))
    if effects.scores.shape[0] != K:
        raise ArtifactError(f"{ctx.upstream('ablation')}: ablation_atoms.npz scores {effects.scores.shape[0]} atoms, "
                            f"the codes have {K}; re-run the ablation stage")
    return effects


#: maps decoded ahead of the coverage loop, on two threads (PNG decoding releases the GIL: measured on the
#: demo's 4800 maps, 9-10 s for the stage against 14-15 s decoding in line); a bounded window keeps memory to
#: a few maps
_PREFETCH = 32


def _maps(root, samples, legend, dirs):
    """(index, uint32 [H, W] concept bits) of every sample, in order, decoded on worker threads."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from ..data.concept_maps import concept_map_for

    with ThreadPoolExecutor(max_workers=2) as pool:
        pending: deque = deque()
        for r, s in enumerate(samples):
            pending.append((r, pool.submit(concept_map_for, root, s, legend, dirs)))
            if len(pending) >= _PREFETCH:
                k, f = pending.popleft()
                yield k, f.result()
        while pending:
            k, f = pending.popleft()
            yield k, f.result()


def token_concepts(ctx, cfg: ConceptsConfig, codes, split: str) -> TokenConcepts:
    """Which concepts every coded token of ``split`` shows, from the concept maps through the codes' crops.

    The crops are the data stage's BOGO crops at epoch 0 (what the codes stage coded);
    a token's patch shows a concept when the concept covers at least its presence
    threshold of the patch after the crop's resize. A group is present where any of
    its members is.
    """
    from ..analysis.concept_coverage import patch_coverage, presence_thresholds
    from ..artifacts.dataset_info import dataset_root, read_dataset_info
    from ..data.concept_maps import (BIT, CONCEPT_FAMILY, CONCEPT_GROUPS, CONCEPTS, concept_map_for,
                                     concept_names_for, has_pose, read_legend)
    from ..data.dataset import load_stage_dataset, stage_crop_dataset

    data_dir = ctx.upstream("data")
    root = dataset_root(data_dir, read_dataset_info(data_dir))
    ds = stage_crop_dataset(data_dir, split, mode="bogo", dataset=load_stage_dataset(data_dir))
    legend = read_legend(root)
    images = np.flatnonzero(codes.image_mask(split))
    index_of = {s.sample_id: i for i, s in enumerate(ds.samples)}
    missing = [str(codes.row_ids[i]) for i in images if str(codes.row_ids[i]) not in index_of]
    if missing:
        raise ArtifactError(f"codes stage: image {missing[0]!r} ({len(missing)} in all) is not in the data stage's "
                            f"{split!r} split; re-run the codes stage")
    samples = [ds.samples[index_of[str(codes.row_ids[i])]] for i in images]
    G, P = codes.grid, ds.patch
    if ds.size != G * P:
        raise ArtifactError(f"codes stage: a {G} x {G} patch grid, but the data stage's crops are {ds.size} px of "
                            f"{P} px patches; re-run the codes stage")
    # from labels, sky, ground and the horizon need every image's pose: an image without one would count
    # them absent rather than unknown and lower their IoUs
    names = concept_names_for(legend, with_horizon=legend is not None or all(has_pose(s) for s in samples))
    groups = [(g, [names.index(m) for m in members if m in names]) for g, members in CONCEPT_GROUPS.items()]
    groups = [(g, cols) for g, cols in groups if len(cols) >= 2]
    cols = np.array([BIT[n] for n in names])
    thresholds = presence_thresholds(names, cfg.presence_area, cfg.presence_thin, cfg.presence_region)
    per_patch = np.zeros((images.size, G * G, len(names) + len(groups)), dtype=bool)
    dirs = DirCache()  # the maps of one split lie in a few folders: resolve each once
    for r, bits in ctx.progress(_maps(root, samples, legend, dirs), total=images.size, desc="concept coverage"):
        s = samples[r]
        plan = ds.plan(index_of[s.sample_id])
        geom = plan.geometry
        if bits.shape != (geom.orig_height, geom.orig_width):
            raise ArtifactError(f"{s.image_name}: concept map is {bits.shape[1]} x {bits.shape[0]} px, the image "
                                f"{geom.orig_width} x {geom.orig_height} px")
        cov = patch_coverage(bits, len(CONCEPTS), (geom.width, geom.height), plan.x0, plan.y0, plan.size, P)
        pres = cov[:, cols] >= thresholds
        per_patch[r, :, :len(names)] = pres
        for q, (_, members) in enumerate(groups):
            per_patch[r, :, len(names) + q] = pres[:, members].any(axis=1)
    remap = np.full(codes.n_images, -1, np.int64)
    remap[images] = np.arange(images.size)
    tokens = np.flatnonzero(codes.for_split(split))
    token_image = remap[codes.image[tokens]]
    present = per_patch[token_image, codes.patch[tokens].astype(np.int64)]
    all_names = list(names) + [g for g, _ in groups]
    family = [CONCEPT_FAMILY[n] for n in names] + [CONCEPT_FAMILY[CONCEPT_GROUPS[g][0]] for g, _ in groups]
    presence = np.concatenate([thresholds, np.full(len(groups), np.nan)])
    return TokenConcepts(all_names, family, presence, present, tokens, images, token_image, samples,
                         "maps" if legend is not None else "labels")
