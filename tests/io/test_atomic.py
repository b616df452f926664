"""summary.json and the other JSON outputs: standard JSON (non-finite floats as null), floats kept to
the digits that carry information, numpy values converted; atomic writes synced in a second thread."""

from __future__ import annotations

import json

import numpy as np
import pytest

from twin.io.atomic import JSON_DIGITS, atomic_write_json


def test_floats_lose_their_rounding_noise_and_keep_their_digits(tmp_path):
    values = {
        "noise": 0.1 * 3 * 100,
        "six_sigfigs_of_1e-11": 1.23456e-11,
        "long": 1.0020627479425537,
        "nan": float("nan"),
        "inf": np.inf,
        "array": np.array([1 / 3, 2.0]),
        "int": 3,
        "flag": True,
    }
    p = atomic_write_json(tmp_path / "s.json", values)
    s = json.loads(p.read_text())
    assert s["noise"] == 30.0 and 0.1 * 3 * 100 != 30.0  # 30.000000000000004 in float arithmetic
    assert s["six_sigfigs_of_1e-11"] == 1.23456e-11
    assert abs(s["long"] / 1.0020627479425537 - 1) < 10 ** (1 - JSON_DIGITS)
    assert s["nan"] is None and s["inf"] is None
    assert s["array"] == [round(1 / 3, JSON_DIGITS), 2.0] and s["int"] == 3 and s["flag"] is True


def test_synced_in_background_names_every_file_at_the_block_end(tmp_path, monkeypatch):
    """Inside synced_in_background the wait for the disk and the rename happen in a second thread: at
    the block's end every file has its name and content, no temporary file is left, and the fsync
    happened (once per file) outside the writing thread."""
    import os
    import threading

    from twin.io.atomic import atomic_write_bytes, synced_in_background

    synced_in = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced_in.append(threading.current_thread().name), real(fd))[1])
    with synced_in_background():
        for k in range(4):
            atomic_write_bytes(tmp_path / f"f{k}.bin", bytes([k]) * 1000)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f0.bin", "f1.bin", "f2.bin", "f3.bin"]
    assert all((tmp_path / f"f{k}.bin").read_bytes() == bytes([k]) * 1000 for k in range(4))
    assert len(synced_in) == 4 and all(name.startswith("afm-twin-sync") for name in synced_in)
    atomic_write_bytes(tmp_path / "after.bin", b"x")  # outside the block: synced here, at once
    assert synced_in[-1] == threading.current_thread().name and (tmp_path / "after.bin").read_bytes() == b"x"


def test_a_failing_block_still_names_the_files_it_finished(tmp_path):
    from twin.io.atomic import atomic_write_bytes, synced_in_background

    (tmp_path / "old.bin").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="the block's own"):
        with synced_in_background():
            atomic_write_bytes(tmp_path / "done.bin", b"done")
            raise RuntimeError("the block's own error")
    assert (tmp_path / "done.bin").read_bytes() == b"done" and (tmp_path / "old.bin").read_bytes() == b"old"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_a_failed_rename_is_raised_at_the_block_end_and_leaves_the_old_file(tmp_path, monkeypatch):
    import os

    from twin.io.atomic import atomic_write_bytes, synced_in_background

    target = tmp_path / "kept.bin"
    target.write_bytes(b"complete")

    def refuse(src, dst):
        raise PermissionError("no rename today")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(PermissionError, match="no rename today"):
        with synced_in_background():
            atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"complete" and [p.name for p in tmp_path.iterdir()] == ["kept.bin"]


def test_atomic_file_written_as_made_or_not_at_all(tmp_path):
    """atomic_file: the block's writes (read back too, as HDF5 does) become the file at its end; a block
    that fails leaves the earlier file as it was and no temporary file."""
    from twin.io.atomic import atomic_file

    p = tmp_path / "f.bin"
    with atomic_file(p) as fh:
        fh.write(b"abcdef")
        fh.seek(2)
        assert fh.read(2) == b"cd"
    assert p.read_bytes() == b"abcdef"
    with pytest.raises(RuntimeError):
        with atomic_file(p) as fh:
            fh.write(b"half")
            raise RuntimeError("stopped")
    assert p.read_bytes() == b"abcdef"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["f.bin"]
