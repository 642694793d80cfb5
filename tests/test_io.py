"""Atomic result files: whole or absent, with ordinary permissions."""

import json
import os

import pytest

from npbrs.io import atomic_write_json, atomic_write_text


def test_atomic_files_have_the_permissions_of_a_plain_write(tmp_path):
    mask = os.umask(0o022)
    try:
        path = atomic_write_json(tmp_path / "results.json", {"a": 1})
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        assert (path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777) == 0o644
    finally:
        os.umask(mask)
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = atomic_write_text(tmp_path / "out.txt", "old")

    class Unserialisable:
        pass

    with pytest.raises(TypeError):
        atomic_write_json(path, {"bad": Unserialisable()})
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
