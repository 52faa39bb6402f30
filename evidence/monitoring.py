"""The exported out-of-model-scope monitor at work: a bundle's ``ooms.monitor`` item to a monitor, images to p_IMS.

Export: :func:`export_monitor` takes a verified bundle (``evidence.bundle.trust.open_bundle``)
and builds the :class:`evidence.artifacts.monitor.Monitor` of its ``ooms.monitor`` item
(written by the ``ooms`` runner): the selected atoms and weights, the intercept, the
threshold on ``p_IMS`` that keeps a given share of the in-scope evaluation samples
(from the item's calibration table) and the sha256 of the checkpoint and dictionary it
belongs to. A monitor with no selected atom gives every input the same ``p_IMS`` and
flags nothing, so it is refused unless asked for.

Scoring: :func:`score_image_files` checks every image's header, then that the checkpoint
and dictionary are the ones the monitor records, then runs the model on each image
(:func:`evidence.analysis.monitor_features.forward_features`, the runner's own code),
codes its pooled summary and scores the binary support
(:mod:`evidence.analysis.monitor_score`). Images are model inputs: RGB crops of the
model's input size; others are resized to ``S x S`` (``cv2.INTER_AREA``; a non-square
image is stretched) and normalised as the training data was (ImageNet mean and std). The
cue block in the top-left patch is taken as it is unless a cue is given to paint.

The file format itself belongs to :mod:`evidence.artifacts.monitor`; the command line to
:mod:`evidence.cli.monitor`.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .artifacts.monitor import DEFAULT_INPUT, Monitor, check_monitor
from .errors import UserError

_SHA = re.compile(r"^[0-9a-f]{64}$")


# ----------------------------------------------------------------------------- export


def _table(item: dict, title: str, columns: list[str], where: str) -> list[list]:
    for t in item.get("tables", []):
        if t.get("title") == title:
            if t.get("columns") != columns:
                raise UserError(f"{where}: table {title!r}: expected columns {columns}, got {t.get('columns')}")
            return t["rows"]
    raise UserError(f"{where}: has no table {title!r}; was it written by the ooms runner?")


def _metric(item: dict, name: str, where: str) -> float:
    v = item.get("metrics", {}).get(name, {}).get("value")
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise UserError(f"{where}: metrics.{name}: expected a number, got {v!r}")
    return v


def _coder(item: dict, where: str) -> str:
    from .runners.ooms import SETTINGS_TABLE

    settings = dict((r[0], r[1]) for r in _table(item, SETTINGS_TABLE, ["setting", "value"], where))
    if settings.get("coder") not in ("mp", "omp"):
        raise UserError(f"{where}: table {SETTINGS_TABLE!r}: coder: expected 'mp' or 'omp', got "
                        f"{settings.get('coder')!r}")
    return settings["coder"]


def monitor_from_item(item: dict, retention: float, where: str = "ooms.monitor") -> Monitor:
    """The monitor of an ``ooms.monitor`` item (a dict as the bundle holds it), its threshold at ``retention``.

    ``retention``: share in (0, 1) of the in-scope evaluation samples the threshold keeps.
    UserError names ``where`` and the table, metric or field that is missing or wrong.
    """
    from .analysis.monitor_score import threshold_from_counts
    from .runners.ooms import ATOMS_TABLE, CALIBRATION_TABLE, CHECKPOINT_INPUT, DICTIONARY_INPUT

    if not 0 < retention < 1:
        raise UserError(f"--retention: expected a share strictly between 0 and 1, got {retention}")
    rows = _table(item, ATOMS_TABLE, ["atom", "beta"], where)
    calib = _table(item, CALIBRATION_TABLE, ["p_IMS", "in-scope samples"], where)
    if not calib:
        raise UserError(f"{where}: table {CALIBRATION_TABLE!r} is empty; the threshold needs in-scope scores")
    inputs = item.get("provenance", {}).get("inputs", {})
    hashes = {}
    for key in (CHECKPOINT_INPUT, DICTIONARY_INPUT):
        h = inputs.get(key)
        if not isinstance(h, str) or not _SHA.match(h):
            raise UserError(f"{where}: provenance.inputs.{key}: expected a sha256 (64 hex digits), got {h!r}")
        hashes[key] = h
    thr = threshold_from_counts([r[0] for r in calib], np.array([r[1] for r in calib], dtype=np.int64), retention)
    mon = Monitor(
        model_checkpoint_sha256=hashes[CHECKPOINT_INPUT], dictionary_sha256=hashes[DICTIONARY_INPUT],
        k=int(_metric(item, "k", where)), n_atoms=int(_metric(item, "n_atoms", where)), coder=_coder(item, where),
        atoms=tuple(int(r[0]) for r in rows), beta=tuple(float(r[1]) for r in rows),
        b=float(_metric(item, "b", where)), retention=float(retention), threshold=float(thr),
        lam=float(_metric(item, "lambda", where)),
        lambda_per_sample=float(_metric(item, "lambda_per_sample", where)), input=dict(DEFAULT_INPUT))
    check_monitor(mon, where)
    return mon


def export_monitor(checked, bundle_path: Path, retention: float, allow_empty: bool = False) -> Monitor:
    """The monitor of the ``ooms.monitor`` item of ``checked`` (a ``CheckedBundle`` of ``bundle_path``).

    Its ``source`` records the bundle id, the item, the run's config sha256, whether the
    bundle's files matched its manifest and its signature state. A monitor with no atom
    is refused (UserError) unless ``allow_empty``.
    """
    from .runners.ooms import MONITOR_ITEM

    bundle, problems = checked.bundle, checked.problems
    item = bundle.items.get(MONITOR_ITEM)
    if item is None:
        raise UserError(f"{bundle_path}: has no {MONITOR_ITEM} item; run the 'ooms' stage (run.stages) to make one")
    where = f"{bundle_path}/items/{MONITOR_ITEM}.json"
    mon = monitor_from_item(item, retention, where)
    if not mon.atoms and not allow_empty:
        raise UserError(
            f"{where}: the monitor selects no atom at the reference lambda = {mon.lam:g} (summed BCE; "
            f"{mon.lambda_per_sample:.4g} per training sample): it would give every input the same p_IMS and "
            f"flag none, so it is not written. Lower the penalty (ooms.lambda_ref, or ooms.lambda_ref_per_sample; "
            f"the ooms.frontier item's lambda sweep shows where atoms enter) and re-run the ooms stage, or pass "
            f"--allow-empty to write it anyway")
    return replace(mon, source={
        "bundle_id": bundle.manifest.get("bundle_id"), "item": MONITOR_ITEM,
        "config_sha256": item["provenance"].get("config_sha256"), "verified": not problems,
        "signature": checked.signature.state, "signer": checked.signature.fingerprint,
        "signer_trusted": checked.signature.trusted_by is not None})


# ----------------------------------------------------------------------------- score


def check_binding(path: Path, want: str, what: str, flag: str, monitor_path: Path) -> None:
    """Refuse ``path`` (named ``flag``) unless its sha256 is ``want``, the ``what`` the monitor records."""
    from .fsutil import sha256_file

    if not path.is_file():
        raise UserError(f"{flag} {path}: not found")
    got = sha256_file(path)
    if got != want:
        raise UserError(f"{flag} {path}: sha256 {got[:16]}... is not the {what} the monitor {monitor_path} was "
                        f"fitted with ({want[:16]}...); use the {what} of the run the monitor was exported from")


def load_image(path: Path, size: int, cue: str | None, patch: int) -> np.ndarray:
    """An image file as a model input, RGB uint8 [size, size, 3]: header checked before decoding
    (:mod:`evidence.data.imageio`), resized if need be, the ``cue`` block (``patch`` pixels) painted if given."""
    import cv2

    from .data.crops import paint_cue
    from .data.imageio import read_image_file

    img = read_image_file(path)
    if img.shape[:2] != (size, size):
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    if cue:
        paint_cue(img, cue, patch)
    return img


def score_crops(monitor: Monitor, model, D: np.ndarray, crops: Sequence[np.ndarray], device: str = "cpu",
                batch_size: int = 32) -> list[dict]:
    """Score RGB uint8 model-input crops [S, S, 3] with ``monitor``: one record per crop.

    ``D`` [d, K] the dictionary. Each record: ``p_ims`` (probability in scope),
    ``flagged`` (``p_ims < threshold``), ``fired`` and ``failed`` (the selected atoms
    that did / did not fire, in monitor order).
    """
    import torch

    from .analysis.monitor_features import forward_features
    from .analysis.monitor_score import failed_atoms, p_ims, support_from_codes
    from .data.dataset import normalize

    atoms, beta = monitor.atom_array(), monitor.beta_array()
    out = []
    for st in range(0, len(crops), max(1, batch_size)):
        x = torch.from_numpy(np.stack([normalize(c) for c in crops[st:st + batch_size]])).to(device)
        _, idx, val, _ = forward_features(model, x, D, monitor.k, monitor.coder)
        A = support_from_codes(idx, val, monitor.n_atoms)
        for a, p in zip(A, p_ims(A, atoms, beta, monitor.b)):
            failed = failed_atoms(a, atoms)
            out.append({"p_ims": float(p), "flagged": bool(p < monitor.threshold),
                        "fired": [int(j) for j in atoms if a[j]], "failed": [int(j) for j in failed]})
    return out


def score_image_files(monitor: Monitor, monitor_path: Path, images: Sequence[Path], checkpoint: Path,
                      dictionary: Path | None = None, cue: str | None = None, device: str = "cpu",
                      batch_size: int = 32) -> list[dict]:
    """Score image files with ``monitor`` (read from ``monitor_path``): one :func:`score_crops` record per image.

    Cheap checks come first, so a bad input is named before a checkpoint is read: every
    image's header (format, size, pixel cap), then the sha256 of ``checkpoint`` and of
    ``dictionary`` (default: a run folder's ``stages/ksvd/dictionary.npy`` beside the
    checkpoint's stage folder) against those the monitor records. ``device`` a resolved
    torch device string.
    """
    from .artifacts.dictionary import FILENAME as DICT_FILE
    from .artifacts.dictionary import read_dictionary
    from .data.imageio import check_image_file
    from .artifacts.checkpoint import read_model

    for p in images:
        check_image_file(p)
    check_binding(checkpoint, monitor.model_checkpoint_sha256, "model checkpoint", "--checkpoint", monitor_path)
    if dictionary is None:
        # a run folder: OUT/stages/training/model.pt next to OUT/stages/ksvd/dictionary.npy
        dictionary = checkpoint.absolute().parent.parent / "ksvd" / DICT_FILE
        if not dictionary.is_file():
            raise UserError(f"--dictionary: not given and {dictionary} does not exist; pass the ksvd stage's "
                            f"{DICT_FILE} the monitor was fitted with")
    check_binding(dictionary, monitor.dictionary_sha256, "dictionary", "--dictionary", monitor_path)
    if batch_size < 1:
        raise UserError(f"--batch-size: expected an integer >= 1, got {batch_size}")
    model, mc = read_model(checkpoint, device)
    D = read_dictionary(dictionary)
    if D.shape[1] != monitor.n_atoms:
        raise UserError(f"{dictionary}: {D.shape[1]} atoms, the monitor {monitor_path} expects {monitor.n_atoms}")
    bb = mc.get("backbone", {})
    size, patch = int(bb.get("img_size", 0)), int(bb.get("patch_size", 0))
    if size < 1 or patch < 1:
        raise UserError(f"{checkpoint}: model_config.backbone lacks img_size / patch_size")
    crops = [load_image(p, size, cue, patch) for p in images]
    return score_crops(monitor, model, D, crops, device, batch_size)
