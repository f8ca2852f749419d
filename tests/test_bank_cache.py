"""The disk cache of built kitchens (gtajax.bank_cache, issue 25): bit-identical to a fresh build,
corrupt or stale entries rebuilt and replaced, the GTAJAX_BANK_CACHE switch, atomic writes."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from gtajax import bank_cache as BC

KITCHEN, RES = "kitchen_06", 16  # the smallest built-in kitchen, 16 px: ≈ 1.5 MB an entry


def _arrays(scene) -> dict:
    return {k: np.asarray(v) for k, v in BC._scene_arrays(scene).items()}


def _same_scene(a, b) -> None:
    """Every array of the two scenes equal bit for bit (dtype, shape, bytes), and the rest equal."""
    for name in BC.ARRAYS:
        x, y = _arrays(a)[name], _arrays(b)[name]
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    for name in a.static._fields:
        x, y = np.asarray(getattr(a.static, name)), np.asarray(getattr(b.static, name))
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
    assert type(a.cache_depth) is type(b.cache_depth) and type(a.cache_rgbc) is type(b.cache_rgbc)
    assert a.kitchen is b.kitchen and a.resolution == b.resolution and a.name == b.name


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A fresh build of kitchen_06 at 16 px, and a private cache folder holding its entry."""
    from gtajax.scene import build_scene
    from gtajax.world.kitchen import load_kitchen

    folder = str(tmp_path_factory.mktemp("banks"))
    k = load_kitchen(KITCHEN)
    fresh = build_scene(k, RES)
    first = BC.cached_scene(k, RES, folder=folder)  # a miss: built and written
    assert not first.from_cache
    path = BC.entry_path(k, RES, folder)
    assert os.path.isfile(path) and os.listdir(folder) == [os.path.basename(path)]
    return {"kitchen": k, "fresh": fresh, "first": first, "folder": folder, "path": path}


def test_cached_scene_is_bit_identical_to_a_fresh_build(built):
    k, fresh, folder = built["kitchen"], built["fresh"], built["folder"]
    _same_scene(built["first"], fresh)
    again = BC.cached_scene(k, RES, folder=folder)
    assert again.from_cache and again.build_seconds < fresh.build_seconds
    _same_scene(again, fresh)
    # through the bank too: the same Bank arrays from cached scenes as from fresh ones
    from gtajax.env.bank import build_bank

    cached_bank, scenes = build_bank([k], RES)  # the session's cache (tests/conftest.py)
    fresh_bank, _ = build_bank([fresh], RES)
    for name, x, y in zip(cached_bank._fields, cached_bank, fresh_bank):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes() and x.dtype == y.dtype, name


def test_the_key_follows_kitchen_resolution_code_and_versions(built, monkeypatch):
    from gtajax.world.kitchen import load_kitchen

    k = built["kitchen"]
    key = BC.scene_key(k, RES)
    assert BC.scene_key(k, RES) == key  # deterministic
    assert BC.scene_key(k, 32) != key
    assert BC.scene_key(load_kitchen("kitchen_11"), RES) != key
    monkeypatch.setattr(BC, "code_digest", lambda: "another version of the code")
    assert BC.scene_key(k, RES) != key
    monkeypatch.undo()
    monkeypatch.setattr(BC, "_platform", lambda: {"jax": "0.0.0"})
    assert BC.scene_key(k, RES) != key
    monkeypatch.undo()
    # the host device count (the commands set it) does not change the result: same key
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2")
    assert BC.scene_key(k, RES) == key
    # every file of the code that builds a scene is in the digest
    names = {str(p) for p in BC.CODE}
    assert {"world", "render", "scene.py", "env/bank.py"} <= names


def test_a_corrupt_entry_is_rebuilt_and_replaced(built):
    k, folder, path = built["kitchen"], built["folder"], built["path"]
    key = BC.scene_key(k, RES)
    good = open(path, "rb").read()
    # bytes flipped in the middle of the pose cache: never used, rebuilt, and the file replaced
    bad = bytearray(good)
    mid = len(bad) // 2
    bad[mid:mid + 64] = bytes(255 - b for b in bad[mid:mid + 64])
    with open(path, "wb") as f:
        f.write(bytes(bad))
    # entries of other keys (older code, another backend): the two most recently used stay
    stale = [os.path.join(folder, f"{BC._stem(k, RES)}-{str(i) * 32}.npz") for i in range(3)]
    for i, p in enumerate(stale):
        with open(p, "wb") as f:
            f.write(b"old")
        os.utime(p, (1e9 + i, 1e9 + i))
    assert BC.read_entry(path, key, k, RES) is None
    s = BC.cached_scene(k, RES, folder=folder)
    assert not s.from_cache
    _same_scene(s, built["fresh"])
    assert open(path, "rb").read() == good  # replaced by a valid entry (the same bytes)
    assert BC.read_entry(path, key, k, RES) is not None
    assert not os.path.exists(stale[0]) and os.path.exists(stale[1]) and os.path.exists(stale[2])
    for p in stale[1:]:
        os.remove(p)
    assert sorted(os.listdir(folder)) == [os.path.basename(path)]  # no temporary file left


def test_a_valid_file_with_wrong_content_is_never_trusted(built, tmp_path):
    """The checksum, the key, the shapes and the array set are all checked (cheap: no rebuild)."""
    k, path = built["kitchen"], built["path"]
    key = BC.scene_key(k, RES)
    with np.load(path, allow_pickle=False) as z:
        orig = {n: z[n] for n in z.files}
    arrays = {n: orig[n] for n in BC.ARRAYS}

    def write(name, **over):
        p = str(tmp_path / name)
        with open(p, "wb") as f:
            np.savez(f, **{**orig, **over})
        return p

    assert BC.read_entry(write("same.npz"), key, k, RES) is not None
    tampered = arrays["cache_depth"].copy()
    tampered[3, 5] += 1.0  # a well-formed zip, the old checksum: rejected
    assert BC.read_entry(write("tampered.npz", cache_depth=tampered), key, k, RES) is None
    assert BC.read_entry(write("other_key.npz", _key=np.array("f" * 64)), key, k, RES) is None
    short = {**arrays, "visible": arrays["visible"][:-16]}  # consistent checksum, wrong shape
    assert BC.read_entry(write("short.npz", visible=short["visible"], _checksum=np.array(BC._checksum(short))),
                         key, k, RES) is None
    p = str(tmp_path / "missing.npz")
    with open(p, "wb") as f:
        np.savez(f, **{n: v for n, v in orig.items() if n != "slots"})
    assert BC.read_entry(p, key, k, RES) is None
    p = str(tmp_path / "truncated.npz")
    with open(p, "wb") as f:
        f.write(open(path, "rb").read()[:1000])
    assert BC.read_entry(p, key, k, RES) is None
    assert BC.read_entry(str(tmp_path / "absent.npz"), key, k, RES) is None
    p = str(tmp_path / "pickled.npz")  # an object array needs a pickle: refused
    with open(p, "wb") as f:
        np.savez(f, **{**orig, "cams": np.array([{"x": 1}], dtype=object)})
    assert BC.read_entry(p, key, k, RES) is None


def test_the_switch_and_the_folder(built, monkeypatch, tmp_path):
    monkeypatch.delenv("GTAJAX_BANK_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert BC.cache_dir() == str(tmp_path / "xdg" / "gtajax" / "banks")
    monkeypatch.setenv("GTAJAX_BANK_CACHE", "1")
    assert BC.cache_dir() == str(tmp_path / "xdg" / "gtajax" / "banks")
    monkeypatch.setenv("GTAJAX_BANK_CACHE", str(tmp_path / "elsewhere"))
    assert BC.cache_dir() == str(tmp_path / "elsewhere")
    for off in ("0", "false", "off"):
        monkeypatch.setenv("GTAJAX_BANK_CACHE", off)
        assert BC.cache_dir() is None
    # off: cached_scene builds (never reads nor writes), and so does the bank
    calls = []
    monkeypatch.setattr(BC, "build_scene", lambda k, r: calls.append((k.name, r)) or built["fresh"])
    assert BC.cached_scene(built["kitchen"], RES) is built["fresh"] and calls == [(KITCHEN, RES)]
    from gtajax.env import bank

    monkeypatch.setattr(bank, "build_scene", lambda k, r: calls.append((k, r)) or built["fresh"])
    bank.build_bank([KITCHEN], RES)
    assert calls[-1] == (KITCHEN, RES)
    assert not (tmp_path / "xdg").exists() and not (tmp_path / "elsewhere").exists()


def test_writes_are_atomic_under_concurrent_writers(built, tmp_path, monkeypatch):
    """Two writers replacing the same entry while a reader reads it: the reader sees a whole
    valid entry every time; no temporary file stays; an unwritable folder is no cache."""
    k = built["kitchen"]
    key = BC.scene_key(k, RES)
    arrays = _arrays(built["fresh"])
    path = str(tmp_path / "entry.npz")
    assert BC.write_entry(path, key, arrays)
    errors, stop = [], threading.Event()

    def writer():
        for _ in range(10):
            if not BC.write_entry(path, key, arrays):
                errors.append("write failed")

    def reader():
        while not stop.is_set():
            if BC.read_entry(path, key, k, RES) is None:
                errors.append("torn read")

    threads = [threading.Thread(target=writer), threading.Thread(target=writer)]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    r.join()
    assert errors == [] and os.listdir(tmp_path) == ["entry.npz"]

    def no_replace(a, b):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(BC.os, "replace", no_replace)
    assert not BC.write_entry(str(tmp_path / "new.npz"), key, arrays)
    assert os.listdir(tmp_path) == ["entry.npz"]  # the temporary file went too
    monkeypatch.undo()
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert not BC.write_entry(str(blocker / "sub" / "e.npz"), key, arrays)
