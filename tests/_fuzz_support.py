"""Helpers of tests/test_fuzz_bundles.py: base bundles, mutators and an in-process CLI runner.

Nothing here asserts: the test module states the properties. Every mutator works on a
copy of a base bundle in a fresh folder and returns what it did, in words, for the
failure report.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import signal
import struct
import traceback
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from conftest import PROV, SVG, make_item
from evidence.bundle.items import figure_entry
from evidence.bundle.manifest import compute_bundle_id
from evidence.bundle.store import write_bundle
from evidence.cli import main
from evidence.assurance.trace import load_trace

#: ``config_sha256_without_seed`` shared by the two seeds (diff and aggregate need one experiment)
SAME_CONFIG = "c" * 64
#: the evidence files every base bundle holds (besides the manifest and, when signed, signature.json)
ITEM_FILES = ("items/ksvd.fit.json", "items/reliance.split.json")
FIGURE_FILES = ("figures/ok.svg", "figures/ok.png")
TRACE_FILES = ("trace/catalogue.yaml", "trace/claims.yaml")
EVIDENCE_FILES = ITEM_FILES + FIGURE_FILES + TRACE_FILES

#: a policy the intact base bundles pass (so that a gate exit 0 on a tampered one is a real pass)
POLICY = {"checks": [
    {"metric": "ksvd.fit.variance_explained", ">=": 0.9, "source": "paper (VE > 0.90)"},
    {"metric": "reliance.split.content_share", ">=": 0.75, "severity": "warning", "source": "project"},
]}


# --- base bundles ---------------------------------------------------------------------------------

def png_bytes(width: int, height: int) -> bytes:
    """A valid grey PNG of ``width`` x ``height`` pixels (no imaging library needed)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + b"\x80" * width for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def seed_bundle_with_figure(base: Path, seed: int, ve: float, name: str) -> Path:
    """A bundle of retraining seed ``seed``: ksvd.fit (an SVG figure with a PNG print copy and a
    table) and reliance.split, both passing :data:`POLICY`."""
    stage = base / f"stage-{name}"
    (stage / "figures").mkdir(parents=True, exist_ok=True)
    (stage / "figures" / "ok.svg").write_text(SVG.format(label=f"seed {seed}"))
    (stage / "figures" / "ok.png").write_bytes(png_bytes(90, 45))  # 120 x 60 px SVG = 90 x 45 pt, at 72 dpi
    fig = figure_entry(stage, "figures/ok.svg", "A figure", print_path="figures/ok.png", print_dpi=72)
    table = {"title": "Atoms", "columns": ["atom", "usage"], "rows": [["a0", 0.5], ["a1", None]]}
    items = [make_item("ksvd.fit", {"variance_explained": ve}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=[fig], tables=[table]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    for it in items:
        it["metrics"]["variance_explained" if it["id"] == "ksvd.fit" else "content_share"]["unit"] = "1"
        it["provenance"] = {**PROV, "seed": seed, "config_sha256": f"{seed:064x}"}
    return write_bundle(base / name, items, {it["id"]: stage for it in items}, load_trace(), f"{seed:064x}",
                        seed, extra={"config_sha256_without_seed": SAME_CONFIG})


@dataclass
class Bases:
    """The module's base bundles: seeds A (1) and B (2), signed and unsigned, and the key."""

    root: Path
    signed: dict[str, Path]    #: "A" / "B" -> signed bundle
    unsigned: dict[str, Path]  #: "A" / "B" -> unsigned bundle
    key: Path
    pub: Path
    policy: Path


def build_bases(root: Path) -> Bases:
    root.mkdir(parents=True, exist_ok=True)
    key = root / "keys" / "fuzz"
    rc = quiet_main(["keygen", "--out", str(key)])
    assert rc == 0, "keygen failed"
    signed, unsigned = {}, {}
    for label, seed, ve in (("A", 1, 0.95), ("B", 2, 0.96)):
        unsigned[label] = seed_bundle_with_figure(root, seed, ve, f"unsigned-{label}")
        signed[label] = seed_bundle_with_figure(root, seed, ve, f"signed-{label}")
        rc = quiet_main(["sign", str(signed[label]), "--key", str(key)])
        assert rc == 0, f"sign {label} failed"
    policy = root / "policy.yaml"
    policy.write_text(yaml.safe_dump(POLICY, sort_keys=False))
    return Bases(root, signed, unsigned, key, Path(f"{key}.pub"), policy)


def fresh_copy(src: Path, work: Path, name: str) -> Path:
    dest = work / name
    shutil.copytree(src, dest, symlinks=True)
    return dest


# --- running the CLI in-process ------------------------------------------------------------------

class CommandHung(BaseException):
    """Raised by the watchdog in a command that ran too long (a read of a FIFO, an endless loop)."""


@dataclass
class Run:
    argv: list[str]
    rc: int | None  #: None when an exception escaped main()
    out: str
    err: str
    escaped: str | None = None  #: the escaping exception's traceback

    def tail(self, n: int = 6) -> str:
        """The last lines of the traceback (printed by main for exit 3, or of the escaping exception)."""
        text = self.escaped or self.err
        lines = [ln for ln in text.splitlines() if ln.strip()]
        return "\n".join(lines[-n:])

    def bug_site(self) -> str:
        """Where the traceback ends (``file:line exception type``), to tell distinct bugs apart."""
        text = self.escaped or self.err
        frames = re.findall(r'File "([^"]+)", line (\d+), in (\S+)', text)
        last_evidence = [f for f in frames if "/evidence/" in f[0] and "/tests/" not in f[0]]
        where = last_evidence[-1] if last_evidence else (frames[-1] if frames else ("?", "0", "?"))
        exc = re.findall(r"^(\w[\w.]*(?:Error|Exception|Hung|Warning|Exit|Interrupt)\w*)", text, re.M)
        return f"{Path(where[0]).name}:{where[1]}:{where[2]}:{exc[-1] if exc else '?'}"


def quiet_main(argv: list[str]) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def run_cli(argv: list[str], timeout: float = 30.0) -> Run:
    """``evidence.cli.main(argv)`` in this process with stdout / stderr captured and a watchdog."""
    out, err = io.StringIO(), io.StringIO()

    def _alarm(signum, frame):
        raise CommandHung(f"evidence {' '.join(argv[:1])} still running after {timeout:g} s")

    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    rc, escaped = None, None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = main(argv)
            except SystemExit as e:  # argparse; our argv is always valid
                rc = e.code if isinstance(e.code, int) else 2
    except KeyboardInterrupt:
        raise
    except BaseException:  # noqa: BLE001 - anything escaping main() breaks property P1
        escaped = traceback.format_exc()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    return Run(list(argv), rc, out.getvalue(), err.getvalue(), escaped)


# --- re-hashing like an attacker -----------------------------------------------------------------

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()


#: the form of a path a manifest may list (manifest.schema.json): an attacker keeps the manifest valid
_LISTABLE = re.compile(r"^(?!(.*/)?\.\.?(/|$))[A-Za-z0-9_.][A-Za-z0-9_.\-]*(/[A-Za-z0-9_.][A-Za-z0-9_.\-]*)*$")


def rehash(bundle: Path, recompute_id: bool) -> bool:
    """Write the sha256 of every readable file under ``bundle`` (symlinks followed, FIFOs skipped)
    into the manifest's ``files``, and the bundle id from them when ``recompute_id``.

    What an attacker without the signing key does after changing evidence. Returns False
    when the manifest is not a JSON object with a ``files`` object (nothing to re-hash).
    """
    mpath = bundle / "manifest.json"
    try:
        manifest = json.loads(mpath.read_bytes())
    except (OSError, ValueError):
        return False
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        return False
    files = {}
    for folder, dirs, names in os.walk(bundle, followlinks=True):
        rel_dir = Path(folder).relative_to(bundle)
        if len(rel_dir.parts) > 6:  # a symlinked folder pointing above itself
            dirs[:] = []
            continue
        for n in names:
            p = Path(folder) / n
            rel = (rel_dir / n).as_posix()
            if rel == "manifest.json" or not _LISTABLE.match(rel):  # a name no valid manifest can hold
                continue
            try:
                if p.is_file():  # follows a symlink; a FIFO, a dangling link are skipped
                    files[rel] = _sha256(p)
            except OSError:
                continue
    manifest["files"] = dict(sorted(files.items()))
    if recompute_id:
        manifest["bundle_id"] = compute_bundle_id(manifest["files"])
    mpath.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return True


# --- JSON and YAML trees --------------------------------------------------------------------------

def tree_paths(obj, prefix=(), depth=0) -> list[tuple]:
    """Every path (tuple of keys / indices) into the JSON / YAML value ``obj``, the root excluded."""
    out = []
    if depth > 12:
        return out
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append(prefix + (k,))
            out.extend(tree_paths(v, prefix + (k,), depth + 1))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append(prefix + (i,))
            out.extend(tree_paths(v, prefix + (i,), depth + 1))
    return out


def get_at(obj, path):
    for k in path:
        obj = obj[k]
    return obj


def set_at(obj, path, value):
    get_at(obj, path[:-1])[path[-1]] = value


def delete_at(obj, path):
    parent = get_at(obj, path[:-1])
    del parent[path[-1]]


DUP_MARK = "\u0000dup-key-marker\u0000"


def dumps_with_duplicate(obj, path, ensure_ascii: bool) -> str | None:
    """JSON text of ``obj`` in which the object holding ``path`` repeats its key (text editing:
    the json module cannot write a duplicate key). None when ``path`` does not end in a key."""
    parent = get_at(obj, path[:-1])
    if not isinstance(parent, dict):
        return None
    key = path[-1]
    parent[DUP_MARK] = parent[key]
    text = json.dumps(obj, indent=2, ensure_ascii=ensure_ascii)
    del parent[DUP_MARK]
    return text.replace(json.dumps(DUP_MARK, ensure_ascii=ensure_ascii), json.dumps(key, ensure_ascii=ensure_ascii), 1)


def encode_text(text: str) -> bytes:
    """UTF-8, lone surrogates written as their (invalid) 3-byte form rather than refused."""
    return text.encode("utf-8", "surrogatepass")


@dataclass
class Outcome:
    """What a mutation did, in words, and whether it touched the evidence."""

    description: str
    changed: bool = True
    notes: list[str] = field(default_factory=list)


# --- hypothesis strategies --------------------------------------------------------------------------

from hypothesis import strategies as st  # noqa: E402  (kept with the strategies it builds)

#: pieces of hostile text: control characters, terminal escapes, bidi overrides, lone surrogates,
#: markup that must stay text in HTML / XML / Markdown, template syntax, path tricks
NASTY_PIECES = [
    "\x00", "\x01", "\x08", "\x0b", "\x0c", "\x1b[31m", "\x1b[2J", "\x1b]8;;http://x\x07", "\n", "\r\n", "\r", "\t",
    "\x7f", "\x85", "\u2028", "\u2029", "\u202e", "\u2066", "\u200b", "\ufeff", "\ufffe", "\uffff", "\ud800",
    "\udfff", "\U0001f600", "]]>", "<![CDATA[", "<!--", "-->", "&amp;", "&#0;", "&#x1b;", "<script>alert(1)</script>",
    "</testcase>", '"', "'", "`", "\\", "{{ 7*7 }}", "{% raw %}", "${x}", "%s%n", "|", "*", "_", "#", "$(id)",
    "../../etc/passwd", "/etc/passwd", "figures/ok.svg", "figures/../manifest.json", "items/ksvd.fit.json",
    "CLM-DICT", "EXP-03", "ksvd.fit", "ev-0000000000000000", " ", "",
]
nasty_text = st.one_of(
    st.lists(st.one_of(st.sampled_from(NASTY_PIECES), st.characters()), max_size=6).map("".join),
    st.text(max_size=12),
)
_SPECIAL_NUMBERS = [0, -1, 1, 2**31, 2**53 + 1, 2**63, -(2**63) - 1, 2**64, 10**20, -(10**30), 10**400,
                    1e308, -1e308, 1.7976931348623157e308, 5e-324, -0.0, 0.5, 1e-300, float("nan"), float("inf"),
                    float("-inf")]
json_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.sampled_from(_SPECIAL_NUMBERS), nasty_text,
)
json_values = st.recursive(
    json_scalars, lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(nasty_text, inner, max_size=3)),
    max_leaves=5,
)
#: YAML text put in place of a value (one line, flow style): aliases, bombs, deep nesting, tags
YAML_PAYLOADS = [
    "*undefined_alias", "&a [1, 2]", "[&x a, *x, *x]", "{a: 1, a: 2}", "[{b: 1, b: 1}]",
    "!!python/object/apply:os.getcwd []", "!!python/name:os.system", "!!binary aGVsbG8=", "!!set {a, b}",
    "!!timestamp 2026-02-30", "2026-02-30", "2026-13-01T25:61:61Z", "!custom x", "!!omap [a: 1, a: 2]",
    "{[1, 2]: x}", "{? {a: b} : c}", "{<<: [1, 2]}", "{<<: *nothing}", ".nan", ".inf", "-.inf", "1e400",
    "0x" + "f" * 80, "0x" + "f" * 300, "1" + "0" * 400, "-1" + "0" * 400, "1" * 5000, "0o" + "7" * 2000,
    "~", "null", "yes", "no", "on", "=", "<<", "'''",
    "\"\\x00\\x1b[31m\\u202e\"", "\"\\ud800\"", "[" * 31 + "]" * 31, "[" * 33 + "]" * 33, "[" * 3000 + "]" * 3000,
    "{a: " * 40 + "b" + "}" * 40,
    # a billion laughs: 9**7 values once expanded, in a few hundred bytes
    "[" + ", ".join(
        [f"&l0 [{', '.join(['lol'] * 9)}]"]
        + [f"&l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 7)]) + "]",
]
INTERESTING_BYTES = [b"\x00", b"\xff\xfe", b"\xc3\x28", b"\xed\xa0\x80", b"\xef\xbb\xbf", b"\n\x1b[2J", b"}",
                     b"]", b'{"a": 1}', b"\n---\nx: 1\n", b"*a", b"&a [*a]", b"NaN", b"\r\n", b"\t", b"<svg",
                     b"\x89PNG\r\n\x1a\n", b"IHDR"]
#: what a file can become instead of a regular file
FILE_KINDS = ["symlink-to-bundle-file", "symlink-to-identical-copy", "symlink-to-etc-passwd", "dangling-symlink",
              "fifo", "directory", "directory-with-file"]
#: unlisted folders that are symlinks
LINKED_DIRS = ["figures/linked -> outside folder", "items/loop -> ..", "trace/items -> ../items",
               "linked -> /etc"]
#: manifest keys an attacker or a broken writer might use
HOSTILE_PATHS = [
    "../outside.json", "../../etc/passwd", "/etc/passwd", "/tmp", "items/../../x.json", "items/../items/ksvd.fit.json",
    "./items/ksvd.fit.json", "items//ksvd.fit.json", "items/new.json", "items/ksvd.fit.json\nchanged: ok",
    "items/a\x1b[31m.json", "items/\u202enosj.json", "items/\x00.json", "", ".", "items/", "C:\\evil.json",
    "\\\\server\\share", "manifest.json", "junit.xml", "dossier.html", "dossier.pdf", "signature.json",
    "figures/ok.svg/", "~/x", "items/\ud800.json", "a" * 300,
]


def draw_path(draw, paths: list[tuple]) -> tuple:
    """One of ``paths``: half the time one that goes through first list entries only and at most
    five levels deep (each field of each kind of entry about as likely), else any."""
    shallow = [p for p in paths if len(p) <= 5 and all(k == 0 for k in p if isinstance(k, int))]
    if shallow and draw(st.booleans(), label="shallow path"):
        return draw(st.sampled_from(shallow), label="path")
    return draw(st.sampled_from(paths), label="path")


def draw_byte_mutation(draw, raw: bytes) -> tuple[bytes, str]:
    """``raw`` with one random byte-level change: a flip, a truncation, bytes appended / inserted /
    overwritten, or the file emptied."""
    n = len(raw)
    kind = draw(st.sampled_from(["flip", "truncate", "append", "insert", "overwrite", "empty"]), label="byte op")
    extra = draw(st.one_of(st.sampled_from(INTERESTING_BYTES), st.binary(min_size=1, max_size=32)), label="bytes")
    if kind == "flip":
        i = draw(st.integers(0, n - 1), label="offset")
        x = draw(st.integers(1, 255), label="xor")
        return raw[:i] + bytes([raw[i] ^ x]) + raw[i + 1:], f"byte {i} xor {x:#04x}"
    if kind == "truncate":
        k = draw(st.integers(0, n - 1), label="length")
        return raw[:k], f"truncated to {k} of {n} bytes"
    if kind == "append":
        return raw + extra, f"appended {extra!r}"
    if kind == "empty":
        return b"", "emptied"
    i = draw(st.integers(0, n), label="offset")
    if kind == "insert":
        return raw[:i] + extra + raw[i:], f"inserted {extra!r} at {i}"
    return raw[:i] + extra + raw[i + len(extra):], f"overwrote {extra!r} at {i}"


def draw_figure_mutation(draw, rel: str, raw: bytes) -> tuple[bytes, str]:
    """A change aimed at what the readers parse in a figure: the SVG's size, the PNG header."""
    if rel.endswith(".svg"):
        attr = draw(st.sampled_from(["width", "height"]), label="attribute")
        value = draw(st.one_of(st.sampled_from(["0", "-5", "1e309", "1e999999", "nan", "inf", "120px", "90pt",
                                                "99999999999", "", "abc", "120\" onload=\"x", "12 0", "1.2.3",
                                                "\u0661\u0662\u0660", "120%"]), nasty_text), label="value")
        new = re.sub(rf'{attr}="[^"]*"'.encode(), f'{attr}="{value}"'.encode("utf-8", "surrogatepass")
                     .replace(b"\\", b"\\\\"), raw, count=1)
        return new, f"svg {attr}={value!r}"
    width = draw(st.sampled_from([0, 1, 90, 2**31 - 1, 2**32 - 1, 70000]), label="png width")
    height = draw(st.sampled_from([0, 1, 45, 2**31 - 1, 2**32 - 1, 70000]), label="png height")
    fix_crc = draw(st.booleans(), label="fix crc")
    ihdr = raw[16:29]
    new_ihdr = struct.pack(">II", width, height) + ihdr[8:]
    crc = struct.pack(">I", zlib.crc32(b"IHDR" + new_ihdr) & 0xFFFFFFFF) if fix_crc else raw[29:33]
    return raw[:16] + new_ihdr + crc + raw[33:], f"png IHDR {width} x {height} (crc {'fixed' if fix_crc else 'stale'})"


def draw_json_mutation(draw, raw: bytes) -> tuple[bytes, str, bool]:
    """``raw`` (a JSON document) with a value replaced by one of another type, a key deleted or
    duplicated (by text editing), or a value nested past every limit. Returns (bytes, what, duplicate?)."""
    obj = json.loads(raw)
    paths = tree_paths(obj)
    op = draw(st.sampled_from(["replace", "delete", "duplicate", "nest", "replace-document"]), label="json op")
    ensure_ascii = draw(st.booleans(), label="ensure_ascii")
    if op == "replace-document" or not paths:
        value = draw(json_values, label="document")
        return encode_text(json.dumps(value, ensure_ascii=ensure_ascii)), f"document replaced by {value!r}", False
    path = draw_path(draw, paths)
    if op == "delete":
        delete_at(obj, path)
        return encode_text(json.dumps(obj, indent=2, ensure_ascii=ensure_ascii)), f"deleted {list(path)}", False
    if op == "duplicate":
        text = dumps_with_duplicate(obj, path, ensure_ascii)
        if text is not None:
            return encode_text(text), f"key {list(path)} duplicated", True
        op = "replace"
    if op == "nest":
        depth = draw(st.sampled_from([63, 64, 65, 100, 5000, 200_000]), label="depth")
        marker = "\u0001nest-marker\u0001"
        set_at(obj, path, marker)
        text = json.dumps(obj, indent=2).replace(json.dumps(marker), "[" * depth + "]" * depth, 1)
        return text.encode(), f"{list(path)} replaced by lists nested {depth} deep", False
    value = draw(json_values, label="value")
    set_at(obj, path, value)
    return encode_text(json.dumps(obj, indent=2, ensure_ascii=ensure_ascii)), f"{list(path)} = {value!r}", False


#: the fields of signature.json that the signature check relies on (evidence.bundle.signing._SIG_FIELDS)
SIGNED_FIELDS = ("format", "algorithm", "signed_file", "public_key", "fingerprint", "signature")


def parsed_json(raw: bytes):
    """JSON ``raw`` parsed, None when it is not JSON or repeats a key."""
    text = canonical_json(raw)
    return None if text is None else json.loads(text)


def canonical_json(raw: bytes) -> str | None:
    """The content of JSON ``raw`` in one spelling (None when it is not JSON or repeats a key):
    two manifests with one canonical form are the same manifest."""
    def pairs(kv):
        d = {}
        for k, v in kv:
            if k in d:
                raise ValueError("duplicate key")
            d[k] = v
        return d
    try:
        return json.dumps(json.loads(raw, object_pairs_hook=pairs), sort_keys=True)
    except (ValueError, RecursionError):
        return None


def draw_yaml_mutation(draw, text: str) -> tuple[str, str]:
    """``text`` (a trace YAML file) with a field of the wrong type, a key deleted or duplicated,
    a payload of aliases / tags / deep nesting put in place of a value, or the document replaced."""
    doc = yaml.safe_load(text)
    paths = tree_paths(doc)
    op = draw(st.sampled_from(["replace", "delete", "duplicate", "payload", "document", "text"]), label="yaml op")
    if op == "text":
        extra = draw(st.sampled_from(["\n---\nclaims: []\n", "\n" + text.splitlines()[-1], "\n\t- x\n",
                                      "\n%YAML 9.9\n", "\x00", "\ufeff", "\n?", "\nclaims: *a\n"]), label="text")
        at = draw(st.sampled_from(["start", "end"]), label="where")
        return (extra + text if at == "start" else text + extra), f"text {extra!r} at the {at}"
    if op == "document" or not paths:
        choice = draw(st.one_of(st.sampled_from(YAML_PAYLOADS), json_values.map(
            lambda v: yaml.safe_dump(v, allow_unicode=False))), label="document")
        return choice, f"document replaced by {choice[:200]!r}"
    path = draw_path(draw, paths)
    if op == "delete":
        delete_at(doc, path)
        return yaml.safe_dump(doc, sort_keys=False), f"deleted {list(path)}"
    marker = "PAYLOAD_MARKER_7d3f"
    if op == "duplicate" and isinstance(get_at(doc, path[:-1]), dict):
        parent = get_at(doc, path[:-1])
        value = parent[path[-1]]
        items = list(parent.items())
        parent.clear()
        for k, v in items:
            parent[k] = v
            if k == path[-1]:
                parent[marker] = value
        out = yaml.safe_dump(doc, sort_keys=False)
        return out.replace(marker, yaml.safe_dump(path[-1]).strip().removesuffix("...").strip(), 1), \
            f"key {list(path)} duplicated"
    if op in ("payload", "duplicate"):
        payload = draw(st.sampled_from(YAML_PAYLOADS), label="payload")
        set_at(doc, path, marker)
        return yaml.safe_dump(doc, sort_keys=False).replace(marker, payload, 1), \
            f"{list(path)} = YAML {payload[:120]!r}"
    value = draw(json_values.filter(lambda v: not _has_nan(v)), label="value")
    set_at(doc, path, value)
    try:
        return yaml.safe_dump(doc, sort_keys=False, allow_unicode=draw(st.booleans(), label="unicode")), \
            f"{list(path)} = {value!r}"
    except yaml.YAMLError:
        return yaml.safe_dump(doc, sort_keys=False), f"{list(path)} = {value!r} (escaped)"


def _has_nan(v) -> bool:
    if isinstance(v, float):
        return v != v
    if isinstance(v, dict):
        return any(_has_nan(x) for x in v.values())
    if isinstance(v, list):
        return any(_has_nan(x) for x in v)
    return False


def make_non_regular(bundle: Path, rel: str, kind: str, outside: Path) -> str:
    """Replace file ``rel`` of ``bundle`` by something that is not a regular file."""
    p = bundle / rel
    original = p.read_bytes()
    p.unlink()
    if kind == "symlink-to-bundle-file":
        other = next(o for o in EVIDENCE_FILES if o != rel)
        os.symlink(os.path.relpath(bundle / other, p.parent), p)
        return f"{rel} -> symlink to {other}"
    if kind == "symlink-to-identical-copy":  # the hash in the manifest still matches what it points at
        copy = outside / ("copy-" + rel.replace("/", "_"))
        copy.write_bytes(original)
        os.symlink(copy, p)
        return f"{rel} -> symlink to an identical copy outside the bundle"
    if kind == "symlink-to-etc-passwd":
        os.symlink("/etc/passwd", p)
        return f"{rel} -> symlink to /etc/passwd"
    if kind == "dangling-symlink":
        os.symlink(outside / "does-not-exist", p)
        return f"{rel} -> dangling symlink"
    if kind == "fifo":
        os.mkfifo(p)
        return f"{rel} -> FIFO"
    p.mkdir()
    if kind == "directory-with-file":
        (p / "inner.json").write_bytes(original)
        return f"{rel} -> directory holding a copy of it"
    return f"{rel} -> empty directory"


def add_linked_dir(bundle: Path, which: str, outside: Path) -> str:
    """Add an unlisted folder that is a symlink (``LINKED_DIRS``)."""
    if which.startswith("figures/linked"):
        target = outside / "linked"
        target.mkdir(exist_ok=True)
        (target / "extra.svg").write_bytes((bundle / "figures/ok.svg").read_bytes())
        os.symlink(target, bundle / "figures" / "linked")
    elif which.startswith("items/loop"):
        os.symlink("..", bundle / "items" / "loop")
    elif which.startswith("trace/items"):
        os.symlink("../items", bundle / "trace" / "items")
    else:
        os.symlink("/etc", bundle / "linked")
    return f"unlisted symlinked folder {which}"
