"""Concurrent updates of one bundle's manifest (render, gate, sign) all land."""

import multiprocessing
import sys
import threading

import pytest

from conftest import bundle_from, make_item
from evidence.bundle.lock import manifest_lock
from evidence.bundle.manifest import add_to_manifest, read_manifest, verify_bundle

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the lock is an flock (fork used here)")


def _add_many(root, tag, n):
    for i in range(n):
        (root / f"{tag}-{i}.txt").write_text(f"{tag} {i}")
        add_to_manifest(root, [f"{tag}-{i}.txt"])


def _race(root, n=40):
    """Two processes each add ``n`` files to ``root``'s manifest at once; every entry must land."""
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_add_many, args=(root, tag, n)) for tag in ("gate", "sign")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        if p.is_alive():
            p.kill()
        assert p.exitcode == 0
    listed = read_manifest(root)["files"]
    assert {f"{tag}-{i}.txt" for tag in ("gate", "sign") for i in range(n)} <= set(listed)


def test_two_processes_adding_files_lose_no_entry(tmp_path):
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    _race(root)
    assert verify_bundle(root) == []


def test_an_update_waits_for_the_holder_and_the_lock_is_reentrant(tmp_path):
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    (root / "junit.xml").write_text("<testsuites/>")
    done = threading.Event()

    def gate():
        add_to_manifest(root, ["junit.xml"])
        done.set()

    with manifest_lock(root):
        with manifest_lock(root):  # the same thread again: no deadlock
            pass
        t = threading.Thread(target=gate)
        t.start()
        assert not done.wait(0.5)  # blocked while another holds the lock
        assert "junit.xml" not in read_manifest(root)["files"]
    t.join(10)
    assert done.is_set() and "junit.xml" in read_manifest(root)["files"]


def test_where_flock_is_refused_a_lock_file_beside_the_bundle_serialises(tmp_path, monkeypatch):
    """NFS refuses flock on a folder: a record lock on .<bundle>.manifest.lock beside it does the job."""
    import fcntl

    def refused(fd, op):
        raise OSError(9, "Bad file descriptor")

    monkeypatch.setattr(fcntl, "flock", refused)
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    _race(root)
    assert (tmp_path / ".bundle.manifest.lock").is_file() and verify_bundle(root) == []


def _child_adds(root, w):
    import os

    add_to_manifest(root, ["junit.xml"])  # would deadlock on the parent's lock, or skip it, without the fork hook
    os.write(w, b"ok")


def test_a_forked_child_takes_the_lock_afresh(tmp_path):
    import os

    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    (root / "junit.xml").write_text("<testsuites/>")
    r, w = os.pipe()
    with manifest_lock(root):
        child = multiprocessing.get_context("fork").Process(target=_child_adds, args=(root, w))
        child.start()
        child.join(0.5)
        assert child.is_alive()  # waits for the parent's lock (it did not inherit it as held)
    child.join(20)
    if child.is_alive():
        child.kill()
    assert os.read(r, 2) == b"ok" and "junit.xml" in read_manifest(root)["files"]
