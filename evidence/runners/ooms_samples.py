"""The ``ooms`` stage's samples and their features: paired crops, the grouped split, one forward pass each.

For every row of ``ooms.split`` that has both, the BOGO crop (in scope, label 1) and the
inverse-BOGO crop (out of scope, label 0); rows without an inverse crop are counted.
Rows are grouped by dependence (``ooms.group_by``) and whole groups, in a seeded order,
go to the fitting part until ``ooms.train_fraction`` of the rows. Each crop's features
come from :func:`evidence.analysis.monitor_features.forward_features`, the function the
exported monitor scores with; the result is the stage's ``ooms_features.npz``
(:mod:`evidence.artifacts.ooms_features`), written by the runner.
"""

from __future__ import annotations

import numpy as np

from ..errors import UserError


def row_groups(samples, group_by: str) -> np.ndarray:
    """Dependence group id [n_rows] of each row (see :mod:`evidence.data.groups`)."""
    from ..data.groups import dependence_groups

    return dependence_groups(samples, group_by)


def grouped_split(row_group: np.ndarray, fraction: float, rng: np.random.Generator, group_by: str) -> np.ndarray:
    """Fitting rows [n_rows] bool: whole groups in a seeded order until ``fraction`` of the rows."""
    G = int(row_group.max()) + 1
    if G < 4:
        raise UserError(f"ooms.group_by: {group_by!r} makes {G} group(s) of the split's rows; the monitor needs at "
                        f"least 4 (two to fit, two to evaluate and resample) - use more rows, or a finer "
                        f"grouping ('pose' or 'row') if those rows are independent enough")
    sizes = np.bincount(row_group, minlength=G)
    order = rng.permutation(G)
    target = fraction * row_group.size
    taken = np.cumsum(sizes[order])
    n_groups = int(np.clip(np.searchsorted(taken, target) + 1, 2, G - 2))
    # the group that crosses the target goes where it leaves the split closer to the fraction
    if n_groups > 2 and abs(taken[n_groups - 2] - target) <= abs(taken[n_groups - 1] - target):
        n_groups -= 1
    return np.isin(row_group, order[:n_groups])


def evenly(n: int, cap: int) -> np.ndarray:
    """Indices [<= cap] spread evenly over ``range(n)``; all of them when ``cap`` is 0 or at least ``n``."""
    if cap == 0 or cap >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(int))


def extract_features(ctx, cfg, D: np.ndarray, k: int, coder: str):
    """The :class:`evidence.artifacts.ooms_features.OomsFeatures` of the stage's paired crops.

    ``cfg`` the ``ooms`` section, ``D`` [d, K] the ksvd stage's dictionary, ``k`` and
    ``coder`` the code's sparsity and coder; the split is seeded by the run seed.
    """
    import torch

    from ..analysis.monitor_features import forward_features
    from ..artifacts.ooms_features import OomsFeatures
    from ..data.dataset import load_stage_dataset, stage_crop_dataset
    from ..artifacts.checkpoint import read_model

    model, _ = read_model(ctx.upstream("training"), ctx.device)
    dataset = load_stage_dataset(ctx.upstream("data"))
    ds_in = stage_crop_dataset(ctx.upstream("data"), cfg.split, mode="bogo", dataset=dataset)
    ds_out = stage_crop_dataset(ctx.upstream("data"), cfg.split, mode="inverse", dataset=dataset)
    inverse_of = {s.sample_id: i for i, s in enumerate(ds_out.samples)}
    paired = [i for i, s in enumerate(ds_in.samples) if s.sample_id in inverse_of]
    n_no_inverse = len(ds_in) - len(paired)
    rows = [paired[i] for i in evenly(len(paired), cfg.max_images)]
    if len(rows) < 4:
        raise UserError(
            f"ooms.split: split {cfg.split!r} has {len(rows)} row(s) with both a BOGO and an inverse crop "
            f"({len(ds_in)} BOGO crops, {n_no_inverse} without an inverse crop, {ds_in.skipped} without a "
            f"BOGO crop); the monitor needs at least 4 to fit and evaluate")
    if D.shape[0] != model.head.W.shape[1]:
        raise UserError(f"{ctx.upstream('ksvd')}: the dictionary has atoms of width {D.shape[0]}, the model's "
                        f"tokens have width {model.head.W.shape[1]}; rerun the ksvd stage")
    row_group = row_groups([ds_in.samples[i] for i in rows], cfg.group_by)
    rng = np.random.default_rng(np.random.SeedSequence([int(ctx.seed), 0x00_0005]))
    train_row = grouped_split(row_group, cfg.train_fraction, rng, cfg.group_by)

    # one sample list, two crops per row (in scope first), forwarded in fixed batches
    samples = [(ds, i, lab, r) for r, bi in enumerate(rows)
               for ds, i, lab in ((ds_in, bi, 1), (ds_out, inverse_of[ds_in.samples[bi].sample_id], 0))]
    parts = []
    starts = range(0, len(samples), cfg.batch_size)
    for st in ctx.progress(starts, total=len(starts), desc=f"{cfg.split} batches (BOGO + inverse)"):
        batch = [ds[i] for ds, i, _, _ in samples[st:st + cfg.batch_size]]
        x = torch.stack([b["image"] for b in batch]).to(ctx.device)
        s, idx, val, ent = forward_features(model, x, D, k, coder)
        parts.append((s, idx, val, ent, np.array([int(b["domain"]) for b in batch])))
    s, idx, val, ent, dom = (np.concatenate(p) for p in zip(*parts))
    row = np.array([r for _, _, _, r in samples])
    return OomsFeatures(
        s=s, idx=idx.astype(np.int32), val=val.astype(np.float32), label=np.array([lab for *_, lab, _ in samples]),
        is_train=train_row[row], row=row, domain=dom, entropy_score=ent,
        row_ids=np.array([ds_in.samples[i].sample_id for i in rows]), row_group=row_group,
        domains=np.array(list(ds_in.domains)),
        n_atoms=D.shape[1], split=cfg.split, n_no_inverse=n_no_inverse, n_no_bogo=ds_in.skipped)
