"""Concurrent updates of one bundle's manifest (render, gate, sign) all land."""

import multiprocessing
import sys
import threading

import pytest

from conftest import bundle_from, make_item
from evidence.bundle.store import add_to_manifest, manifest_lock, read_manifest, verify_bundle

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the lock is an flock (fork used here)")


def _add_many(root, tag, n):
    for i in range(n):
        (root / f"{tag}-{i}.txt").write_text(f"{tag} {i}")
        add_to_manifest(root, [f"{tag}-{i}.txt"])


def test_two_processes_adding_files_lose_no_entry(tmp_path):
    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.95})])
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_add_many, args=(root, tag, 40)) for tag in ("gate", "sign")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    listed = read_manifest(root)["files"]
    assert {f"{tag}-{i}.txt" for tag in ("gate", "sign") for i in range(40)} <= set(listed)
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
