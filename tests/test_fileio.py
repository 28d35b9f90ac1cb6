"""Atomic file writes: the whole new file or the old one, never a part, and no leftovers."""

from __future__ import annotations

import os
import stat

import pytest

from rgx.fileio import atomic_file, atomic_write


def test_atomic_write_creates_folders_and_replaces_the_old_file(tmp_path):
    target = tmp_path / "a" / "b" / "out.bin"
    assert atomic_write(target, b"old") == target
    atomic_write(target, b"new")
    assert target.read_bytes() == b"new"
    umask = os.umask(0o022)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o644 & ~umask
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.bin"]


def test_a_writer_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "video.gif"
    target.write_bytes(b"old")
    seen = []

    def write_half() -> None:
        with atomic_file(target, suffix=".partial") as tmp:
            seen.append(tmp)
            tmp.write_bytes(b"half")
            raise RuntimeError("the encoder died")

    with pytest.raises(RuntimeError):
        write_half()
    assert seen[0].parent == tmp_path and seen[0].name.endswith(".partial")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["video.gif"]


def test_a_writer_sees_its_temporary_path_and_the_target_appears_only_at_the_end(tmp_path):
    target = tmp_path / "out.txt"
    with atomic_file(target) as tmp:
        tmp.write_text("done")
        assert not target.exists()
    assert target.read_text() == "done" and not tmp.exists()
