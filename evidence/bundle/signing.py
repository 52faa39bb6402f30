"""Ed25519 signatures over a bundle's evidence manifest (contract: docs/bundle-format.md, Signatures).

What is signed is the **evidence manifest**: ``manifest.json`` with the entries of the
files written after assembly (:data:`DERIVED_FILES`: the dossier, the JUnit report and
the signature itself) left out, serialised canonically (:func:`evidence_manifest_bytes`).
It names every item, figure and trace file with its sha256, plus the bundle id, seed
and config hash, so a valid signature over it vouches for all of them. Rendering and
gating after signing add only derived files and keep the signature valid; that is why
the usual order is ``run``, ``sign``, ``render``, ``gate`` and the dossier's cover can
name the signer. The same bytes are attached to the PDF as ``manifest.json``
(:mod:`evidence.render.pdfa`), so a signature can be checked on the PDF alone.

Keys are files outside any bundle: a PKCS#8 PEM private key (mode 600) and its
SubjectPublicKeyInfo PEM public key; a key's fingerprint is the sha256 (hex) of its
32 raw public-key bytes.
"""

from __future__ import annotations

import base64
import json
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import BundleError, UserError
from ..fsutil import _UMASK, WriteError, dumps_json, load_json, sha256_bytes
from .lock import manifest_lock
from .manifest import DERIVED_FILES, MANIFEST, SIGNATURE, read_manifest, write_recorded
from .store import check_bundle

ALGORITHM = "ed25519"
SIGNATURE_FORMAT = "evidence-signature/1"
_SIG_FIELDS = ("format", "algorithm", "signed_file", "public_key", "fingerprint", "signature")


@dataclass
class SignatureCheck:
    """Result of checking one signature: ``problems`` empty means valid."""

    fingerprint: str | None  #: of the key named in signature.json (None: no readable signature)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def evidence_manifest(manifest: dict) -> dict:
    """``manifest`` without the ``files`` entries of :data:`DERIVED_FILES` (a new dict)."""
    files = {k: v for k, v in manifest["files"].items() if k not in DERIVED_FILES}
    return {**manifest, "files": dict(sorted(files.items()))}


def evidence_manifest_bytes(manifest: dict) -> bytes:
    """The signed (and PDF-attached) bytes: canonical JSON of :func:`evidence_manifest`.

    Sorted keys, 2-space indent, UTF-8, trailing newline: the same manifest gives the
    same bytes whatever order its fields were read in.
    """
    return (json.dumps(evidence_manifest(manifest), indent=2, sort_keys=True, ensure_ascii=False,
                       allow_nan=False) + "\n").encode("utf-8")


def fingerprint(public_key) -> str:
    """sha256 (64 hex digits) of the 32 raw bytes of an Ed25519 public key."""
    return sha256_bytes(_raw_public(public_key))


def _raw_public(public_key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def inside_bundle(path: str | Path) -> Path | None:
    """The bundle folder (one holding ``manifest.json``) that ``path`` lies in, or None."""
    p = Path(path).absolute().resolve()
    for parent in p.parents:
        if (parent / MANIFEST).is_file():
            return parent
    return None


def generate_key(out: str | Path, force: bool = False) -> tuple[Path, Path]:
    """Write a new Ed25519 private key to ``out`` (mode 600) and its public key to ``out.pub``.

    Refuses an ``out`` inside a bundle (keys never travel with the evidence), one that
    is a directory or names none (``.``, ``/``, ``dir/``), and existing files unless
    ``force``. Both files are written to temporary files first and renamed into place
    together: a failed write (a full disk, a read-only folder) leaves no temporary
    file, no half key pair and any previous pair as it was (:class:`~evidence.fsutil.WriteError`).
    Returns ``(private, public)`` paths.
    """
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    text = os.fspath(out)
    out = Path(out)
    if not text or text.endswith(("/", os.sep)) or out.name in ("", ".", "..") or out.is_dir():
        raise UserError(f"--out {text or repr(text)}: is a directory or names no file; "
                        f"expected a file path for the key, for example {Path(text or '.') / 'signing.key'}")
    pub = out.with_name(out.name + ".pub")
    bundle = inside_bundle(out)
    if bundle is not None:
        raise UserError(f"--out {out}: inside the bundle {bundle}; keys must never enter a bundle")
    for p in (out, pub):
        if p.is_dir():
            raise UserError(f"{p}: is a directory; expected a file path for the key")
        if (p.exists() or p.is_symlink()) and not force:
            raise UserError(f"{p}: exists; pass --force to replace the key pair")
    key = Ed25519PrivateKey.generate()
    priv_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())
    pub_pem = key.public_key().public_bytes(serialization.Encoding.PEM,
                                            serialization.PublicFormat.SubjectPublicKeyInfo)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError.from_os_error(out, e, action="cannot write here") from None
    tmps: list[Path] = []
    try:
        priv_tmp = _write_private(out, priv_pem, tmps)
        pub_tmp = _write_private(pub, pub_pem, tmps, mode=0o666 & ~_UMASK)  # public: as any file
        try:
            os.replace(priv_tmp, out)
        except OSError as e:
            raise WriteError.from_os_error(out, e) from None
        try:
            os.replace(pub_tmp, pub)
        except OSError as e:  # pragma: no cover - a rename beside one that just worked
            out.unlink(missing_ok=True)  # no private key without its public key
            raise WriteError.from_os_error(pub, e, written=f"no key pair was written ({out} removed)") from None
    finally:
        for t in tmps:
            if os.path.lexists(t):
                t.unlink()
    return out, pub


def _write_private(path: Path, data: bytes, tmps: list[Path], mode: int = 0o600) -> Path:
    """Write ``data`` to a new temporary file beside ``path``, readable by the owner only
    from the first byte on (``mode``, 600 unless given); return it, added to ``tmps``
    (the caller renames it onto ``path``, or removes it).

    An ``OSError`` (a full disk, a size limit, a read-only folder) becomes a
    :class:`~evidence.fsutil.WriteError` naming ``path``.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        tmps.append(tmp)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # O_CREAT's mode is masked by the umask; 600 is never widened by it
    except OSError as e:
        raise WriteError.from_os_error(path, e) from None
    return tmp


def load_private_key(path: str | Path):
    """``(key, warnings)`` from a PEM Ed25519 private key file; bad files are a UserError naming them.

    A key readable by group or others gives a warning (it is still used).
    """
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    path = Path(path)
    data = _read_key_file(path, "private")
    warnings = []
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        warnings.append(f"{path}: private key is accessible by group or others (mode {stat.S_IMODE(mode):o}); "
                        f"run chmod 600 {path}")
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError) as e:
        raise UserError(f"{path}: not an unencrypted PEM private key ({e})") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise UserError(f"{path}: expected an Ed25519 private key, got {type(key).__name__}")
    return key, warnings


def load_public_key(path: str | Path):
    """The Ed25519 public key in PEM file ``path`` (as written by :func:`generate_key`)."""
    path = Path(path)
    return load_public_key_bytes(_read_key_file(path, "public"), str(path))


def load_public_key_bytes(data: bytes, origin: str):
    """The Ed25519 public key in PEM bytes ``data``; a UserError naming ``origin`` otherwise."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    try:
        key = serialization.load_pem_public_key(data)
    except (ValueError, TypeError) as e:
        raise UserError(f"{origin}: not a PEM public key ({e})") from None
    if not isinstance(key, Ed25519PublicKey):
        raise UserError(f"{origin}: expected an Ed25519 public key, got {type(key).__name__}")
    return key


def _read_key_file(path: Path, kind: str) -> bytes:
    from ..safeload import read_regular_bytes

    if not path.exists():
        raise UserError(f"{path}: no such {kind} key file")
    return read_regular_bytes(path, f"{kind} key", max_bytes=1 << 20)


def sign_bundle(root: str | Path, key_path: str | Path, force: bool = False) -> tuple[str, list[str]]:
    """Sign bundle ``root``'s evidence manifest with the key at ``key_path``.

    The bundle must verify (:func:`check_bundle`) and the key must lie outside it. Writes
    ``signature.json`` (fields in docs/bundle-format.md) and records it in the manifest.
    An existing signature is replaced only with ``force``. Returns ``(fingerprint, warnings)``.
    """
    root = Path(root)
    key_path = Path(key_path)
    if key_path.exists() and root.resolve() in key_path.resolve().parents:
        raise UserError(f"--key {key_path}: inside the bundle {root}; keys must never enter a bundle")
    key, warnings = load_private_key(key_path)
    with manifest_lock(root):  # no render or gate changes the manifest between checking and signing
        problems, _ = check_bundle(root)
        if problems:
            raise BundleError(f"{root}: bundle does not verify, refusing to sign it:\n  " + "\n  ".join(problems))
        if (root / SIGNATURE).exists():
            if not force:
                raise UserError(f"{root / SIGNATURE}: the bundle is already signed; pass --force to replace the "
                                f"signature")
            try:
                old = check_bundle_signature(root)
                old_problems = old.problems
            except UserError as e:  # a signature.json that does not even parse
                old, old_problems = None, [str(e)]
            if old_problems:
                # replacing it vouches for the evidence as it is now: say what the old one said
                warnings.append(f"replacing a signature that does not match this bundle (key "
                                f"{old.fingerprint if old else 'unknown'}): " + "; ".join(old_problems))
        return _sign_locked(root, key), warnings


def _sign_locked(root: Path, key) -> str:
    manifest = read_manifest(root)
    data = evidence_manifest_bytes(manifest)
    fp = fingerprint(key.public_key())
    record = {
        "format": SIGNATURE_FORMAT,
        "algorithm": ALGORITHM,
        "signed_file": MANIFEST,
        "signed_scope": "manifest.json without the entries of " + ", ".join(DERIVED_FILES),
        "bundle_id": manifest["bundle_id"],
        "evidence_manifest_sha256": sha256_bytes(data),
        # what was signed, so that a later check can name the files changed since (it is
        # believed only where the signature verifies over exactly these bytes)
        "signed_manifest": evidence_manifest(manifest),
        "public_key": base64.b64encode(_raw_public(key.public_key())).decode("ascii"),
        "fingerprint": fp,
        "signature": base64.b64encode(key.sign(data)).decode("ascii"),
    }
    write_recorded(root, SIGNATURE, dumps_json(record).encode("utf-8"))  # never a signature the manifest misses
    return fp


def read_signature(root: str | Path) -> dict | None:
    """``root/signature.json`` as a dict, None when the bundle is unsigned."""
    path = Path(root) / SIGNATURE
    if not path.exists():
        return None
    try:
        data = load_json(path)
    except UserError as e:
        raise BundleError(str(e)) from None
    return data


def check_signature(signed: bytes, sig: dict | None, public_key=None) -> SignatureCheck:
    """Check signature record ``sig`` (signature.json's content) over the bytes ``signed``.

    Without ``public_key`` the signature is checked against the key it names (it is
    intact, but anybody could have made it); with one, it must also be that key's.
    ``sig`` None is a problem only when a ``public_key`` is required.
    """
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    if sig is None:
        return SignatureCheck(None, [f"signature: missing ({SIGNATURE} not found: the bundle is unsigned)"]
                              if public_key is not None else [])
    if not isinstance(sig, dict) or any(not isinstance(sig.get(k), str) for k in _SIG_FIELDS):
        missing = [k for k in _SIG_FIELDS if not isinstance(sig, dict) or not isinstance(sig.get(k), str)]
        return SignatureCheck(None, [f"{SIGNATURE}: expected string fields {', '.join(missing)}"])
    if sig["format"] != SIGNATURE_FORMAT or sig["algorithm"] != ALGORITHM or sig["signed_file"] != MANIFEST:
        return SignatureCheck(None, [f"{SIGNATURE}: expected format {SIGNATURE_FORMAT}, algorithm {ALGORITHM} "
                                     f"over {MANIFEST}; got {sig['format']}, {sig['algorithm']} over "
                                     f"{sig['signed_file']}"])
    named = sig["fingerprint"]
    try:
        embedded = Ed25519PublicKey.from_public_bytes(base64.b64decode(sig["public_key"], validate=True))
        signature = base64.b64decode(sig["signature"], validate=True)
    except ValueError as e:
        return SignatureCheck(named, [f"{SIGNATURE}: public_key or signature is not valid base64 Ed25519 ({e})"])
    problems = []
    if fingerprint(embedded) != named:
        problems.append(f"{SIGNATURE}: fingerprint {named} is not that of its public_key ({fingerprint(embedded)})")
    if public_key is not None and fingerprint(public_key) != fingerprint(embedded):
        problems.append(f"signature: made by key {named}, not by the given key {fingerprint(public_key)}")
    try:  # the embedded key equals the given one when the fingerprints agree
        embedded.verify(signature, signed)
    except InvalidSignature:
        problems.append(f"signature: does not match the manifest (signed by key {named}; the evidence "
                        f"entries of {MANIFEST} changed after signing, or {SIGNATURE} was altered)")
    return SignatureCheck(named, problems)


def check_bundle_signature(root: str | Path, public_key=None) -> SignatureCheck:
    """:func:`check_signature` of bundle ``root``'s signature.json over its current manifest."""
    return check_signature(evidence_manifest_bytes(read_manifest(Path(root))), read_signature(root), public_key)
