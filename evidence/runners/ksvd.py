"""``ksvd`` runner: fit the sparse dictionary on the embedding pool and assess its fidelity.

Reads ``pool.npz`` of the ``embeddings`` stage (``Z`` float32 [n, d], ``is_cls`` bool [n],
``image`` int64 [n], ``domain`` int64 [n], ``domains`` str [S]). A seeded fraction of the
*images* (all of an image's tokens together, so no image is in both parts) is held out;
the batched K-SVD of :mod:`evidence.sparse` is fitted on the rest.

Artifacts: ``dictionary.npy`` (d x K float32, unit columns), ``fit_history.json``
(per-batch VE, re-seeding, parameters, timings), ``holdout_images.npy`` (held-out image
ids). Evidence item ``ksvd.fit``: held-out variance explained (the claims file checks it;
the runner states the value only), VE of CLS and patch tokens separately, dead and
re-seeded atoms, and figures of the per-batch VE curve, the atom-usage histogram and the
reconstruction-error distribution of CLS vs patch tokens. Beside the VE, on the same
held-out tokens (:mod:`evidence.analysis.dictionary_controls`, docs/method.md, "Dictionary
against baselines and coverage"): the VE of rank-k PCA fitted on the training part, of
k-sparse codes over a seeded random dictionary of the same K, the gain over PCA, and the
held-out VE per domain and token kind.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..artifacts.dictionary import write_dictionary
from ..artifacts.pool import read_pool
from ..sections import config_section
from ..errors import UserError
from ..fsutil import write_json_atomic
from .base import Runner, metric, pyplot, register, table, threshold_key_removed


@config_section("ksvd")
@dataclass
class KSVDConfig:
    n_atoms: int = field(default=512, metadata={"min": 1, "max": 65_536, "help": "dictionary size K (atoms)"})
    nnz: int = field(default=8, metadata={"min": 1, "max": 4096, "help": "non-zeros per code k"})
    batch_size: int = field(default=8192, metadata={"min": 1, "max": 4_194_304, "help": "samples per K-SVD minibatch"})
    epochs: int = field(default=3, metadata={"min": 1, "max": 10_000, "help": "passes over the pool"})
    coder: Literal["mp", "omp"] = field(default="mp",
                                        metadata={"help": "sparse coder: matching pursuit or OMP"})
    holdout_fraction: float = field(default=0.1, metadata={"gt": 0, "lt": 1,
                                                           "help": "fraction of pool images held out for VE"})
    backend: Literal["auto", "numpy", "torch"] = field(
        default="auto", metadata={"help": "sparse engine of ksvd and codes: auto = torch on CUDA, numpy + numba "
                                          "on the CPU; torch forces the torch path (also on the CPU, for testing)"})

    #: the VE a claim asks for is a claim's check, never the runner's (evidence.config)
    REMOVED_KEYS = {"ve_threshold": threshold_key_removed("ksvd.fit.variance_explained")}

    def validate(self) -> list[str]:
        if self.nnz > self.n_atoms:
            return [f"nnz: expected at most n_atoms={self.n_atoms}, got {self.nnz}"]
        if self.backend == "torch" and self.coder != "mp":
            return [f"backend: torch implements matching pursuit only; set coder: mp, or backend: auto or numpy "
                    f"(got coder: {self.coder})"]
        return []


def holdout_split(image: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask [n] of tokens whose image is held out (seeded, at least one image each side)."""
    images = np.unique(image)
    if images.size < 2:
        raise UserError(f"ksvd.holdout_fraction: the pool has {images.size} image(s); at least 2 are needed "
                        f"to hold some out")
    rng = np.random.default_rng([int(seed), 0x4B535644])  # stream independent of the fit's seed
    n_hold = int(np.clip(round(fraction * images.size), 1, images.size - 1))
    held = rng.choice(images, size=n_hold, replace=False)
    return np.isin(image, held)


@register
class KSVDRunner(Runner):
    name = "ksvd"
    version = "1"
    requires = ("embeddings",)
    description = "batched K-SVD dictionary on the embedding pool; held-out variance explained"
    config_class = KSVDConfig
    emits = {"ksvd.fit": ("variance_explained", "ve_cls", "ve_patch", "ve_train", "n_dead_atoms",
                          "n_dead_atoms_heldout", "n_reseeded_atoms", "n_reseed_events", "n_atoms", "nnz",
                          "n_train_tokens", "n_heldout_tokens", "final_batch_ve",
                          "ve_pca_k", "ve_pca_k_uncentred", "ve_random_dict", "ve_gain_over_pca",
                          "ve_min_domain")}

    def run(self, ctx) -> None:
        from ..sparse import KSVD, SparseInputError, residual_sq_norms, variance_explained

        cfg: KSVDConfig = ctx.section
        pool = read_pool(ctx.upstream("embeddings"))
        pool_path = ctx.upstream("embeddings") / "pool.npz"
        Z, is_cls, image = pool.Z, pool.is_cls, pool.image
        held = holdout_split(image, cfg.holdout_fraction, ctx.seed)
        Ztr, Zho = Z[~held], Z[held]
        ctx.log(f"pool {Z.shape[0]} tokens x {Z.shape[1]}; fit on {Ztr.shape[0]}, hold out {Zho.shape[0]} "
                f"({int(np.unique(image[held]).size)} images)")
        model = KSVD(n_atoms=cfg.n_atoms, nnz=cfg.nnz, batch_size=cfg.batch_size, epochs=cfg.epochs,
                     coder=cfg.coder, seed=ctx.seed, record_after=True, backend=cfg.backend, device=ctx.device)
        try:
            model.fit(Ztr)
        except SparseInputError as e:
            raise UserError(f"{pool_path}: {e}") from None
        D = model.dictionary_
        ctx.log(f"fit {len(model.history_)} batches in {model.fit_seconds_:.1f}s; "
                f"last batch VE {model.history_[-1]['ve']:.4f}")

        # codes of every pool token (train + held out): usage and per-token errors
        idx, val = model.transform(Z)
        K = D.shape[1]
        usage = np.bincount(idx[val != 0], minlength=K)
        usage_ho = np.bincount(idx[held][val[held] != 0], minlength=K)
        err = residual_sq_norms(Z, D, (idx, val))
        zz = np.einsum("ij,ij->i", Z, Z, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel_err = np.where(zz > 0, err / zz, 0.0)

        def ve_of(mask) -> float | None:
            if mask.sum() < 2:
                return None
            try:
                return variance_explained(Z[mask], D, (idx[mask], val[mask]))
            except SparseInputError:  # zero variance: VE undefined
                return None

        ve_ho = ve_of(held)
        ve_cls = ve_of(held & is_cls)
        ve_patch = ve_of(held & ~is_cls)
        ve_tr = ve_of(~held)
        n_dead = int((usage == 0).sum())
        n_reseeded_atoms = int((model.reseed_counts_ > 0).sum())
        controls = _controls(Ztr, Zho, K, cfg, ctx.seed, ve_ho)
        coverage = _coverage(Z[held], err[held], pool.domain[held], is_cls[held], image[held], pool.domains)

        write_dictionary(ctx.out_dir, D, np.unique(image[held]))
        history = {
            "params": model.get_params(), "n_features": int(D.shape[0]),
            "n_train_tokens": int(Ztr.shape[0]), "n_heldout_tokens": int(Zho.shape[0]),
            "fit_seconds": model.fit_seconds_, "n_random_init": model.n_random_init_,
            "reseed_counts": model.reseed_counts_.tolist(), "usage_pool": usage.tolist(),
            "heldout_ve": ve_ho, "heldout_ve_cls": ve_cls, "heldout_ve_patch": ve_patch, "train_ve": ve_tr,
            "controls": {k: _none_if_nan(v) for k, v in controls.items()},
            "batches": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in h.items()}
                        for h in model.history_],
        }
        write_json_atomic(ctx.out_dir / "fit_history.json", history)

        figs = [
            ctx.save_figure(_fig_ve_curve(model.history_, ve_ho), "ksvd_ve_curve.svg",
                            "Variance explained per K-SVD minibatch: before the batch's update (the current "
                            "dictionary on unseen-this-epoch data) and after it; dotted: held-out VE of the "
                            "final dictionary."),
            ctx.save_figure(_fig_usage(usage, n_dead), "ksvd_atom_usage.svg",
                            "Atom usage: number of pool tokens whose code uses each atom (non-zero coefficient), "
                            "histogram over atoms."),
            ctx.save_figure(_fig_errors(rel_err, is_cls, held), "ksvd_recon_error.svg",
                            "Relative reconstruction error ||z - Dx||^2 / ||z||^2 of held-out tokens, "
                            "CLS vs patch tokens."),
        ]
        q = [0.5, 0.9, 0.99]
        err_rows = []
        for name, m in (("CLS", held & is_cls), ("patch", held & ~is_cls)):
            e = rel_err[m]
            quant = [float(np.quantile(e, p)) for p in q] if e.size else [None] * len(q)
            err_rows.append([name, int(m.sum()), *quant, float(e.mean()) if e.size else None])
        ve_rows = [[name, int(m.sum()), v]
                   for name, m, v in (("held-out, all", held, ve_ho), ("held-out, CLS", held & is_cls, ve_cls),
                                      ("held-out, patch", held & ~is_cls, ve_patch), ("training", ~held, ve_tr))]
        fmt = (lambda v: "undefined" if v is None or not np.isfinite(v) else f"{v:.3f}")
        summary = (
            f"A K-SVD dictionary of K = {K} atoms with k = {cfg.nnz} non-zeros per code ({cfg.coder.upper()} "
            f"coding, {cfg.epochs} epochs of minibatches of {cfg.batch_size}) was fitted on {Ztr.shape[0]} pool "
            f"tokens of dimension {D.shape[0]}. On {Zho.shape[0]} tokens of held-out images it explains "
            f"{fmt(ve_ho)} of the variance (CLS {fmt(ve_cls)}, patch {fmt(ve_patch)}; {fmt(ve_tr)} on the fitted "
            f"tokens). "
            f"{n_dead} atom(s) are unused on the pool; {n_reseeded_atoms} atom(s) were re-seeded during the fit "
            f"({model.n_reseeded_} re-seeding events).")
        if ve_ho is None:
            summary += (" The held-out VE is undefined (null): the held-out tokens are fewer than 2 or have no "
                        "variance about their mean.")
        if model.n_random_init_:
            summary += (f" The pool had fewer distinct tokens than atoms: {model.n_random_init_} atoms "
                        f"started as random unit vectors.")
        c = controls
        summary += (
            f" On the same held-out tokens, PCA of rank k = {cfg.nnz} fitted on the training tokens explains "
            f"{fmt(c['ve_pca_k'])} ({fmt(c['ve_pca_k_uncentred'])} without its mean offset) and {cfg.nnz}-sparse "
            f"{cfg.coder.upper()} codes over a random unit-norm dictionary of the same K = {K} explain "
            f"{fmt(c['ve_random_dict'])}; the dictionary explains {fmt(c['ve_gain_over_pca'])} of the variance "
            f"PCA leaves unexplained.")
        if not np.isfinite(c["ve_gain_over_pca"]):
            summary += (" The gain over PCA is undefined (null): the held-out VE is undefined or PCA leaves no "
                        "variance unexplained.")
        dom_ok = [(v, name) for name, v in zip(pool.domains, coverage["domain_ve"]) if np.isfinite(v)]
        if dom_ok:
            v_min, d_min = min(dom_ok)
            summary += (f" Per domain the held-out VE ranges from {v_min:.3f} ({d_min}) to "
                        f"{max(dom_ok)[0]:.3f} ({max(dom_ok)[1]}).")
        ctx.emit(
            id="ksvd.fit",
            title="Sparse dictionary (K-SVD): fit quality",
            summary=summary,
            objectives=["EXP-01", "EXP-02", "EXP-03", "HF-01"],
            metrics={
                "variance_explained": metric(ve_ho, "", higher_is_better=True,
                                             description="held-out VE = 1 - ||Z - DX||^2 / ||Z - mean Z||^2"),
                "ve_cls": metric(ve_cls, "", higher_is_better=True, description="held-out VE, CLS tokens"),
                "ve_patch": metric(ve_patch, "", higher_is_better=True, description="held-out VE, patch tokens"),
                "ve_train": metric(ve_tr, "", higher_is_better=True, description="VE on the fitted tokens"),
                "n_dead_atoms": metric(n_dead, "atoms", higher_is_better=False,
                                       description="atoms no pool token uses"),
                "n_dead_atoms_heldout": metric(int((usage_ho == 0).sum()), "atoms", higher_is_better=False),
                "n_reseeded_atoms": metric(n_reseeded_atoms, "atoms",
                                           description="distinct atoms re-seeded at least once during the fit"),
                "n_reseed_events": metric(model.n_reseeded_, ""),
                "n_atoms": metric(K, "atoms"), "nnz": metric(int(cfg.nnz), ""),
                "n_train_tokens": metric(int(Ztr.shape[0]), "tokens"),
                "n_heldout_tokens": metric(int(Zho.shape[0]), "tokens"),
                "final_batch_ve": metric(model.history_[-1]["ve"], "", higher_is_better=True),
                "ve_pca_k": metric(c["ve_pca_k"], "", description=(
                    f"held-out VE of the rank-{cfg.nnz} (= nnz) PCA of the training tokens, centred: "
                    f"mean + {cfg.nnz} principal directions")),
                "ve_pca_k_uncentred": metric(c["ve_pca_k_uncentred"], "", description=(
                    f"held-out VE of the projection on the top {cfg.nnz} right singular vectors of the "
                    f"uncentred training tokens (no offset)")),
                "ve_random_dict": metric(c["ve_random_dict"], "", description=(
                    f"held-out VE of {cfg.nnz}-sparse {cfg.coder.upper()} codes over a seeded random unit-norm "
                    f"dictionary of K = {K} atoms")),
                "ve_gain_over_pca": metric(c["ve_gain_over_pca"], "", higher_is_better=True, description=(
                    "(VE - ve_pca_k) / (1 - ve_pca_k): share of the variance PCA leaves unexplained that the "
                    "dictionary explains; null when undefined")),
                "ve_min_domain": metric(coverage["ve_min_domain"], "", higher_is_better=True,
                                        description="lowest held-out VE over the pool's domains (each about its "
                                                    "own mean)"),
            },
            tables=[
                table("Variance explained", ["tokens", "n", "VE"], ve_rows,
                      note="VE of a subset is measured around that subset's own mean."),
                table("Dictionary against baselines (held-out tokens)",
                      ["model", "atoms / directions", "non-zeros per token", "VE"],
                      [[f"K-SVD dictionary ({cfg.coder.upper()})", K, cfg.nnz, ve_ho],
                       ["PCA, centred (training mean + principal directions)", cfg.nnz, cfg.nnz, c["ve_pca_k"]],
                       ["PCA, uncentred (no offset)", cfg.nnz, cfg.nnz, c["ve_pca_k_uncentred"]],
                       [f"random unit-norm dictionary ({cfg.coder.upper()})", K, cfg.nnz, c["ve_random_dict"]]],
                      note=(f"All on the same {Zho.shape[0]} held-out tokens, VE = 1 - ||Z - R||^2 / ||Z - mean Z||^2 "
                            f"about their own mean; PCA fitted on the {Ztr.shape[0]} training tokens. Gain over "
                            f"centred PCA (VE - VE_pca) / (1 - VE_pca) = {fmt(c['ve_gain_over_pca'])}.")),
                table("Coverage of the held-out tokens", ["grouping", "group", "images", "tokens", "VE", "1 - VE"],
                      coverage["rows"],
                      note="Each group's VE is about that group's own mean, from the same codes as the "
                           "held-out VE."),
                table("Relative reconstruction error of held-out tokens",
                      ["tokens", "n", "median", "q90", "q99", "mean"], err_rows),
            ],
            figures=figs,
            method=(
                f"Held-out images: {cfg.holdout_fraction:g} of the pool's images, seeded. VE = 1 - ||Z - R||^2 / "
                f"||Z - mean Z||^2 on the held-out tokens (float64 sums). Baselines on the same tokens: PCA of rank "
                f"k = {cfg.nnz} fitted by an eigendecomposition of the training tokens' scatter matrix, centred "
                f"(R = m + P(z - m), m the training mean; the headline ve_pca_k) and uncentred (R = Pz); a random "
                f"dictionary of K = {K} Gaussian columns normalised to unit length, seeded from the run seed, coded "
                f"by {cfg.coder.upper()} at k = {cfg.nnz}. The gain over PCA is (VE - VE_pca) / (1 - VE_pca), "
                f"undefined when 1 - VE_pca <= 1e-9. Coverage: the held-out VE per domain and per token kind, each "
                f"group about its own mean."),
        )


#: stream tag of the random-dictionary control's seed (independent of the fit's and the hold-out's streams)
_RANDOM_DICT_STREAM = 0x52414E44


def _none_if_nan(v):
    return None if v is None or not np.isfinite(v) else float(v)


def _controls(Ztr, Zho, K: int, cfg: KSVDConfig, seed: int, ve_ho) -> dict[str, float]:
    """The baselines of docs/method.md, "Dictionary against baselines and coverage" (NaN where undefined)."""
    from ..analysis.dictionary_controls import (gain_over_baseline, pca_variance_explained,
                                                random_dictionary_variance_explained)

    if Zho.shape[0] < 2:  # as the held-out VE itself: undefined
        nan = float("nan")
        return {"ve_pca_k": nan, "ve_pca_k_uncentred": nan, "ve_random_dict": nan, "ve_gain_over_pca": nan}
    ve_pca = pca_variance_explained(Ztr, Zho, cfg.nnz, centred=True)
    rseed = int(np.random.SeedSequence([int(seed), _RANDOM_DICT_STREAM]).generate_state(1)[0])
    return {"ve_pca_k": ve_pca,
            "ve_pca_k_uncentred": pca_variance_explained(Ztr, Zho, cfg.nnz, centred=False),
            "ve_random_dict": random_dictionary_variance_explained(Zho, K, cfg.nnz, rseed, cfg.coder),
            "ve_gain_over_pca": gain_over_baseline(ve_ho, ve_pca)}


def _coverage(Zho, err_ho, domain_ho, is_cls_ho, image_ho, domains) -> dict:
    """Held-out VE per domain and per token kind, from the residuals already computed."""
    from ..analysis.dictionary_controls import grouped_variance_explained

    rows = []
    dom_ve, dom_n = grouped_variance_explained(Zho, err_ho, domain_ho, len(domains))
    kind_ve, kind_n = grouped_variance_explained(Zho, err_ho, (~is_cls_ho).astype(np.int64), 2)
    for grouping, names, ids, ve, n in (("domain", list(domains), domain_ho, dom_ve, dom_n),
                                        ("token kind", ["CLS", "patch"], (~is_cls_ho).astype(np.int64),
                                         kind_ve, kind_n)):
        for g, name in enumerate(names):
            v = float(ve[g])
            rows.append([grouping, str(name), int(np.unique(image_ho[ids == g]).size), int(n[g]),
                         v, 1.0 - v])
    finite = dom_ve[np.isfinite(dom_ve)]
    return {"rows": rows, "domain_ve": dom_ve, "ve_min_domain": float(finite.min()) if finite.size else float("nan")}


def _fig_ve_curve(history, ve_ho):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    x = np.arange(1, len(history) + 1)
    ax.plot(x, [h["ve"] for h in history], marker=".", label="batch VE before update")
    ax.plot(x, [h["ve_after"] for h in history], marker=".", alpha=0.6, label="batch VE after update")
    if ve_ho is not None:
        ax.axhline(ve_ho, color="C2", ls=":", lw=1.5, label=f"held-out VE {ve_ho:.3f}")
    epochs = [i + 1 for i in range(1, len(history)) if history[i]["epoch"] != history[i - 1]["epoch"]]
    for e in epochs:
        ax.axvline(e - 0.5, color="0.8", lw=0.8)
    ax.set_xlabel("minibatch")
    ax.set_ylabel("variance explained")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    return fig


def _fig_usage(usage, n_dead):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    bins = min(50, max(5, int(np.sqrt(usage.size))))
    ax.hist(usage, bins=bins, color="C0")
    ax.set_xlabel("tokens using the atom")
    ax.set_ylabel("atoms")
    ax.set_title(f"{usage.size} atoms, {n_dead} unused", fontsize=9)
    return fig


def _fig_errors(rel_err, is_cls, held):
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    data = [(rel_err[held & is_cls], "CLS"), (rel_err[held & ~is_cls], "patch")]
    hi = max([float(np.quantile(e, 0.995)) for e, _ in data if e.size] + [1e-6])
    bins = np.linspace(0, hi, 40)
    for e, name in data:
        if e.size:
            ax.hist(np.clip(e, 0, hi), bins=bins, alpha=0.55, density=True, label=f"{name} (n={e.size})")
    ax.set_xlabel("relative reconstruction error")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    return fig
