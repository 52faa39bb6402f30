"""The one place that turns a requested device (``run.device``, ``--device``) into a device.

Every command that takes a device resolves it here first, before any checkpoint or data is
read, so a missing GPU is reported as such and never as a damaged checkpoint (torch refuses
to map a checkpoint onto CUDA when there is none). torch is imported only when called.
"""

from __future__ import annotations

import re

from .errors import UserError

_CUDA = re.compile(r"^cuda(?::(\d+))?$")


def resolve_device(requested: str, option: str = "run.device") -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cpu``, ``cuda`` and ``cuda:N`` as given.

    ``option`` names the setting in messages (``run.device`` in a config, ``--device`` on the
    command line). A CUDA device torch cannot use is a UserError saying why: a CPU-only
    torch build, no visible device, or an index past the visible ones. Returns the device
    name for ``torch.device(...)``.
    """
    import torch

    req = str(requested).strip()
    flag = option.startswith("-")
    where = f"{option} {req}" if flag else f"{option}: {req!r}"
    use = f"use {option} cpu or auto" if flag else f"set {option} to cpu or auto"
    if req == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if req == "cpu":
        return "cpu"
    m = _CUDA.match(req)
    if m is None:
        raise UserError(f"{where}: expected auto, cpu, cuda or cuda:N")
    if torch.version.cuda is None:
        raise UserError(f"{where}: CUDA is not available in this torch build (torch {torch.__version__}, CPU only); "
                        f"{use}, or install a CUDA build of torch")
    if not torch.cuda.is_available():
        raise UserError(f"{where}: torch {torch.__version__} is built with CUDA {torch.version.cuda} but sees no "
                        f"CUDA device (no GPU or driver, or CUDA_VISIBLE_DEVICES hides it); {use}")
    if m.group(1) is not None:
        n = torch.cuda.device_count()
        if int(m.group(1)) >= n:
            raise UserError(f"{where}: torch sees {n} CUDA device(s) (cuda:0 to cuda:{n - 1}); "
                            f"choose one of those, or {use}")
    return req
