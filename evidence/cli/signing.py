"""``evidence keygen`` and ``evidence sign``: Ed25519 keys and bundle signatures.

Checking a signature is ``evidence verify BUNDLE --pubkey PUB`` (evidence.cli.bundle).
"""

from __future__ import annotations

import sys


def add_commands(sub) -> None:
    """Add ``keygen`` and ``sign`` to the subparsers ``sub``."""
    s = sub.add_parser("keygen", help="write a new Ed25519 signing key (KEY, mode 600) and KEY.pub")
    s.add_argument("--out", required=True, metavar="KEY", help="private key path (outside any bundle)")
    s.add_argument("--force", action="store_true", help="replace an existing key pair")
    s.set_defaults(func=_cmd_keygen)

    s = sub.add_parser("sign", help="sign a verified bundle's evidence manifest (writes BUNDLE/signature.json)")
    s.add_argument("bundle")
    s.add_argument("--key", required=True, metavar="KEY", help="private key from evidence keygen")
    s.add_argument("--force", action="store_true", help="replace an existing signature")
    s.set_defaults(func=_cmd_sign)


def _cmd_keygen(a) -> int:
    from ..bundle.signing import fingerprint, generate_key, load_public_key

    priv, pub = generate_key(a.out, force=a.force)
    print(f"{priv}\n{pub}")
    print(f"fingerprint: {fingerprint(load_public_key(pub))}")
    return 0


def _cmd_sign(a) -> int:
    from pathlib import Path

    from ..bundle.signing import sign_bundle

    fp, warnings = sign_bundle(a.bundle, a.key, force=a.force)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{Path(a.bundle) / 'signature.json'}\nsigned by key {fp}")
    if (Path(a.bundle) / "dossier.html").exists():
        print("note: the dossier was rendered before signing; its cover says 'unsigned' until "
              "`evidence render --force` renders it again", file=sys.stderr)
    return 0
