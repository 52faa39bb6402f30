"""safe_join with a folder cache (one dataset load) gives exactly what it gives without one: the
same path or the same refusal, links inside and outside the root, "." and ".." included."""

import os

import pytest

from evidence.errors import UserError
from evidence.fsutil import DirCache, safe_join

RELS = ["images/a/x.png", "images/esc/secret", "images/a/lnk.png", "images/a/../a/x.png",
        "images/deeplink/../secret", "images/inlink/x.png", "../out/secret", "images/./a/x.png", "images/a/",
        "images/a/nope.png", ".", "images//a/x.png", "images/inlink/../../images/a/x.png"]


@pytest.fixture
def root(tmp_path):
    root = tmp_path / "root"
    (root / "images" / "a").mkdir(parents=True)
    (tmp_path / "out" / "deep").mkdir(parents=True)
    (root / "images" / "a" / "x.png").write_text("x")
    (tmp_path / "out" / "secret").write_text("s")
    os.symlink(tmp_path / "out", root / "images" / "esc")  # a folder link out of the root
    os.symlink(tmp_path / "out" / "secret", root / "images" / "a" / "lnk.png")  # a file link out of it
    os.symlink(tmp_path / "out" / "deep", root / "images" / "deeplink")  # ".." after it leaves the root
    os.symlink(root / "images" / "a", root / "images" / "inlink")  # a link that stays inside
    return root


def _join(root, rel, dirs):
    try:
        return str(safe_join(root, rel, dirs))
    except UserError:
        return "refused"


@pytest.mark.parametrize("rel", RELS)
def test_the_cache_changes_nothing(root, rel):
    dirs = DirCache()
    assert _join(root, rel, dirs) == _join(root, rel, None)
    assert _join(root, rel, dirs) == _join(root, rel, None)  # and again from a warm cache


def test_links_out_of_the_root_are_refused_with_the_cache(root):
    dirs = DirCache()
    for rel in ("images/esc/secret", "images/a/lnk.png", "images/deeplink/../secret", "../out/secret"):
        with pytest.raises(UserError, match="escapes"):
            safe_join(root, rel, dirs)
    with pytest.raises(UserError, match="absolute"):
        safe_join(root, str(root / "images/a/x.png"), dirs)
