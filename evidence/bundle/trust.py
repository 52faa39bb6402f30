"""Every check a command makes before it trusts a bundle, in one place.

The contract is docs/bundle-format.md, Trust and the threat model.

:func:`open_bundle` is the only way commands read a bundle: ``gate``, ``render``,
``pack``, ``summary``, ``diff``, ``argument``, ``monitor export``, ``aggregate`` and
``sign`` all go through it, and ``verify`` reports what it finds. It checks, in order:

1. the files against the manifest, the bundle id against the files, and that nothing
   but regular files is there (:func:`evidence.bundle.manifest.verify_bundle`);
2. the signature, whenever ``signature.json`` is present, against the key it names:
   a bundle changed after signing (even with its manifest re-hashed) is refused,
   naming the signer and, where the signature records them, the files that changed;
3. the trust anchors, when any are given (``--pubkey``, the ``EVIDENCE_TRUSTED_KEYS``
   file, a policy's ``trusted_keys`` / ``require_signature``): then an unsigned
   bundle, or one signed by another key, is refused too;
4. the items' schema and figure references (:func:`evidence.bundle.store.read_bundle`).

A problem in 1 to 3 refuses the bundle (exit 2); ``--no-verify`` reads it anyway and
the output is marked UNVERIFIED, and a gate of it never passes.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from ..errors import BundleError, UserError
from ..escape import shown
from ..safeload import read_regular_bytes
from .signing import SignatureCheck, check_signature, evidence_manifest, evidence_manifest_bytes, read_signature
from .manifest import SIGNATURE, read_manifest, verify_bundle
from .store import Bundle, read_bundle

#: environment variable naming a file of trusted public keys (PEM blocks and/or fingerprints)
TRUSTED_KEYS_ENV = "EVIDENCE_TRUSTED_KEYS"
_FINGERPRINT = re.compile(r"^[0-9a-f]{64}$")
_PEM_BLOCK = re.compile(rb"-----BEGIN PUBLIC KEY-----.*?-----END PUBLIC KEY-----", re.S)


@dataclass(frozen=True)
class TrustedKey:
    """A public key a user trusts: its fingerprint and where it was named."""

    fingerprint: str  #: sha256 hex of the 32 raw Ed25519 public-key bytes
    source: str  #: e.g. "--pubkey ci.pub", "EVIDENCE_TRUSTED_KEYS (keys.pem, key 2)"


@dataclass(frozen=True)
class Trust:
    """The trust anchors of one command: the keys a signature must be by, or just "signed"."""

    keys: tuple[TrustedKey, ...] = ()
    require_signature: bool = False  #: a valid signature by any key (implied by ``keys``)

    @property
    def required(self) -> bool:
        """Whether an unsigned bundle is refused."""
        return self.require_signature or bool(self.keys)

    def merged(self, other: "Trust | None") -> "Trust":
        """Both sets of anchors (keys of either are trusted; a requirement of either holds)."""
        if other is None:
            return self
        return Trust(self.keys + tuple(k for k in other.keys if k not in self.keys),
                     self.require_signature or other.require_signature)

    def find(self, fingerprint: str | None) -> TrustedKey | None:
        return next((k for k in self.keys if k.fingerprint == fingerprint), None)


def keys_from_file(path: str | Path, label: str) -> list[TrustedKey]:
    """The trusted keys in file ``path``: PEM public keys and/or 64-hex fingerprints, one a line.

    Lines starting with ``#`` are comments. A file with no key, an unreadable one or a
    PEM block that is not an Ed25519 public key is a UserError naming the file.
    """
    from .signing import fingerprint as key_fingerprint
    from .signing import load_public_key_bytes

    path = Path(path)
    raw = read_regular_bytes(path, "public key", max_bytes=1 << 20)
    # comment lines out first (blank lines kept, so line numbers stay the file's): a commented-out
    # key is not trusted, not even in part
    raw = b"\n".join(b"" if line.lstrip().startswith(b"#") else line for line in raw.split(b"\n"))
    keys = []
    blocks = _PEM_BLOCK.findall(raw)
    for n, block in enumerate(blocks, 1):
        key = load_public_key_bytes(block, f"{path} (key {n})")
        keys.append(TrustedKey(key_fingerprint(key), label if len(blocks) == 1 else f"{label}, key {n}"))
    # the PEM blocks blanked out, their line breaks kept: line numbers stay the file's
    rest = _PEM_BLOCK.sub(lambda m: b"\n" * m.group(0).count(b"\n"), raw).decode("utf-8", "replace")
    for lineno, line in enumerate(rest.splitlines(), 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if not _FINGERPRINT.match(text.lower()):
            raise UserError(f"{path}: line {lineno}: expected a PEM public key (from evidence keygen) or a "
                            f"64-hex-digit key fingerprint, got {shown(text[:40])!r}")
        keys.append(TrustedKey(text.lower(), f"{label}, fingerprint {text[:12].lower()}..."))
    if not keys:
        raise UserError(f"{path}: holds no public key (expected PEM public keys from evidence keygen, or "
                        f"fingerprints, one a line)")
    return keys


def trust_from(pubkeys: Sequence[str | Path] = (), require_signature: bool = False,
               env: Mapping[str, str] | None = None) -> Trust:
    """The trust anchors of a command: its ``--pubkey`` files and the ``EVIDENCE_TRUSTED_KEYS`` file."""
    env = os.environ if env is None else env
    keys: list[TrustedKey] = []
    for p in pubkeys:
        keys += keys_from_file(p, f"--pubkey {p}")
    listed = env.get(TRUSTED_KEYS_ENV, "").strip()
    if listed:
        keys += keys_from_file(listed, f"{TRUSTED_KEYS_ENV}={listed}")
    unique = tuple(dict((k.fingerprint, k) for k in reversed(keys)).values())[::-1]
    return Trust(unique, require_signature)


def trust_from_entries(entries: Iterable[tuple[str, str]], require_signature: bool = False) -> Trust:
    """Trust anchors from ``(key, origin)`` pairs: a 64-hex fingerprint, or a key file's path.

    For a gate policy's ``trusted_keys``; ``origin`` names where each was written.
    """
    keys: list[TrustedKey] = []
    for value, origin in entries:
        if _FINGERPRINT.match(value):
            keys.append(TrustedKey(value, origin))
        else:
            keys += keys_from_file(value, f"{origin} ({value})")
    return Trust(tuple(keys), require_signature)


@dataclass
class SignatureStatus:
    """What a bundle's signature says and whether it meets the trust anchors."""

    state: str  #: "unsigned", "valid" or "invalid"
    fingerprint: str | None = None  #: of the key signature.json names
    trusted_by: TrustedKey | None = None  #: the anchor the signer matched
    anchors_given: bool = False  #: whether any trusted key was given
    problems: list[str] = field(default_factory=list)  #: invalid signature, or trust not met

    @property
    def ok(self) -> bool:
        return not self.problems

    def line(self) -> str:
        """One sentence for the cover, the JUnit report and the summaries."""
        fp = self.fingerprint or "?"
        if self.state == "invalid":
            return f"INVALID signature (signature.json names key {fp}): " + "; ".join(self.problems)
        if self.state == "unsigned":
            return "unsigned" + ("; REFUSED: a signature is required" if self.problems else "")
        if self.trusted_by is not None:
            return f"signed by key {fp}, checked against a trusted key ({self.trusted_by.source})"
        if self.anchors_given:
            return f"signed by key {fp}, which is NOT one of the trusted keys"
        return (f"signed by key {fp}; the signature is intact, but no trusted key was given "
                f"(--pubkey or {TRUSTED_KEYS_ENV}), so who that key belongs to was not checked")


def signature_status(root: str | Path, manifest: dict, trust: Trust | None = None) -> SignatureStatus:
    """Check ``root``'s signature.json (when present) over ``manifest`` and against ``trust``.

    A signature that records the evidence manifest it signed (``signed_manifest``) lets
    the problems name the files changed since signing.
    """
    try:
        sig = read_signature(root)
    except UserError as e:
        return judge_signature(SignatureCheck(None, [f"{SIGNATURE}: {e}"]), trust)
    if sig is None:
        return judge_signature(None, trust)
    check = check_signature(evidence_manifest_bytes(manifest), sig)
    return judge_signature(check, trust, [] if check.ok else _changed_since_signing(sig, manifest))


def judge_signature(check: SignatureCheck | None, trust: Trust | None = None,
                    details: Sequence[str] = ()) -> SignatureStatus:
    """The :class:`SignatureStatus` of a signature check (None: the bundle is unsigned) under ``trust``.

    ``check`` was made against the key the signature names; here it is held against the
    trust anchors. ``details`` are added to the problems of an invalid signature.
    """
    trust = trust or Trust()
    anchors = bool(trust.keys)
    if check is None or (check.fingerprint is None and not check.problems):
        problems = []
        if trust.required:
            what = ("one of the trusted keys (" + ", ".join(k.source for k in trust.keys) + ")") if trust.keys \
                else "any key (require_signature)"
            problems.append(f"signature: missing; this bundle is unsigned, but a signature by {what} is required")
        return SignatureStatus("unsigned", None, None, anchors, problems)
    if not check.ok:
        return SignatureStatus("invalid", check.fingerprint, None, anchors, list(check.problems) + list(details))
    status = SignatureStatus("valid", check.fingerprint, trust.find(check.fingerprint), anchors)
    if anchors and status.trusted_by is None:
        status.problems.append(f"signature: by key {check.fingerprint}, which is not a trusted key (trusted: "
                               + ", ".join(f"{k.fingerprint[:16]}... from {k.source}" for k in trust.keys) + ")")
    return status


def _changed_since_signing(sig: dict, manifest: dict) -> list[str]:
    """What differs between the evidence manifest the signature covered and ``manifest``, as problems.

    Only when the recorded ``signed_manifest`` is itself what the key signed (else it
    says nothing trustworthy and nothing is named).
    """
    signed = sig.get("signed_manifest") if isinstance(sig, dict) else None
    if not isinstance(signed, dict):
        return []
    try:
        import json

        data = (json.dumps(signed, indent=2, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n").encode()
    except (TypeError, ValueError):
        return []
    if not check_signature(data, sig).ok:
        return []
    now = evidence_manifest(manifest)
    then_files, now_files = signed.get("files") or {}, now["files"]
    if not isinstance(then_files, dict):
        return []
    out = []
    for rel in sorted(set(then_files) | set(now_files)):
        if rel not in now_files:
            out.append(f"signed evidence removed since signing: {shown(rel)}")
        elif rel not in then_files:
            out.append(f"evidence added since signing: {shown(rel)}")
        elif then_files[rel] != now_files[rel]:
            out.append(f"evidence changed since signing: {shown(rel)} (signed sha256 {str(then_files[rel])[:12]}..., "
                       f"now {now_files[rel][:12]}...)")
    for key in sorted((set(signed) | set(now)) - {"files"}):
        if signed.get(key) != now.get(key):
            out.append(f"manifest field changed since signing: {shown(key)}")
    return out


@dataclass
class CheckedBundle:
    """A bundle read by :func:`open_bundle`, with what its checks found."""

    bundle: Bundle
    problems: list[str]  #: files, id, signature and trust problems (empty: verified and trusted as asked)
    signature: SignatureStatus

    @property
    def verified(self) -> bool:
        return not self.problems


def check_files_and_signature(root: str | Path, trust: Trust | None = None, manifest: dict | None = None
                              ) -> tuple[list[str], SignatureStatus]:
    """The problems of steps 1 to 3 of the module docstring, and the signature's status.

    ``manifest`` is the bundle's, read once by the caller (read here when absent): the
    files, the id and the signature are all checked against that one copy.
    """
    root = Path(root)
    manifest = read_manifest(root) if manifest is None else manifest
    problems = verify_bundle(root, manifest)
    status = signature_status(root, manifest, trust)
    return problems + status.problems, status


def open_bundle(root: str | Path, action: str = "use", no_verify: bool = False,
                trust: Trust | None = None) -> CheckedBundle:
    """Read bundle ``root`` after every check of the module docstring; refuse it on a problem.

    Raises :class:`BundleError` (exit 2) naming the problems, unless ``no_verify``: then
    the bundle is read all the same (schema and references are always checked: nothing
    can be shown without them) and the problems come back for the caller to mark its
    output UNVERIFIED. ``action`` names what the caller does, for the message.
    """
    root = Path(root)
    manifest = read_manifest(root)  # once: everything below is checked against this copy
    problems, status = check_files_and_signature(root, trust, manifest)
    if problems and not no_verify:
        raise BundleError(f"{root}: bundle does not verify, refusing to {action} it "
                          f"(pass --no-verify to {action} it anyway; the output then says 'unverified'):\n  "
                          + "\n  ".join(problems))
    # a verified bundle's items and trace must still hash to that manifest as they are parsed
    return CheckedBundle(read_bundle(root, manifest, verified=not problems), problems, status)


def distinct_inputs(bundles: Iterable[tuple[str, Bundle]]) -> None:
    """Refuse two inputs (label, bundle) that are one bundle: the same id or the same items.

    The id is the content's address, so equal ids mean equal evidence files; equal item
    files under different ids (another trace, say) are the same measurements too. A
    copy of one run is not a second seed, and diffing a bundle with itself shows nothing.
    """
    seen_id: dict[str, str] = {}
    seen_items: dict[str, str] = {}
    for label, b in bundles:
        bid = b.manifest["bundle_id"]
        if bid in seen_id:
            raise BundleError(f"{label} and {seen_id[bid]} are the same bundle ({bid}: the id is the address "
                              f"of the evidence, so both hold the same files); give each run once")
        seen_id[bid] = label
        items = "\n".join(f"{k}={v}" for k, v in sorted(b.manifest["files"].items()) if k.startswith("items/"))
        if items in seen_items:
            raise BundleError(f"{label} and {seen_items[items]} hold identical evidence items (bundle ids "
                              f"{bid} and another); a copy of one run is not a second run")
        seen_items[items] = label
