"""A write that fails (a full disk, a file-size limit, a read-only folder) is a user-facing
error: exit 2 with a message naming the file asked for and the reason, no temporary or
half-written file left, the previous output unchanged.

Real EFBIG: the commands run in a subprocess under ``RLIMIT_FSIZE`` (Python ignores
SIGXFSZ, so the write raises). ENOSPC and friends: injected with monkeypatch.
"""

from __future__ import annotations

import errno
import hashlib
import os
import pickle
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.cli import main
from evidence.errors import UserError
from evidence.fsutil import WriteError, atomic_path, make_temp_dir, replace_dir, write_bytes_atomic

SYNTH = ["--images-per-domain", "4", "--seed", "3", "--size", "96x80"]


def _limited(args, limit: int, cwd: Path) -> subprocess.CompletedProcess:
    """``evidence ARGS`` in a child process whose files may not grow past ``limit`` bytes."""
    def preexec():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code = "import sys\nfrom evidence.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    import evidence

    src = str(Path(evidence.__file__).resolve().parent.parent)  # the evidence under test, not another install
    env = dict(os.environ, EVIDENCE_RENDER_INPROCESS="",
               PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=cwd, preexec_fn=preexec,
                          capture_output=True, text=True, timeout=300, env=env)


def _leftovers(folder: Path) -> list[str]:
    """Temporary files and render scratch folders under ``folder``."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.name.endswith(".tmp") or p.name.startswith(".render") or ".tmp" in p.name
                  or p.name.endswith(".old") or p.name.endswith(".previous"))


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _refused(proc: subprocess.CompletedProcess, *names: str) -> str:
    err = proc.stderr
    assert proc.returncode == 2, (proc.returncode, err)
    assert "Traceback" not in err, err
    assert "EFBIG" in err and "File too large" in err, err
    assert any(n in err for n in names), (names, err)
    return err


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("write_errors")
    stage = tmp / "stage"
    fig = svg_figure(stage, "ok.svg", "fine")
    items = [make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"],
                       figures=[fig]),
             make_item("reliance.split", {"content_share": 0.8}, claims=["CLM-REL"], objectives=["HF-01"])]
    return bundle_from(tmp, items, stage)


# ----------------------------------------------------------------------------- real EFBIG, real commands


def test_render_under_a_file_size_limit_leaves_the_bundle_as_it_was(bundle, tmp_path):
    before = _snapshot(bundle)
    proc = _limited(["render", bundle], 3000, tmp_path)
    err = _refused(proc, f"{bundle}/dossier.html", f"{bundle}/dossier.pdf")
    assert ".render" not in err  # the file asked for, not its scratch copy
    assert "nothing was written" in err
    assert _snapshot(bundle) == before and not _leftovers(bundle)
    assert main(["verify", str(bundle)]) == 0

    # a dossier already there survives a failed --force render byte for byte
    assert main(["render", str(bundle)]) == 0
    rendered = _snapshot(bundle)
    sizes = {n: (bundle / n).stat().st_size for n in ("dossier.html", "dossier.pdf")}
    small, big = sorted(sizes, key=sizes.get)
    for limit, failing in ((1000, (small, big)), ((sizes[small] + sizes[big]) // 2, (big,))):
        proc = _limited(["render", bundle, "--force"], limit, tmp_path)
        err = _refused(proc, *(f"{bundle}/{n}: cannot write" for n in failing))
        assert ".render" not in err
        assert _snapshot(bundle) == rendered and not _leftovers(bundle)
    assert main(["verify", str(bundle)]) == 0


def test_pack_gate_argument_under_a_file_size_limit(bundle, tmp_path):
    before = _snapshot(bundle)
    out = tmp_path / "out"
    out.mkdir()
    tar = out / "b.tar.gz"
    _refused(_limited(["pack", bundle, "--out", tar], 500, tmp_path), str(tar))
    assert not tar.exists() and not _leftovers(out)

    junit = out / "junit.xml"
    _refused(_limited(["gate", bundle, "--junit", junit], 100, tmp_path), str(junit))
    assert not junit.exists() and not _leftovers(out)
    assert main(["gate", str(bundle), "--junit", str(junit)]) in (0, 1)  # 1: checks of absent items
    old = junit.read_bytes()
    _refused(_limited(["gate", bundle, "--junit", junit], 100, tmp_path), str(junit))
    assert junit.read_bytes() == old and not _leftovers(out)

    arg = out / "argument.gsn.yaml"
    _refused(_limited(["argument", bundle, "--out", arg], 200, tmp_path), str(arg))
    assert not arg.exists() and not _leftovers(out)
    assert _snapshot(bundle) == before and not _leftovers(bundle)


def test_keygen_and_sign_under_a_file_size_limit(bundle, tmp_path):
    keys = tmp_path / "keys"
    key = keys / "k"
    _refused(_limited(["keygen", "--out", key], 50, tmp_path), str(key))
    assert not keys.exists() or not any(keys.iterdir())  # no half pair, no temporary file

    assert main(["keygen", "--out", str(key)]) == 0
    pair = _snapshot(keys)
    _refused(_limited(["keygen", "--out", key, "--force"], 50, tmp_path), str(key))
    assert _snapshot(keys) == pair and sorted(p.name for p in keys.iterdir()) == ["k", "k.pub"]

    before = _snapshot(bundle)
    _refused(_limited(["sign", bundle, "--key", key], 100, tmp_path), f"{bundle}/signature.json")
    assert _snapshot(bundle) == before and not _leftovers(bundle)
    assert main(["verify", str(bundle)]) == 0


def test_data_synth_under_a_file_size_limit_leaves_no_dataset(tmp_path):
    out = tmp_path / "ds"
    proc = _limited(["data", "synth", "--out", out, *SYNTH], 2000, tmp_path)
    err = _refused(proc, str(out))
    assert ".png" in err and ".tmp" not in err and f"nothing is left of the dataset in {out}" in err
    assert not out.exists() or not any(out.rglob("*"))
    # the same command runs again as it is
    assert main(["data", "synth", "--out", str(out), *SYNTH]) == 0


# ----------------------------------------------------------------------------- injected ENOSPC


def _enospc(*a, **k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("where", ["write", "fsync", "replace"])
def test_atomic_write_failures_name_the_path_and_leave_the_old_file(tmp_path, monkeypatch, where):
    target = tmp_path / "sub" / "x.json"
    write_bytes_atomic(target, b"old")
    if where == "write":
        real_open = open

        class Full:
            def __init__(self, f):
                self.f = f

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.f.close()

            def write(self, data):
                self.f.write(data[:1])
                _enospc()

            def __getattr__(self, name):
                return getattr(self.f, name)

        monkeypatch.setattr("builtins.open", lambda p, *a, **k: Full(real_open(p, *a, **k)))
    elif where == "fsync":
        monkeypatch.setattr(os, "fsync", _enospc)
    else:
        monkeypatch.setattr(os, "replace", _enospc)
    with pytest.raises(WriteError) as info:
        write_bytes_atomic(target, b"new and longer")
    monkeypatch.undo()
    msg = str(info.value)
    assert msg == (f"{target}: cannot write: No space left on device (ENOSPC); nothing was written, "
                   f"free space and run again")
    assert target.read_bytes() == b"old" and sorted(p.name for p in target.parent.iterdir()) == ["x.json"]


def test_atomic_path_converts_write_errors_of_the_writer_only(tmp_path):
    target = tmp_path / "f.pdf"
    for err in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EACCES):
        with pytest.raises(WriteError, match=rf"^{target}: cannot write: .*\({errno.errorcode[err]}\)"):
            with atomic_path(target) as tmp:
                tmp.write_bytes(b"half")
                raise OSError(err, os.strerror(err))  # a library (WeasyPrint, np.save) writing tmp
        assert not any(tmp_path.iterdir())
    # an error about another file is not this file's write error: raised as it is
    other = tmp_path / "input.svg"
    with pytest.raises(FileNotFoundError) as info:
        with atomic_path(target):
            other.read_bytes()
    assert not isinstance(info.value, UserError) and not any(tmp_path.iterdir())
    # a folder that cannot be made (a file is in the way)
    (tmp_path / "plain").write_text("a file, not a folder")
    with pytest.raises(WriteError, match=rf"^{tmp_path}/plain/x: cannot write here"):
        write_bytes_atomic(tmp_path / "plain" / "x", b"")


def test_write_error_survives_pickling_and_relocates():
    e = WriteError(Path("/b/.render-1/dossier.pdf"), "No space left on device (ENOSPC)", errno.ENOSPC)
    back = pickle.loads(pickle.dumps(e))
    assert isinstance(back, WriteError) and str(back) == str(e) and back.errno == errno.ENOSPC
    moved = back.relocated({Path("/b/.render-1/dossier.pdf"): Path("/b/dossier.pdf")})
    assert str(moved).startswith("/b/dossier.pdf: cannot write: No space left on device (ENOSPC)")
    assert back.relocated({}) is back


def test_replace_dir_puts_the_old_folder_back(tmp_path, monkeypatch):
    src, dst = tmp_path / "new", tmp_path / "dst"
    src.mkdir()
    (src / "a").write_text("new")
    dst.mkdir()
    (dst / "a").write_text("old")
    real = os.replace
    calls = []

    def second_fails(a, b):
        calls.append((a, b))
        if len(calls) == 2:
            _enospc()
        return real(a, b)

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(WriteError, match=rf"^{dst}: cannot write: No space left on device \(ENOSPC\); {dst} is unchanged"):
        replace_dir(src, dst)
    monkeypatch.undo()
    assert (dst / "a").read_text() == "old" and (src / "a").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "new"]


def test_make_temp_dir_names_the_parent(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "mkdtemp", _enospc)
    with pytest.raises(WriteError, match=rf"^{tmp_path}: cannot write here: No space left on device"):
        make_temp_dir(tmp_path, ".x-")


def test_render_enospc_in_the_pdf_process_and_in_the_commit(bundle, monkeypatch, capsys):
    """The PDF is written in a forked child: its write error comes back naming the bundle's file.
    A failed move at the commit puts every previous file back."""
    assert main(["render", str(bundle), "--force"]) == 0
    capsys.readouterr()
    before = _snapshot(bundle)
    real = os.replace

    def full_for(name):
        def replace(a, b):
            if Path(a).name.startswith(f".{name}.") or (Path(b).name == name and Path(b).parent == bundle):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(a), None, str(b))
            return real(a, b)
        return replace

    monkeypatch.setattr(os, "replace", full_for("dossier.pdf"))
    assert main(["render", str(bundle), "--force"]) == 2
    err = capsys.readouterr().err
    assert f"error: {bundle}/dossier.pdf: cannot write: No space left on device (ENOSPC)" in err, err
    assert _snapshot(bundle) == before and not _leftovers(bundle)

    # the moves into the bundle: the manifest fails last, the dossier is rolled back
    def manifest_full(a, b):
        if Path(b) == bundle / "manifest.json" and Path(a).name == "manifest.json" and ".render" in str(a):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(a), None, str(b))
        return real(a, b)

    monkeypatch.setattr(os, "replace", manifest_full)
    assert main(["render", str(bundle), "--force", "--no-pdf"]) == 2
    err = capsys.readouterr().err
    assert "No space left on device (ENOSPC)" in err and "Traceback" not in err, err
    monkeypatch.undo()
    assert _snapshot(bundle) == before and not _leftovers(bundle)
    assert main(["verify", str(bundle)]) == 0


def test_synth_enospc_on_a_csv_removes_the_images(tmp_path, monkeypatch, capsys):
    out = tmp_path / "ds"
    real = os.replace

    def csv_full(a, b):
        if Path(b).name == "metadata_synth_val.csv":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(a), None, str(b))
        return real(a, b)

    monkeypatch.setattr(os, "replace", csv_full)
    assert main(["data", "synth", "--out", str(out), *SYNTH]) == 2
    err = capsys.readouterr().err
    assert f"{out}/metadata_synth_val.csv: cannot write: No space left on device (ENOSPC)" in err, err
    assert f"nothing is left of the dataset in {out}" in err
    assert not out.exists()


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EFBIG, errno.EROFS, errno.EDQUOT, errno.EACCES, errno.EPERM,
                                 errno.ENAMETOOLONG, errno.EMFILE])
def test_cli_exits_2_on_environment_os_errors_without_a_file_name(monkeypatch, capsys, err):
    import evidence.cli.signing as signing

    def raises(a):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(signing, "_cmd_keygen", raises)
    assert main(["keygen", "--out", "k"]) == 2
    out = capsys.readouterr().err
    assert f"({errno.errorcode[err]})" in out and "Traceback" not in out, out

    def wrapped(a):  # a library that wraps the OSError it met into its own error
        try:
            raises(a)
        except OSError as e:
            raise RuntimeError("write failed") from e

    monkeypatch.setattr(signing, "_cmd_keygen", wrapped)
    assert main(["keygen", "--out", "k"]) == 2
    assert f"({errno.errorcode[err]})" in capsys.readouterr().err


def test_cli_other_os_errors_without_a_file_name_are_still_bugs(monkeypatch, capsys):
    import evidence.cli.signing as signing

    def raises(a):
        raise OSError(errno.EBADF, os.strerror(errno.EBADF))

    monkeypatch.setattr(signing, "_cmd_keygen", raises)
    assert main(["keygen", "--out", "k"]) == 3
    assert "Traceback" in capsys.readouterr().err


def test_keygen_enospc_on_the_public_key_leaves_no_half_pair(tmp_path, monkeypatch, capsys):
    keys = tmp_path / "keys"
    assert main(["keygen", "--out", str(keys / "k")]) == 0
    pair = _snapshot(keys)
    real = os.fdopen
    calls = []

    def second_fails(fd, *a, **k):
        calls.append(fd)
        f = real(fd, *a, **k)
        if len(calls) == 2:
            f.write = _enospc
        return f

    monkeypatch.setattr(os, "fdopen", second_fails)
    assert main(["keygen", "--out", str(keys / "k"), "--force"]) == 2
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert f"{keys}/k.pub: cannot write: No space left on device (ENOSPC)" in err, err
    assert _snapshot(keys) == pair and sorted(p.name for p in keys.iterdir()) == ["k", "k.pub"]


# ----------------------------------------------------------------------------- keygen --out a folder


@pytest.mark.parametrize("out", [".", "/", "..", "", "keys/", "existing"])
def test_keygen_refuses_a_folder_or_no_file_name(tmp_path, monkeypatch, capsys, out):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "existing").mkdir()
    assert main(["keygen", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "is a directory or names no file" in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]
    assert not any((tmp_path / "existing").iterdir())


def test_a_writer_wrapping_the_os_error_still_names_the_path(tmp_path):
    """torch.save reports a failed write as a RuntimeError whose context is the OSError."""
    target = tmp_path / "model.pt"
    with pytest.raises(WriteError, match=rf"^{target}: cannot write: File too large \(EFBIG\)"):
        with atomic_path(target):
            try:
                raise OSError(errno.EFBIG, os.strerror(errno.EFBIG))
            except OSError:
                raise RuntimeError("[enforce fail at inline_container.cc] unexpected pos")
    assert not any(tmp_path.iterdir())
    with pytest.raises(RuntimeError):  # a plain bug stays a bug
        with atomic_path(target):
            raise RuntimeError("bug")
    assert not any(tmp_path.iterdir())
