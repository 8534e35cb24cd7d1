"""transcg.io: atomic writes leave no temp files and give files the mode the umask asks for."""

import os
import stat

import numpy as np
import pytest

from transcg.io import atomic_path, atomic_save_npy, atomic_write_png, atomic_write_text


@pytest.fixture
def umask():
    def set_(mask):
        os.umask(mask)
    before = os.umask(0o022)
    yield set_
    os.umask(before)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_files_honour_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    written = [atomic_write_text(tmp_path / "a.json", "{}"), atomic_save_npy(tmp_path / "b.npy", np.zeros(3)),
               atomic_write_png(tmp_path / "c.png", np.zeros((4, 4), np.uint8))]
    with atomic_path(tmp_path / "d.npz", suffix=".npz") as tmp:
        np.savez(tmp, x=np.ones(2))
    written.append(tmp_path / "d.npz")
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == mode, path.name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.npy", "c.png", "d.npz"]


def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    target = atomic_write_text(tmp_path / "x.txt", "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["x.txt"]
