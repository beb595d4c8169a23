"""Run-folder files: atomic writes honour the umask and leave nothing behind."""

from __future__ import annotations

import os
import stat

import pytest

from jaxuam.runio import atomic_write_bytes, atomic_write_text, write_json


@pytest.fixture
def umask():
    """Set the process umask for one test and restore the old one afterwards."""
    old = os.umask(0o022)
    try:
        yield lambda mask: os.umask(mask)
    finally:
        os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_write_honours_umask_022(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "policy.json"
    atomic_write_bytes(target, b"{}\n")
    assert target.read_bytes() == b"{}\n"
    assert _mode(target) == 0o644  # tempfile.mkstemp alone gives 0o600


@pytest.mark.parametrize("mask, expected", [(0o077, 0o600), (0o002, 0o664), (0o027, 0o640)])
def test_atomic_write_follows_whatever_the_umask_is(tmp_path, umask, mask, expected):
    umask(mask)
    target = tmp_path / "metrics.csv"
    atomic_write_text(target, "a,b\n1,2\n")
    assert _mode(target) == expected
    assert os.umask(mask) == mask  # writing did not change the umask


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "config.json"
    write_json(target, {"a": 1})
    write_json(target, {"a": 2})
    assert target.read_text() == '{\n  "a": 2\n}\n'
    assert _mode(target) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "policy.msgpack"
    atomic_write_bytes(target, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.msgpack"]
