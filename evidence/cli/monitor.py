"""``evidence monitor``: export the out-of-model-scope monitor of a bundle and score images with it.

``export BUNDLE --out monitor.json`` reads the bundle's ``ooms.monitor`` item (written
by the ``ooms`` runner) and writes the monitor as a small JSON file: format version,
the sha256 of the model checkpoint and dictionary it belongs to, ``k``, the selected
atoms with their weights ``beta``, the intercept ``b`` and the threshold on ``p_IMS``
that keeps ``--retention`` of the in-scope evaluation samples. A monitor with no selected
atom gives every input the same ``p_IMS`` and flags nothing, so ``export`` refuses to
write one (exit 2) unless ``--allow-empty``.

``score --monitor monitor.json --checkpoint model.pt [--dictionary D] IMAGE...`` runs
the model on each image, codes its pooled summary, prints ``p_IMS`` and, for each
image flagged out of scope, the selected atoms that failed to fire. A monitor is only
used with the checkpoint and dictionary whose sha256 it records; anything else is
refused (exit 2).

Images are model inputs: RGB crops of the model's input size (e.g. the BOGO crops the
pipeline draws). Others are resized to ``S x S`` (``cv2.INTER_AREA``; a non-square
image is stretched) and normalised as the training data was (ImageNet mean and std).
The cue block in the top-left patch is taken as it is in the image; ``--cue L|R|C``
paints it first, as the data pipeline does. The pooled summary leaves the cue patch
out, but the model sees it.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

from ..errors import UserError
from .common import add_trust_args

FORMAT = "evidence-ooms-monitor"
FORMAT_VERSION = 1
_SHA = re.compile(r"^[0-9a-f]{64}$")


def add_commands(subparsers) -> argparse.ArgumentParser:
    """Add the ``monitor`` command (``export``, ``score``) to ``subparsers``."""
    p = subparsers.add_parser("monitor", help="export the out-of-model-scope monitor, score images with it",
                              description="Export the runtime monitor of a bundle's ooms stage, or score images.")
    sub = p.add_subparsers(dest="monitor_command", metavar="{export,score}")
    sub.required = True

    e = sub.add_parser("export", help="write the bundle's monitor as monitor.json",
                       description="Write the ooms.monitor item of a verified bundle as a monitor file.")
    e.add_argument("bundle", type=Path, help="evidence bundle (OUT/bundle of a run with the ooms stage)")
    e.add_argument("--out", type=Path, required=True, metavar="FILE", help="monitor file to write (JSON)")
    e.add_argument("--retention", type=float, default=0.95, metavar="R",
                   help="share of in-scope evaluation samples the threshold keeps (default 0.95)")
    e.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    e.add_argument("--allow-empty", action="store_true",
                   help="write the monitor even when it selects no atom (it then flags no input)")
    e.add_argument("--no-verify", action="store_true",
                   help="export from a bundle whose files do not match its manifest (the file records it)")
    add_trust_args(e)
    e.set_defaults(func=cmd_export)

    s = sub.add_parser("score", help="p_IMS of images, and the atoms that failed to fire",
                       description="Score model-input crops with an exported monitor. Images not of the model's "
                                   "input size are resized to it; the cue block is used as it is unless --cue.")
    s.add_argument("images", nargs="+", type=Path, metavar="IMAGE", help="PNG / JPEG images")
    s.add_argument("--monitor", type=Path, required=True, metavar="FILE", help="monitor.json from 'monitor export'")
    s.add_argument("--checkpoint", type=Path, required=True, metavar="CKPT",
                   help="the model checkpoint the monitor belongs to (model.pt of the training stage)")
    s.add_argument("--dictionary", type=Path, metavar="D",
                   help="the dictionary (dictionary.npy of the ksvd stage; default: the run folder's, next to "
                        "CKPT's stage folder)")
    s.add_argument("--cue", choices=("L", "R", "C"), help="paint this cue block before scoring")
    s.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto (default cpu)")
    s.add_argument("--batch-size", type=int, default=32, metavar="N", help="images per forward pass")
    s.add_argument("--json", action="store_true", help="print one JSON document instead of text lines")
    s.set_defaults(func=cmd_score)
    return p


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


def monitor_from_item(item: dict, retention: float, where: str = "ooms.monitor") -> dict:
    """The monitor document (see :func:`load_monitor`) from an ``ooms.monitor`` item, at ``retention``."""
    from ..analysis.monitor_score import threshold_from_counts
    from ..runners.ooms import ATOMS_TABLE, CALIBRATION_TABLE, CHECKPOINT_INPUT, DICTIONARY_INPUT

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
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "model_checkpoint_sha256": hashes[CHECKPOINT_INPUT], "dictionary_sha256": hashes[DICTIONARY_INPUT],
        "k": int(_metric(item, "k", where)), "n_atoms": int(_metric(item, "n_atoms", where)),
        "coder": _coder(item, where),
        "atoms": [int(r[0]) for r in rows], "beta": [float(r[1]) for r in rows],
        "b": float(_metric(item, "b", where)),
        "retention": float(retention), "threshold": float(thr),
        "lambda": float(_metric(item, "lambda", where)),
        "lambda_per_sample": float(_metric(item, "lambda_per_sample", where)),
        "input": {"normalization": "imagenet", "cue_patch": 0},
    }
    _check_monitor(doc, where)
    return doc


def _coder(item: dict, where: str) -> str:
    from ..runners.ooms import SETTINGS_TABLE

    settings = dict((r[0], r[1]) for r in _table(item, SETTINGS_TABLE, ["setting", "value"], where))
    if settings.get("coder") not in ("mp", "omp"):
        raise UserError(f"{where}: table {SETTINGS_TABLE!r}: coder: expected 'mp' or 'omp', got "
                        f"{settings.get('coder')!r}")
    return settings["coder"]


def cmd_export(a) -> int:
    from ..bundle.trust import open_bundle
    from ..fsutil import write_text_atomic
    from ..runners.ooms import MONITOR_ITEM
    from .common import check_output_path, refuse_inside_bundle, trust_of

    check_output_path(a.out, "--out", want_dir=False)
    refuse_inside_bundle(a.out, a.bundle)
    if a.out.exists() and not a.force:
        raise UserError(f"--out {a.out}: exists; pass --force to overwrite it")
    checked = open_bundle(a.bundle, action="export a monitor from", no_verify=a.no_verify, trust=trust_of(a))
    bundle, problems = checked.bundle, checked.problems
    item = bundle.items.get(MONITOR_ITEM)
    if item is None:
        raise UserError(f"{a.bundle}: has no {MONITOR_ITEM} item; run the 'ooms' stage (run.stages) to make one")
    where = f"{a.bundle}/items/{MONITOR_ITEM}.json"
    doc = monitor_from_item(item, a.retention, where)
    if not doc["atoms"] and not a.allow_empty:
        raise UserError(
            f"{where}: the monitor selects no atom at the reference lambda = {doc['lambda']:g} (summed BCE; "
            f"{doc['lambda_per_sample']:.4g} per training sample): it would give every input the same p_IMS and "
            f"flag none, so it is not written. Lower the penalty (ooms.lambda_ref, or ooms.lambda_ref_per_sample; "
            f"the ooms.frontier item's lambda sweep shows where atoms enter) and re-run the ooms stage, or pass "
            f"--allow-empty to write it anyway")
    doc["source"] = {"bundle_id": bundle.manifest.get("bundle_id"), "item": MONITOR_ITEM,
                     "config_sha256": item["provenance"].get("config_sha256"), "verified": not problems,
                     "signature": checked.signature.state, "signer": checked.signature.fingerprint,
                     "signer_trusted": checked.signature.trusted_by is not None}
    write_text_atomic(a.out, json.dumps(doc, indent=2, sort_keys=True) + "\n")
    print(f"{a.out}: {len(doc['atoms'])} atom(s), b = {doc['b']:.6g}, threshold p_IMS < {doc['threshold']:.6g} "
          f"flags out of scope (keeps {doc['retention']:.0%} of in-scope evaluation samples)")
    if not doc["atoms"]:
        print(f"{a.out}: written with --allow-empty: the monitor has no atom, every input gets the same p_IMS "
              f"and none is flagged", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- load and check


def _check_monitor(doc, where: str) -> None:
    def bad(field, want):
        raise UserError(f"{where}: {field}: expected {want}, got {doc.get(field)!r}" if isinstance(doc, dict)
                        else f"{where}: expected a JSON object, got {type(doc).__name__}")

    if not isinstance(doc, dict):
        bad("", "")
    if doc.get("format") != FORMAT:
        bad("format", repr(FORMAT))
    if doc.get("format_version") != FORMAT_VERSION:
        bad("format_version", f"{FORMAT_VERSION} (this tool reads no other)")
    for key in ("model_checkpoint_sha256", "dictionary_sha256"):
        if not isinstance(doc.get(key), str) or not _SHA.match(doc[key]):
            bad(key, "a sha256 (64 lowercase hex digits)")

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    def is_num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if not is_int(doc.get("n_atoms")) or doc["n_atoms"] < 1:
        bad("n_atoms", "an integer >= 1")
    if not is_int(doc.get("k")) or not 1 <= doc["k"] <= doc["n_atoms"]:
        bad("k", f"an integer in [1, n_atoms = {doc['n_atoms']}]")
    if doc.get("coder") not in ("mp", "omp"):
        bad("coder", "'mp' or 'omp'")
    atoms, beta = doc.get("atoms"), doc.get("beta")
    if not isinstance(atoms, list) or not all(is_int(j) and 0 <= j < doc["n_atoms"] for j in atoms) \
            or len(set(atoms)) != len(atoms):
        bad("atoms", f"a list of distinct atom indices in [0, {doc['n_atoms']})")
    if not isinstance(beta, list) or len(beta) != len(atoms) or not all(is_num(v) and v >= 0 for v in beta):
        bad("beta", f"a list of {len(atoms)} finite weights >= 0, one per atom")
    if not is_num(doc.get("b")) or doc["b"] > 0:
        bad("b", "a finite intercept <= 0")
    if not is_num(doc.get("retention")) or not 0 < doc["retention"] < 1:
        bad("retention", "a share strictly between 0 and 1")
    if not is_num(doc.get("threshold")) or not 0 <= doc["threshold"] <= 1:
        bad("threshold", "a p_IMS threshold in [0, 1]")


def load_monitor(path: Path) -> dict:
    """Read and check a monitor file; UserError names the file and the field.

    Fields: ``format``, ``format_version`` (1), ``model_checkpoint_sha256``,
    ``dictionary_sha256``, ``k``, ``n_atoms``, ``coder``, ``atoms`` [m], ``beta`` [m],
    ``b``, ``retention``, ``threshold`` (flag when ``p_IMS < threshold``), ``lambda``,
    ``lambda_per_sample``, ``input``, ``source``.
    """
    from ..fsutil import load_json

    doc = load_json(path)
    _check_monitor(doc, str(path))
    return doc


def _check_hash(path: Path, want: str, what: str, flag: str, monitor: Path) -> None:
    from ..fsutil import sha256_file

    if not path.is_file():
        raise UserError(f"{flag} {path}: not found")
    got = sha256_file(path)
    if got != want:
        raise UserError(f"{flag} {path}: sha256 {got[:16]}... is not the {what} the monitor {monitor} was fitted "
                        f"with ({want[:16]}...); use the {what} of the run the monitor was exported from")


# ----------------------------------------------------------------------------- score


def _load_image(path: Path, size: int, cue: str | None, patch: int) -> np.ndarray:
    """An image file as a model input: header checked before decoding (:mod:`evidence.data.imageio`)."""
    import cv2

    from ..data.crops import paint_cue
    from ..data.imageio import read_image_file

    img = read_image_file(path)
    if img.shape[:2] != (size, size):
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    if cue:
        paint_cue(img, cue, patch)
    return img


def score_images(doc: dict, model, D: np.ndarray, crops: list[np.ndarray], device: str = "cpu",
                 batch_size: int = 32) -> list[dict]:
    """Score RGB uint8 model-input crops [S, S, 3] with monitor ``doc``: one record per crop.

    Each record: ``p_ims``, ``flagged`` (``p_ims < threshold``), ``fired`` and
    ``failed`` (the selected atoms that did / did not fire, in monitor order).
    """
    import torch

    from ..analysis.monitor_score import failed_atoms, p_ims, support_from_codes
    from ..data.dataset import normalize
    from ..runners.ooms import forward_features

    atoms, beta = np.array(doc["atoms"], dtype=np.int64), np.array(doc["beta"], dtype=np.float64)
    out = []
    for st in range(0, len(crops), max(1, batch_size)):
        x = torch.from_numpy(np.stack([normalize(c) for c in crops[st:st + batch_size]])).to(device)
        _, idx, val, _ = forward_features(model, x, D, doc["k"], doc["coder"])
        A = support_from_codes(idx, val, doc["n_atoms"])
        for a, p in zip(A, p_ims(A, atoms, beta, doc["b"])):
            failed = failed_atoms(a, atoms)
            out.append({"p_ims": float(p), "flagged": bool(p < doc["threshold"]),
                        "fired": [int(j) for j in atoms if a[j]], "failed": [int(j) for j in failed]})
    return out


def cmd_score(a) -> int:
    from ..artifacts.dictionary import FILENAME as DICT_FILE
    from ..artifacts.dictionary import read_dictionary
    from ..data.imageio import check_image_file
    from ..devices import resolve_device
    from ..model import load_trained

    device = resolve_device(a.device, "--device")  # before the checkpoint, so CUDA is not blamed on it
    doc = load_monitor(a.monitor)
    for p in a.images:  # every image's header (format, size, pixel cap) before the checkpoint is read
        check_image_file(p)
    _check_hash(a.checkpoint, doc["model_checkpoint_sha256"], "model checkpoint", "--checkpoint", a.monitor)
    dictionary = a.dictionary
    if dictionary is None:
        # a run folder: OUT/stages/training/model.pt next to OUT/stages/ksvd/dictionary.npy
        dictionary = a.checkpoint.absolute().parent.parent / "ksvd" / DICT_FILE
        if not dictionary.is_file():
            raise UserError(f"--dictionary: not given and {dictionary} does not exist; pass the ksvd stage's "
                            f"{DICT_FILE} the monitor was fitted with")
    _check_hash(dictionary, doc["dictionary_sha256"], "dictionary", "--dictionary", a.monitor)
    if a.batch_size < 1:
        raise UserError(f"--batch-size: expected an integer >= 1, got {a.batch_size}")
    model, mc = load_trained(a.checkpoint, map_location=device)
    model.to(device)
    D = read_dictionary(dictionary)
    if D.shape[1] != doc["n_atoms"]:
        raise UserError(f"{dictionary}: {D.shape[1]} atoms, the monitor {a.monitor} expects {doc['n_atoms']}")
    bb = mc.get("backbone", {})
    size, patch = int(bb.get("img_size", 0)), int(bb.get("patch_size", 0))
    if size < 1 or patch < 1:
        raise UserError(f"{a.checkpoint}: model_config.backbone lacks img_size / patch_size")
    crops = [_load_image(p, size, a.cue, patch) for p in a.images]
    records = score_images(doc, model, D, crops, device, a.batch_size)
    if a.json:
        json.dump({"monitor": str(a.monitor), "threshold": doc["threshold"], "retention": doc["retention"],
                   "n_selected": len(doc["atoms"]),
                   "images": [{"image": str(p), **r} for p, r in zip(a.images, records)]},
                  sys.stdout, indent=2)
        print()
        return 0
    n_sel = len(doc["atoms"])
    for p, r in zip(a.images, records):
        line = f"{p}  p_IMS={r['p_ims']:.4f}  "
        if not r["flagged"]:
            line += "in scope"
        elif n_sel == 0:
            line += "OUT OF SCOPE (the monitor has no atoms: every input gets the same p_IMS)"
        else:
            line += (f"OUT OF SCOPE  failed to fire: {', '.join(map(str, r['failed'])) or 'none'} "
                     f"({len(r['failed'])} of {n_sel} selected atoms)")
        print(line)
    flagged = sum(r["flagged"] for r in records)
    print(f"{flagged} of {len(records)} image(s) flagged out of scope (p_IMS < {doc['threshold']:.6g})",
          file=sys.stderr)
    return 0
