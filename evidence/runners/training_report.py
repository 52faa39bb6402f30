"""The items of the ``training`` stage: accuracy (Table I), learning curve, per domain, model, configuration.

:func:`emit_items` turns a :class:`~evidence.runners.training_run.TrainingResult` into the
five evidence items with their tables and figures (:func:`curve_figure`, :func:`cdf_figure`).
Errors are in crop pixels; the method texts are built from the settings that ran.
"""

from __future__ import annotations

import numpy as np

from ..fsutil import dumps_json
from .base import metric, pyplot, table
from .training_run import TrainingResult

#: columns of the per-domain error tables (test and train), in :func:`_domain_rows` order
_DOMAIN_COLUMNS = ("domain", "samples", "MAE px", "median px", "p90 px")


def _domain_rows(per_domain: list[dict]) -> list[list]:
    """Rows of a per-domain error table: domain, samples scored, MAE, median and p90 in crop px."""
    return [[r["domain"], r["n_samples_scored"], r["mae_px"], r["median_px"], r["p90_px"]] for r in per_domain]


def curve_figure(history: list[dict]):
    """Train loss and learning-curve errors per epoch."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ep = [h["epoch"] for h in history]
    ax.plot(ep, [h["loss"] for h in history], color="C0", label="train Huber loss")
    ax.set_xlabel("epoch")
    ax.set_ylabel("train loss (normalised units)", color="C0")
    ax.set_yscale("log")
    if history and "curve_mae_px" in history[0]:
        ax2 = ax.twinx()
        ax2.plot(ep, [h["curve_mae_px"] for h in history], color="C1", label="test-subset MAE")
        ax2.plot(ep, [h["curve_median_px"] for h in history], color="C2", label="test-subset median")
        ax2.set_ylabel("error (crop px)")
        ax2.legend(loc="upper right", fontsize=8)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def cdf_figure(ev: dict):
    """Empirical CDF of the per-sample mean keypoint error (test, train, mean-predictor baseline)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for key, label, style in (("test_sample_err", "test", "-"), ("train_sample_err", "train", "--"),
                              ("baseline_test_sample_err", "mean predictor (test)", ":")):
        e = np.sort(np.asarray(ev[key]))
        if e.size:
            ax.step(e, np.arange(1, e.size + 1) / e.size, where="post", linestyle=style, label=label)
    ax.set_xlabel("per-sample mean keypoint error (crop px)")
    ax.set_ylabel("fraction of samples")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def emit_items(ctx, res: TrainingResult, started: str | None = None) -> None:
    """The five training evidence items."""
    ev, desc, mc = res.evaluation, res.description, res.model_config
    tr, te, bt = ev["train"], ev["test"], ev["baseline_test"]
    ratio = ev["median_ratio_to_baseline"]
    S = ev["images_px"]
    origin = ("trained in this run" if res.trained
              else f"supplied checkpoint {res.source_checkpoint} (training skipped)")
    init = f"DINOv2 weights from {mc['pretrained']}" if mc.get("pretrained") else "random init (scratch)"

    ctx.emit(
        id="training.accuracy", title="Keypoint accuracy (Table I layout)",
        summary=(f"Test MAE {te['mae_px']:.2f} px, median {te['median_px']:.2f} px over "
                 f"{te['n_samples_scored']} test crops of {S}x{S} px (train, {tr['n_samples_scored']} crops: "
                 f"{tr['mae_px']:.2f} / {tr['median_px']:.2f} px). Always predicting the mean training "
                 f"keypoints gives a test median of {bt['median_px']:.2f} px; the model's median is "
                 f"{ratio:.1%} of it. Model: {origin}, {init}."),
        objectives=["LM-05", "LM-09"], started=started,
        metrics={
            "test_mae_px": metric(te["mae_px"], "px", False, "mean Euclidean error over visible test keypoints"),
            "test_median_px": metric(te["median_px"], "px", False,
                                     "median over test samples of the mean visible-keypoint error"),
            "train_mae_px": metric(tr["mae_px"], "px", False),
            "train_median_px": metric(tr["median_px"], "px", False),
            "baseline_test_mae_px": metric(bt["mae_px"], "px", False, "mean-predictor baseline, test MAE"),
            "baseline_test_median_px": metric(bt["median_px"], "px", False, "mean-predictor baseline, test median"),
            "median_ratio_to_baseline": metric(ratio, "", False, "test median / baseline test median"),
            "test_p90_px": metric(te["p90_px"], "px", False, "90th percentile of per-sample error (test)"),
            "n_test_samples": metric(te["n_samples_scored"], "samples"),
            "n_train_samples": metric(tr["n_samples_scored"], "samples"),
        },
        tables=[
            table("Table I: keypoint error in crop pixels", ["Model", "Train MAE", "Train median",
                                                              "Test MAE", "Test median"],
                  [[f"ViT-{desc['embed_dim']}/{desc['patch_px']} ({'pretrained' if mc.get('pretrained') else 'scratch'})",
                    tr["mae_px"], tr["median_px"], te["mae_px"], te["median_px"]],
                   ["mean predictor (baseline)", ev["baseline_train"]["mae_px"], ev["baseline_train"]["median_px"],
                    bt["mae_px"], bt["median_px"]]],
                  note="MAE = mean over all visible keypoints; median = median over samples of the "
                       "per-sample mean visible-keypoint error (docs/method.md, Training and accuracy metrics)."),
            table("Error percentiles (per-sample mean error, px)", ["split", "p50", "p75", "p90", "p95", "p99"],
                  [[name, d["p50_px"], d["p75_px"], d["p90_px"], d["p95_px"], d["p99_px"]]
                   for name, d in (("train", tr), ("test", te), ("baseline (test)", bt))]),
        ],
        figures=[ctx.save_figure(cdf_figure(ev), "training_error_cdf.svg",
                                 "Empirical CDF of the per-sample mean keypoint error (crop px).")],
    )

    if res.history:
        h = res.history
        curve_metrics = {"final_train_loss": metric(h[-1]["loss"], "", False),
                         "epochs": metric(len(h), "epochs"),
                         "train_seconds": metric(res.seconds_train, "s", False),
                         "images_per_s": metric(float(np.mean([e["images_per_s"] for e in h])), "img/s", True)}
        if "curve_mae_px" in h[-1]:
            curve_metrics["final_curve_mae_px"] = metric(h[-1]["curve_mae_px"], "px", False)
        cols = ["epoch", "loss", "lr", "images/s"] + (["subset MAE px", "subset median px"]
                                                       if "curve_mae_px" in h[0] else [])
        rows = [[e["epoch"], e["loss"], e["lr"], e["images_per_s"]]
                + ([e["curve_mae_px"], e["curve_median_px"]] if "curve_mae_px" in e else []) for e in h]
        ctx.emit(id="training.curve", title="Learning curve",
                 summary=(f"{len(h)} epochs in {res.seconds_train:.0f} s on {res.device}; train loss "
                          f"{h[0]['loss']:.4g} -> {h[-1]['loss']:.4g}. The per-epoch test-subset error is "
                          f"monitoring only; no model selection uses it (the final epoch is kept)."),
                 objectives=["LM-05"], started=started, metrics=curve_metrics,
                 tables=[table("Per-epoch history", cols, rows)],
                 figures=[ctx.save_figure(curve_figure(h), "training_curve.svg",
                                          "Train loss (left) and test-subset keypoint error (right) per epoch.")])
    else:
        ctx.emit(id="training.curve", title="Learning curve",
                 summary=f"No learning curve: the model is a {origin}; its training history is not part of "
                         f"this run.", objectives=["LM-05"], started=started)

    pd_rows = _domain_rows(ev["per_domain"])
    worst = max(ev["per_domain"], key=lambda r: (r["median_px"] if np.isfinite(r["median_px"]) else -1),
                default=None)
    ctx.emit(
        id="training.per_domain", title="Keypoint error per visual domain (test)",
        summary=(f"Test error per domain over {len(pd_rows)} domain(s)"
                 + (f"; worst median {worst['median_px']:.2f} px on {worst['domain']}." if worst else ".")),
        objectives=["LM-09"], started=started,
        metrics={f"median_px_{r['domain']}": metric(r["median_px"], "px", False) for r in ev["per_domain"]
                 if str(r["domain"]).replace("_", "").isalnum() and str(r["domain"]).islower()},
        tables=[table("Test error by domain", _DOMAIN_COLUMNS, pd_rows),
                table("Train error by domain", _DOMAIN_COLUMNS, _domain_rows(ev["per_domain_train"]))],
    )

    p = desc["params"]
    b = mc["backbone"]
    ctx.emit(
        id="training.model", title="Model description",
        summary=(f"{desc['backbone']}; input {desc['input_px']} px -> {desc['grid']}x{desc['grid']} = "
                 f"{desc['n_patches']} patch tokens of width {desc['embed_dim']}; {desc['head']} "
                 f"(alpha = softmax over patches of W z_p; keypoint = alpha-weighted patch centres). "
                 f"{p['total']:,} parameters ({p['backbone']:,} backbone, {p['head']:,} head). {init}."),
        objectives=["LM-01", "LM-15"], started=started,
        metrics={"params_total": metric(p["total"], "parameters"), "params_backbone": metric(p["backbone"], "parameters"),
                 "params_head": metric(p["head"], "parameters"), "embed_dim": metric(desc["embed_dim"], ""),
                 "n_patches": metric(desc["n_patches"], "tokens")},
        tables=[table("Architecture", ["property", "value"], [
            ["backbone", "ViT, DINOv2 layout (pre-norm blocks, LayerScale, LayerNorm eps 1e-6)"],
            ["input", f"{desc['input_px']} x {desc['input_px']} px RGB crop"],
            ["patch size", desc["patch_px"]], ["patch grid", f"{desc['grid']} x {desc['grid']}"],
            ["width d", desc["embed_dim"]], ["depth", desc["depth"]], ["heads", desc["num_heads"]],
            ["MLP hidden", desc["mlp_hidden"]], ["register tokens", desc["register_tokens"]],
            ["position embedding", f"learned, stored {b['pos_grid']}x{b['pos_grid']}, bicubic interpolation "
                                   f"(offset {b['interpolate_offset']}, antialias {b['interpolate_antialias']})"],
            ["head", f"soft-argmax, W {desc['head_shape'][0]} x {desc['head_shape'][1]}, no bias"],
            ["parameters (backbone / head / total)", f"{p['backbone']} / {p['head']} / {p['total']}"],
            ["initialisation", init],
            ["weights", origin],
        ])],
    )

    s = res.settings
    ctx.emit(
        id="training.config", title="Training configuration",
        summary=(f"Huber loss (delta {s['huber_delta'] * S:.1f} px = {s['huber_delta']:.4f} normalised) on visible "
                 f"keypoints; AdamW (weight decay {s['weight_decay']:g}, matrices only), lr {s['lr']:g}, backbone "
                 f"x{s['backbone_lr_mult']:g}; {s['warmup_epochs']:g} warmup epochs then cosine over "
                 f"{s['epochs']} epochs; grad-norm clip {s['grad_clip']:g}; batch {s['batch_size']}; seed "
                 f"{s['seed']}; device {res.device}" + ("" if res.trained else "; NOT used: training was skipped")
                 + "."),
        objectives=["LM-02"], started=started,
        metrics={"epochs": metric(s["epochs"], "epochs"), "lr": metric(s["lr"], ""),
                 "batch_size": metric(s["batch_size"], "images")},
        tables=[table("Hyper-parameters", ["parameter", "value"],
                      [[k, v if isinstance(v, (int, float, str, bool)) else str(v)] for k, v in sorted(s.items())]
                      + [["device", res.device], ["train seconds", res.seconds_train],
                         ["stage seconds", res.seconds_total]])],
        text=dumps_json({"model_config": mc, "settings": s}),
    )
