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

This module parses, calls and prints: the file format (its schema and checks) is
:mod:`evidence.artifacts.monitor`, export and scoring are :mod:`evidence.monitoring`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .common import add_trust_args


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


def cmd_export(a) -> int:
    from ..artifacts.monitor import write_monitor
    from ..bundle.trust import open_bundle
    from ..monitoring import export_monitor
    from .common import check_file_output, trust_of

    check_file_output(a.out, a.bundle, a.force)
    checked = open_bundle(a.bundle, action="export a monitor from", no_verify=a.no_verify, trust=trust_of(a))
    mon = export_monitor(checked, a.bundle, a.retention, allow_empty=a.allow_empty)
    write_monitor(a.out, mon)
    print(f"{a.out}: {mon.n_selected} atom(s), b = {mon.b:.6g}, threshold p_IMS < {mon.threshold:.6g} "
          f"flags out of scope (keeps {mon.retention:.0%} of in-scope evaluation samples)")
    if not mon.atoms:
        print(f"{a.out}: written with --allow-empty: the monitor has no atom, every input gets the same p_IMS "
              f"and none is flagged", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- score


def cmd_score(a) -> int:
    from ..artifacts.monitor import read_monitor
    from ..devices import resolve_device
    from ..monitoring import score_image_files

    device = resolve_device(a.device, "--device")  # before the checkpoint, so CUDA is not blamed on it
    mon = read_monitor(a.monitor)
    records = score_image_files(mon, a.monitor, a.images, a.checkpoint, a.dictionary, a.cue, device, a.batch_size)
    if a.json:
        json.dump({"monitor": str(a.monitor), "threshold": mon.threshold, "retention": mon.retention,
                   "n_selected": mon.n_selected,
                   "images": [{"image": str(p), **r} for p, r in zip(a.images, records)]},
                  sys.stdout, indent=2)
        print()
        return 0
    n_sel = mon.n_selected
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
    print(f"{flagged} of {len(records)} image(s) flagged out of scope (p_IMS < {mon.threshold:.6g})",
          file=sys.stderr)
    return 0
