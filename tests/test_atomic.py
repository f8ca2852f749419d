"""gtajax.atomic: a file is replaced whole or not at all, and no temporary file is left behind."""
from __future__ import annotations

import json
import threading

import pytest

from gtajax import atomic


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "f.json"
    atomic.write_json(str(p), {"a": 1})

    def half(f):
        f.write(b"{\"a\": ")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic.atomic_write(str(p), half)
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["f.json"]


def test_atomic_path_replaces_on_success_only(tmp_path):
    p = tmp_path / "r.rrd"
    with atomic.atomic_path(str(p)) as tmp:
        assert tmp != str(p) and tmp.startswith(str(p) + ".tmp.")
        open(tmp, "wb").write(b"new")
        assert not p.exists()  # invisible until the block ends
    assert p.read_bytes() == b"new"
    with pytest.raises(ValueError):
        with atomic.atomic_path(str(p)) as tmp:
            open(tmp, "wb").write(b"half")
            raise ValueError
    assert p.read_bytes() == b"new" and [q.name for q in tmp_path.iterdir()] == ["r.rrd"]


def test_threads_writing_one_file_never_share_a_temporary(tmp_path):
    p = str(tmp_path / "t.txt")
    names = set()
    errors = []

    def work(i):
        try:
            names.add(atomic.temp_name(p))
            for _ in range(20):
                atomic.write_text(p, f"{i}\n" * 100)
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    ts = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert not errors and len(names) == 4
    lines = open(p).read().splitlines()
    assert len(lines) == 100 and len(set(lines)) == 1  # one writer's whole file
