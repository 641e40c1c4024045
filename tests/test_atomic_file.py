"""shared/atomic_file.py: a file is replaced whole or not at all."""

from __future__ import annotations

import os
import stat

import pytest

from shared.atomic_file import atomic_path


def test_a_completed_write_replaces_the_file_with_ordinary_permissions(tmp_path):
    target = tmp_path / "graph.graphml"
    target.write_text("old")
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        tmp.write_text("new")
        assert target.read_text() == "old"  # nothing visible until the write completes
    assert target.read_text() == "new"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["graph.graphml"]


def test_a_failed_write_leaves_the_earlier_file_and_no_leftovers(tmp_path):
    target = tmp_path / "query.rrd"
    target.write_bytes(b"earlier")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("the writer failed")
    assert target.read_bytes() == b"earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["query.rrd"]
