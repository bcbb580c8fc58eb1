"""storage.durable: atomic replacement, clean-up on failure, permissions that follow the umask."""

import os
import stat

import pytest

from taichi_dem.storage.durable import atomic_write, atomic_write_bytes, temp_path


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    p = tmp_path / "sub" / "a.bin"
    atomic_write_bytes(p, b"one")
    atomic_write_bytes(p, b"two", fsync=True)
    assert p.read_bytes() == b"two"
    assert sorted(os.listdir(p.parent)) == ["a.bin"]


def test_failed_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")

    def half(tmp):
        tmp.write_text("partial")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(p, half)
    assert p.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["a.txt"]


def test_suffix_for_format_sniffing_writers(tmp_path):
    seen = []
    atomic_write(tmp_path / "f.png", lambda tmp: (seen.append(tmp.name), tmp.write_bytes(b"x")),
                 suffix=".png")
    assert seen[0].endswith(".png") and (tmp_path / "f.png").read_bytes() == b"x"


def test_permissions_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a", b"x")
        t = temp_path(tmp_path / "b")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o644
    assert stat.S_IMODE(t.stat().st_mode) == 0o644 and t.name.startswith(".b.")
