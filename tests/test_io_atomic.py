"""The one atomic-write helper: complete files or nothing, permissions kept, no temporary left."""

from __future__ import annotations

import json
import os

import pytest

from ppnn.io.atomic import PendingFile, atomic_dir, atomic_path, atomic_write, write_json_atomic, write_text_atomic


def test_success_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    write_text_atomic(target, "one")
    write_text_atomic(target, "two")
    assert target.read_text() == "two"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]


def test_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_write(target) as fh:
            fh.write('{"a": 2')  # half a document
            raise RuntimeError("boom")
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_new_file_gets_umask_permissions_and_replaced_file_keeps_its_own(tmp_path):
    umask = os.umask(0o022)
    try:
        fresh = write_text_atomic(tmp_path / "fresh.txt", "x")
        assert fresh.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600
        old = tmp_path / "old.txt"
        old.write_text("old")
        old.chmod(0o640)
        write_text_atomic(old, "new")
        assert old.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(umask)


def test_atomic_path_for_libraries_that_open_by_name(tmp_path):
    target = tmp_path / "data.bin"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".data.bin.") and tmp.exists()
        tmp.write_bytes(b"\x00\x01")
        assert not target.exists()  # nothing under the final name until the block ends
    assert target.read_bytes() == b"\x00\x01"


def test_pending_file_discard_and_commit_once(tmp_path):
    p = PendingFile(tmp_path / "x.h5")
    p.tmp.write_bytes(b"abc")
    p.discard()
    assert not p.tmp.exists() and not (tmp_path / "x.h5").exists()
    q = PendingFile(tmp_path / "x.h5")
    q.tmp.write_bytes(b"abc")
    assert q.commit() == tmp_path / "x.h5" and q.commit() == tmp_path / "x.h5"
    assert (tmp_path / "x.h5").read_bytes() == b"abc"


def test_atomic_write_refuses_append_mode(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_write(tmp_path / "a", "a"):
            pass


def test_atomic_dir_swaps_a_whole_folder(tmp_path):
    target = tmp_path / "model"
    with atomic_dir(target) as d:
        (d / "meta.json").write_text("{}")
        (d / "weights").write_bytes(b"1")
    assert sorted(p.name for p in target.iterdir()) == ["meta.json", "weights"]
    assert target.stat().st_mode & 0o777 == 0o755 and (target / "weights").stat().st_mode & 0o777 == 0o644
    with pytest.raises(FileExistsError):
        with atomic_dir(target) as d:
            (d / "meta.json").write_text('{"v": 2}')
    with pytest.raises(RuntimeError):
        with atomic_dir(target, replace=True) as d:
            (d / "meta.json").write_text('{"v": 3}')
            raise RuntimeError("half a model")
    assert (target / "meta.json").read_text() == "{}"
    with atomic_dir(target, replace=True) as d:
        (d / "meta.json").write_text('{"v": 4}')
    assert sorted(p.name for p in target.iterdir()) == ["meta.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]  # no temporary or backup left
