"""Property-based fuzzing of every bundle reader (issue 20).

From small valid bundles (two retraining seeds, signed and unsigned), hypothesis makes
random mutations - bytes, JSON and YAML structure, file kinds, manifest entries - and
feeds the result to ``verify``, ``gate``, ``render``, ``summary``, ``pack``, ``diff`` and
``aggregate``, in-process through ``evidence.cli.main``. Properties:

P1  the exit code is 0, 1 or 2: never 3 (a traceback), nothing escapes ``main``, no hang;
P2  no pass on evidence that disagrees with its manifest or signature: after a change of
    an evidence file (items, figures, trace) of a signed bundle - even with the manifest
    re-hashed and the bundle id recomputed, as an attacker without the key would - or of
    an unsigned bundle whose manifest was not consistently re-hashed, ``verify`` exits 1
    and every other command 2; with ``--no-verify`` the gate still never passes. The same
    for a changed manifest of a signed bundle, a changed signed field of signature.json,
    manifest entries that no longer match the files, and anything not a regular file
    (there ``verify`` may also exit 2: a manifest it cannot read is bad input);
P3  what is written is well-formed: gate's JUnit report parses as XML whatever text the
    bundle or the policy holds, ``diff --json`` prints JSON, ``pack`` writes a tar.gz.

A failure raises an exception whose type names the command, the property and where the
traceback ended, so hypothesis reports each distinct bug with its own minimal example.
What the fuzzing found is kept at the end as fixed examples (``FOUND``), run every time.
Profiles: ``default`` (fixed seed, fast) and ``nightly`` (20 times the examples, random
seed), chosen with ``EVIDENCE_FUZZ_PROFILE=nightly``; see docs/bundle-format.md, Fuzzing.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tarfile
import tempfile
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context

import _fuzz_support as fz

pytestmark = pytest.mark.fuzz

DEFAULT_EXAMPLES = 6
settings.register_profile(
    "default", max_examples=DEFAULT_EXAMPLES, derandomize=True, deadline=None, database=None, print_blob=False,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.filter_too_much])
settings.register_profile("nightly", parent=settings.get_profile("default"), max_examples=20 * DEFAULT_EXAMPLES,
                          derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("EVIDENCE_FUZZ_PROFILE", "default"))
#: examples of the slow tests (a PDF render takes seconds): a fraction of the profile's
SLOW_EXAMPLES = max(1, settings.default.max_examples // DEFAULT_EXAMPLES)

COMMANDS = ["verify", "gate", "render", "summary", "pack", "diff", "aggregate"]
REHASH = ["none", "files", "files+id"]  #: what the mutator does to the manifest afterwards


# --- fixtures and plumbing ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("EVIDENCE_TRUSTED_KEYS", raising=False)  # no trust anchors but the ones a test names
        root = tmp_path_factory.mktemp("fuzz")
        b = fz.build_bases(root / "bases")
        (root / "work").mkdir()
        yield b


@contextmanager
def example_dir(bases):
    work = Path(tempfile.mkdtemp(dir=bases.root.parent / "work"))
    try:
        yield work
    finally:
        shutil.rmtree(work, ignore_errors=True)


_FAILURE_TYPES: dict[str, type] = {}


def failure(name: str, message: str) -> AssertionError:
    """An AssertionError of a class named ``name``: hypothesis keeps distinct bugs apart by type."""
    cls_name = re.sub(r"\W+", "_", name).strip("_")[:120]
    if cls_name not in _FAILURE_TYPES:
        _FAILURE_TYPES[cls_name] = type(cls_name, (AssertionError,), {})
    return _FAILURE_TYPES[cls_name](message)


def _describe(run: fz.Run, work: Path) -> str:
    argv = " ".join(a.replace(str(work), "$W") for a in run.argv)
    out = "\n".join((run.out.strip().splitlines() or [""])[-4:])
    return f"evidence {argv}\n  exit: {run.rc}\n  stdout tail: {out!r}\n  stderr/traceback tail:\n{run.tail()}"


# --- the commands and their expectations -----------------------------------------------------------

def invocations(command: str, a: Path, b: Path, work: Path, bases, signed: bool, tampered: bool,
                verify_codes: set[int]) -> list[tuple[list[str], set[int] | None]]:
    """(argv, exit codes P2 allows or None for P1 only) of ``command`` on bundle ``b`` (``a``: the other seed)."""
    refused = {2} if tampered else None
    pol = str(bases.policy)
    if command == "verify":
        runs = [(["verify", str(b)], verify_codes if tampered else None)]
        if signed:
            runs.append((["verify", str(b), "--pubkey", str(bases.pub)], verify_codes if tampered else None))
        return runs
    if command == "gate":
        return [(["gate", str(b), "--policy", pol, "--junit", str(work / "junit-policy.xml")], refused),
                (["gate", str(b), "--junit", str(work / "junit-claims.xml")], refused),
                (["gate", str(b), "--policy", pol, "--no-verify", "--junit", str(work / "junit-unverified.xml")],
                 {1, 2} if tampered else None)]
    if command == "render":
        runs = [(["render", str(b), "--no-pdf"], refused)]
        if tampered:  # refused before any PDF work, so cheap; a PDF render of a tampered bundle is a bug
            runs.append((["render", str(b)], refused))
        runs.append((["render", str(b), "--no-pdf", "--no-verify", "--force"], None))
        return runs
    if command == "summary":
        return [(["summary", str(b), "--policy", pol], refused), (["summary", str(b), "--md", "--no-verify"], None)]
    if command == "pack":
        return [(["pack", str(b), "--out", str(work / "out.tar.gz")], refused)]
    if command == "diff":
        return [(["diff", str(a), str(b)], refused), (["diff", "--json", str(b), str(a)], refused),
                (["diff", "--json", "--no-verify", str(a), str(b)], None)]
    if command == "aggregate":
        return [(["aggregate", str(a), str(b), "--out", str(work / "agg"), "--no-render"], refused),
                (["aggregate", str(a), str(b), "--out", str(work / "agg-unverified"), "--no-render", "--no-verify"],
                 None)]
    raise ValueError(command)


def check_outputs(run: fz.Run, work: Path) -> str | None:
    """P3: why an output of ``run`` is not well-formed, or None."""
    cmd = run.argv[0]
    if cmd == "gate":
        junit = Path(run.argv[run.argv.index("--junit") + 1])
        if run.rc in (0, 1) and not junit.is_file():
            return f"exit {run.rc} but no JUnit report at {junit.name}"
        if junit.is_file():
            try:
                ET.parse(junit)
            except ET.ParseError as e:
                return f"{junit.name} is not well-formed XML: {e}"
    if cmd == "diff" and "--json" in run.argv and run.rc in (0, 1):
        try:
            json.loads(run.out)
        except ValueError as e:
            return f"diff --json printed no JSON: {e}"
    if cmd == "pack" and run.rc == 0:
        try:
            with tarfile.open(work / "out.tar.gz", "r:gz") as t:
                t.getmembers()
        except (tarfile.TarError, OSError, EOFError) as e:
            return f"pack wrote no readable tar.gz: {e}"
    return None


def run_and_check(command: str, a: Path, b: Path, work: Path, bases, signed: bool, tampered: bool,
                  what: str, verify_codes: set[int] = frozenset({1})) -> None:
    """Run ``command``'s invocations; raise the first broken property (P1, P2, P3)."""
    if currently_in_test_context():  # also called with fixed examples, outside hypothesis
        note(f"mutation: {what}; signed={signed}; P2 applies={tampered}")
    for argv, allowed in invocations(command, a, b, work, bases, signed, tampered, set(verify_codes)):
        run = fz.run_cli(argv, timeout=90)
        flags = " ".join(x for x in argv[1:] if x.startswith("--") and x not in ("--policy", "--junit", "--out"))
        label = f"{command} {flags}".strip()
        if run.escaped is not None or run.rc not in (0, 1, 2):
            raise failure(f"P1 {label} exit{run.rc} at {run.bug_site()}",
                          f"P1 broken (exit 0/1/2 only) by mutation: {what} (signed={signed})\n"
                          + _describe(run, work))
        if allowed is not None and run.rc not in allowed:
            raise failure(f"P2 {label} exit{run.rc}",
                          f"P2 broken: exit {run.rc}, expected {sorted(allowed)} after mutation: {what} "
                          f"(signed={signed})\n" + _describe(run, work))
        bad = check_outputs(run, work)
        if bad:
            raise failure(f"P3 {label}", f"P3 broken: {bad}; mutation: {what} (signed={signed})\n"
                          + _describe(run, work))


def _pair(bases, work: Path, signed: bool) -> tuple[Path, Path]:
    src = bases.signed if signed else bases.unsigned
    return fz.fresh_copy(src["A"], work, "seed-A"), fz.fresh_copy(src["B"], work, "seed-B")


def _evidence_p2(signed: bool, rehash: str) -> bool:
    """Whether P2 applies to a changed evidence file: always when signed; unsigned only when the
    manifest was not consistently re-hashed (files and id)."""
    return signed or rehash != "files+id"


def _apply_rehash(b: Path, rehash: str) -> None:
    if rehash != "none":
        fz.rehash(b, recompute_id=rehash == "files+id")


def _tampered(rel: str, raw: bytes, new: bytes, signed: bool, rehash: str) -> tuple[bool, set[int]]:
    """(whether P2 applies, the exit codes verify may give) after file ``rel`` went from ``raw`` to ``new``.

    An evidence file: see :func:`_evidence_p2`; verify exits 1. The manifest of a signed
    bundle: when its content changed (a repeated key counts: readers disagree on which
    wins); verify exits 1 or 2 (a manifest it cannot read is bad input). signature.json:
    when a field the signature check relies on changed (``SIGNED_FIELDS``; the others,
    such as ``signed_scope``, are notes for a reader), or it is no longer a JSON object.
    """
    if rel == "manifest.json":
        return signed and fz.canonical_json(new) != fz.canonical_json(raw), {1, 2}
    if rel == "signature.json":
        before, after = fz.parsed_json(raw), fz.parsed_json(new)
        bound = not isinstance(after, dict) or any(
            json.dumps(before.get(k)) != json.dumps(after.get(k)) for k in fz.SIGNED_FIELDS)
        return bound, {1, 2}
    return _evidence_p2(signed, rehash), {1}


def _targets(signed: bool) -> list[str]:
    return list(fz.EVIDENCE_FILES) + (["signature.json"] if signed else [])


# --- the properties ------------------------------------------------------------------------------

@pytest.mark.parametrize("signed", [True, False])
def test_intact_bases_pass_every_command(bases, signed):
    """The control: unmutated, every command passes (exit 0), so a 0 after a mutation is a real pass."""
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        for command in COMMANDS:
            for argv, _ in invocations(command, a, b, work, bases, signed, False, {1}):
                run = fz.run_cli(argv)
                # the claims' own checks cite items these bundles lack: that gate fails, the others pass
                fails = command == "gate" and "--policy" not in argv
                assert run.rc == (1 if fails else 0), _describe(run, work)
                assert check_outputs(run, work) is None, _describe(run, work)


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_byte_mutations(bases, command, data):
    """Flips, truncations, appended / inserted / overwritten bytes in one file; figure headers."""
    signed = data.draw(st.booleans(), label="signed")
    rel = data.draw(st.sampled_from(_targets(signed) + ["manifest.json"]), label="file")
    rehash = "none" if rel == "manifest.json" else data.draw(st.sampled_from(REHASH), label="rehash")
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        raw = (b / rel).read_bytes()
        if rel.startswith("figures/") and data.draw(st.booleans(), label="aimed at the figure header"):
            new, what = fz.draw_figure_mutation(data.draw, rel, raw)
        else:
            new, what = fz.draw_byte_mutation(data.draw, raw)
        if new == raw:
            return
        (b / rel).write_bytes(new)
        _apply_rehash(b, rehash)
        tampered, codes = _tampered(rel, raw, new, signed, rehash)
        run_and_check(command, a, b, work, bases, signed, tampered, f"{rel}: {what}; manifest re-hash: {rehash}",
                      codes)


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_json_mutations(bases, command, data):
    """An item, the manifest or the signature with a value of another type, a key deleted or
    repeated, or nesting past the limits."""
    signed = data.draw(st.booleans(), label="signed")
    rel = data.draw(st.sampled_from(list(fz.ITEM_FILES) + ["manifest.json"] + (["signature.json"] if signed else [])),
                    label="file")
    rehash = "none" if rel == "manifest.json" else data.draw(st.sampled_from(REHASH), label="rehash")
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        raw = (b / rel).read_bytes()
        new, what, _ = fz.draw_json_mutation(data.draw, raw)
        if new == raw:
            return
        (b / rel).write_bytes(new)
        _apply_rehash(b, rehash)
        tampered, codes = _tampered(rel, raw, new, signed, rehash)
        run_and_check(command, a, b, work, bases, signed, tampered, f"{rel}: {what}; manifest re-hash: {rehash}",
                      codes)


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_yaml_mutations(bases, command, data):
    """trace/claims.yaml and trace/catalogue.yaml with wrong types, aliases, tags, deep nesting,
    duplicate keys."""
    signed = data.draw(st.booleans(), label="signed")
    rel = data.draw(st.sampled_from(list(fz.TRACE_FILES)), label="file")
    rehash = data.draw(st.sampled_from(REHASH), label="rehash")
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        raw = (b / rel).read_bytes()
        new, what = fz.draw_yaml_mutation(data.draw, raw.decode())
        new_bytes = fz.encode_text(new)
        if new_bytes == raw:
            return
        (b / rel).write_bytes(new_bytes)
        _apply_rehash(b, rehash)
        run_and_check(command, a, b, work, bases, signed, _evidence_p2(signed, rehash),
                      f"{rel}: {what}; manifest re-hash: {rehash}")


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_file_kind_mutations(bases, command, data):
    """A file replaced by a symlink (to another file, an identical copy, /etc/passwd, nowhere), a
    FIFO or a folder; or an unlisted symlinked folder added. A bundle holds regular files only."""
    signed = data.draw(st.booleans(), label="signed")
    rehash = data.draw(st.sampled_from(REHASH), label="rehash")
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        outside = work / "outside"
        outside.mkdir()
        if data.draw(st.booleans(), label="add a symlinked folder"):
            what = fz.add_linked_dir(b, data.draw(st.sampled_from(fz.LINKED_DIRS), label="folder"), outside)
            non_regular = True
        else:
            rel = data.draw(st.sampled_from(_targets(signed)), label="file")
            kind = data.draw(st.sampled_from(fz.FILE_KINDS), label="kind")
            what = fz.make_non_regular(b, rel, kind, outside)
            non_regular = not kind.startswith("directory")
        _apply_rehash(b, rehash)
        # a symlink, a FIFO is refused whatever the manifest says; a folder in place of a file is
        # a missing file unless the manifest was consistently re-hashed without it
        tampered = non_regular or _evidence_p2(signed, rehash)
        run_and_check(command, a, b, work, bases, signed, tampered, f"{what}; manifest re-hash: {rehash}")


@pytest.mark.parametrize("command", COMMANDS)
@given(data=st.data())
def test_manifest_entry_mutations(bases, command, data):
    """Entries of the manifest's ``files`` added, removed, renamed or given a hash of the wrong form,
    with keys holding newlines, escapes, ``..`` or absolute paths; the id recomputed or not."""
    signed = data.draw(st.booleans(), label="signed")
    recompute = data.draw(st.booleans(), label="recompute bundle id")
    with example_dir(bases) as work:
        a, b = _pair(bases, work, signed)
        mpath = b / "manifest.json"
        manifest = json.loads(mpath.read_bytes())
        files = manifest["files"]
        op = data.draw(st.sampled_from(["add", "remove", "rename", "value"]), label="entry op")
        key = data.draw(st.sampled_from(sorted(files)), label="entry")
        hostile = data.draw(st.one_of(st.sampled_from(fz.HOSTILE_PATHS), fz.nasty_text), label="new key")
        real_hash = files[key]
        if op == "add":
            if hostile in files:
                return
            files[hostile] = data.draw(st.one_of(st.just(real_hash), st.sampled_from(["0" * 64, "g" * 64, "", "x"]),
                                                 fz.json_scalars), label="hash")
            what = f"files[{hostile!r}] added = {files[hostile]!r}"
        elif op == "remove":
            del files[key]
            what = f"files[{key!r}] removed"
        elif op == "rename":
            if hostile in files:
                return
            files[hostile] = files.pop(key)
            what = f"files[{key!r}] renamed to {hostile!r}"
        else:
            value = data.draw(st.one_of(fz.json_values, st.sampled_from(["0" * 64, real_hash.upper(), real_hash[:63],
                                                                          real_hash + "0", " " + real_hash])),
                              label="value")
            if value == real_hash:
                return
            files[key] = value
            what = f"files[{key!r}] = {value!r}"
        if recompute:
            try:
                manifest["bundle_id"] = fz.compute_bundle_id(
                    {k: v for k, v in files.items() if isinstance(v, str)})
            except (TypeError, UnicodeEncodeError):  # a hash that is no string, a lone surrogate in a key
                pass
        mpath.write_bytes(fz.encode_text(json.dumps(manifest, indent=2,
                                                    ensure_ascii=data.draw(st.booleans(), label="ascii"))))
        # the manifest no longer matches the files on disk: refused, signed or not
        run_and_check(command, a, b, work, bases, signed, True, f"manifest {what}; id recomputed: {recompute}",
                      {1, 2})


# --- P3 and rendering of hostile text ----------------------------------------------------------------

def _hostile_items(draw, b: Path) -> str:
    """Put hostile text into titles, units, descriptions, captions and table cells of the items."""
    done = []
    for rel in fz.ITEM_FILES:
        item = json.loads((b / rel).read_bytes())
        for name, entry in item["metrics"].items():
            for f in ("unit", "description"):
                if draw(st.booleans(), label=f"{rel} {name}.{f}?"):
                    entry[f] = draw(fz.nasty_text, label=f"{rel} {name}.{f}")
                    done.append(f"{rel}: {name}.{f}={entry[f]!r}")
        for f in ("title", "summary", "text", "method"):
            if draw(st.booleans(), label=f"{rel} {f}?"):
                item[f] = draw(fz.nasty_text, label=f"{rel} {f}")
                done.append(f"{rel}: {f}={item[f]!r}")
        for t in item["tables"]:
            t["title"] = draw(fz.nasty_text, label=f"{rel} table title")
            t["rows"][0][0] = draw(fz.nasty_text, label=f"{rel} cell")
            done.append(f"{rel}: table title={t['title']!r} cell={t['rows'][0][0]!r}")
        for fig in item["figures"]:
            fig["caption"] = draw(fz.nasty_text, label=f"{rel} caption")
            done.append(f"{rel}: caption={fig['caption']!r}")
        (b / rel).write_bytes(fz.encode_text(json.dumps(item, indent=2,
                                                        ensure_ascii=draw(st.booleans(), label="ascii"))))
    return "; ".join(done)


def _hostile_policy(draw, work: Path) -> tuple[Path, str]:
    """A gate policy with hostile ``source`` texts; sometimes a hostile metric address, a
    threshold of another type or size (also as raw YAML: tags, aliases, 400-digit ints)."""
    policy = json.loads(json.dumps(fz.POLICY))
    for c in policy["checks"]:
        c["source"] = draw(fz.nasty_text, label="policy source")
    if draw(st.booleans(), label="extra check on a hostile metric address"):
        policy["checks"].append({"metric": "ksvd.fit." + draw(fz.nasty_text, label="metric"), "<=": 1e308,
                                 "severity": "warning", "source": draw(fz.nasty_text, label="source")})
    threshold = draw(st.sampled_from(["keep", "value", "yaml"]), label="first threshold")
    marker = "THRESHOLD_MARKER_5c1e"
    if threshold == "value":
        policy["checks"][0][">="] = draw(fz.json_scalars.filter(lambda v: v == v), label="threshold")
    elif threshold == "yaml":
        policy["checks"][0][">="] = marker
    path = work / "hostile-policy.yaml"
    try:
        text = yaml.safe_dump(policy, allow_unicode=draw(st.booleans(), label="unicode"))
    except yaml.YAMLError:
        text = yaml.safe_dump(policy)
    if threshold == "yaml":
        text = text.replace(marker, draw(st.sampled_from(fz.YAML_PAYLOADS), label="threshold YAML"), 1)
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    shown = [c.get("source") for c in policy["checks"]] + [policy["checks"][0][">="]]
    return path, json.dumps(shown, ensure_ascii=True, default=str)


@given(data=st.data())
def test_gate_junit_is_well_formed_whatever_the_text(bases, data):
    """P3: the JUnit report parses, with hostile units, titles and policy sources (and P1; P2 for
    the tampered signed bundle read with --no-verify)."""
    signed = data.draw(st.booleans(), label="signed")
    with example_dir(bases) as work:
        _, b = _pair(bases, work, signed)
        what = _hostile_items(data.draw, b)
        fz.rehash(b, recompute_id=True)  # unsigned: a legitimately different bundle; signed: tampered
        policy, sources = _hostile_policy(data.draw, work)
        note(f"items: {what}; policy sources and first threshold: {sources}")
        for extra in ([], ["--no-verify"]):
            junit = work / f"junit{len(extra)}.xml"
            run = fz.run_cli(["gate", str(b), "--policy", str(policy), "--junit", str(junit), *extra])
            label = "gate " + " ".join(extra)
            if run.escaped is not None or run.rc not in (0, 1, 2):
                raise failure(f"P1 {label} exit{run.rc} at {run.bug_site()}",
                              f"P1 broken; hostile text: {what}; sources {sources}\n" + _describe(run, work))
            if signed and run.rc not in ({1, 2} if extra else {2}):
                raise failure(f"P2 {label} exit{run.rc}", f"P2 broken: tampered signed bundle\n" + _describe(run, work))
            bad = check_outputs(run, work)
            if bad:
                raise failure(f"P3 {label}", f"P3 broken: {bad}; hostile text: {what}; sources {sources}\n"
                              + _describe(run, work))


@settings(max_examples=SLOW_EXAMPLES)
@given(data=st.data())
def test_render_pdf_with_hostile_text(bases, data):
    """P1 for the full render (HTML and PDF) of a bundle holding hostile text; the PDF is a PDF."""
    with example_dir(bases) as work:
        _, b = _pair(bases, work, False)
        what = _hostile_items(data.draw, b)
        fz.rehash(b, recompute_id=True)
        run = fz.run_cli(["render", str(b), "--force"], timeout=180)
        if run.escaped is not None or run.rc not in (0, 1, 2):
            raise failure(f"P1 render-pdf exit{run.rc} at {run.bug_site()}",
                          f"P1 broken; hostile text: {what}\n" + _describe(run, work))
        if run.rc == 0 and not (b / "dossier.pdf").read_bytes().startswith(b"%PDF-"):
            raise failure("P3 render-pdf", f"dossier.pdf is not a PDF; hostile text: {what}")


# --- what the fuzzing found, kept as fixed examples ------------------------------------------------

def _set_json(rel: str, path: tuple, value):
    def apply(b: Path) -> None:
        obj = json.loads((b / rel).read_bytes())
        fz.set_at(obj, path, value)
        (b / rel).write_text(json.dumps(obj, indent=2))
    return apply


def _replace_text(rel: str, old: str, new: str):
    def apply(b: Path) -> None:
        text = (b / rel).read_text()
        assert old in text, f"{rel} no longer holds {old!r}: update this example"
        (b / rel).write_text(text.replace(old, new, 1))
    return apply


def _delete_yaml(rel: str, path: tuple):
    def apply(b: Path) -> None:
        doc = yaml.safe_load((b / rel).read_text())
        fz.delete_at(doc, path)
        (b / rel).write_text(yaml.safe_dump(doc, sort_keys=False))
    return apply


#: minimal mutations hypothesis found that made a command exit 3; each gives a consistently
#: re-hashed unsigned bundle (a legitimately different one: only P1 applies)
FOUND = {
    "item figures is true": _set_json("items/ksvd.fit.json", ("figures",), True),
    "item objectives is an int": _set_json("items/ksvd.fit.json", ("objectives",), 7),
    "item claims is true": _set_json("items/reliance.split.json", ("claims",), True),
    "trace int of 5000 digits": _replace_text("trace/catalogue.yaml", "id: easa-ai-cp-issue02", "id: " + "1" * 5000),
    "claims threshold an int beyond a float": _replace_text("trace/claims.yaml", '">=": 0.9', '">=": 1' + "0" * 400),
    "catalogue without its title": _delete_yaml("trace/catalogue.yaml", ("catalogue", "title")),
}


@pytest.mark.parametrize("name", sorted(FOUND))
def test_mutations_found_by_fuzzing(bases, name):
    """P1 for every command on each mutation in FOUND; all failing commands are reported at once."""
    problems = []
    for command in COMMANDS:
        with example_dir(bases) as work:
            a, b = _pair(bases, work, False)
            FOUND[name](b)
            fz.rehash(b, recompute_id=True)
            try:
                run_and_check(command, a, b, work, bases, False, False, name)
            except AssertionError as e:
                problems.append(str(e).replace(str(work), "$W"))
    assert not problems, f"{len(problems)} command(s) broke a property:\n\n" + "\n\n".join(problems)


@pytest.mark.parametrize("threshold", ["1" + "0" * 400, "0x" + "f" * 300, "1" * 5000])
def test_policy_threshold_found_by_fuzzing(bases, threshold):
    """P1 for gate and summary given a policy whose threshold is an int no float holds."""
    with example_dir(bases) as work:
        _, b = _pair(bases, work, False)
        policy = work / "policy.yaml"
        policy.write_text(f'checks:\n  - metric: ksvd.fit.variance_explained\n    ">=": {threshold}\n')
        for argv in (["gate", str(b), "--policy", str(policy), "--junit", str(work / "j.xml")],
                     ["summary", str(b), "--policy", str(policy)]):
            run = fz.run_cli(argv)
            assert run.escaped is None and run.rc in (0, 1, 2), _describe(run, work)
