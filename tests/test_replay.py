"""``python -m gtajax.replay``: the written .rrd read back with rerun's RrdReader.

One env (kitchen_01, Apple, segmentation feedback, 32 px) is built and compiled once for the
module; the recordings made with it are module fixtures too.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rrd_reader import Rrd  # noqa: E402

from gtajax.replay import command, curves, episode, log, policies, record, recording, surface  # noqa: E402
from gtajax.replay.__main__ import ReplayArgs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RES = 32


# --------------------------------------------------------------------------------------------- reading
def rgba(packed):
    """uint8 [N, 4] from rerun's packed 0xRRGGBBAA colours."""
    p = np.asarray(packed, np.uint64)
    return np.stack([(p >> 24) & 255, (p >> 16) & 255, (p >> 8) & 255, p & 255], axis=-1).astype(np.uint8)


# --------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def env():
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    e = ObjectNavEnv(EnvConfig(kitchens=("kitchen_01",), categories=("Apple",), resolution=RES, max_steps=500,
                               feedback="segmentation", teacher=1.0, info_classes=True))
    e.default_params()
    return e


@pytest.fixture(scope="module")
def random_rec(env, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("replay") / "random.rrd")
    rows = record.record_replay(env, policies.RandomPolicy(env.num_actions), out, episodes=3, seed=0)
    return out, rows, Rrd(out)


@pytest.fixture(scope="module")
def scripted_rec(env, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("replay") / "scripted.rrd")
    rows = record.record_replay(env, policies.ScriptedPolicy(env.scenes[0], env.num_actions), out, episodes=2, seed=1)
    return out, rows, Rrd(out)


# --------------------------------------------------------------------------------------------- entities
PER_STEP = ("camera:Transform3D:translation", "camera/rgb:EncodedImage:blob", "camera/depth:DepthImage:buffer",
            "camera/classes:SegmentationImage:buffer", "feedback/mask:SegmentationImage:buffer",
            "phi:Points3D:colors", "lambda:Scalars:scalars")


def test_every_entity_has_every_step(random_rec, env):
    out, rows, r = random_rec
    assert len(rows) == 3
    from gtajax.world.objects import ALL_CLASSES

    labels = [c["class_description"]["info"]["label"] for c in r.static["/"]["AnnotationContext:context"][0]]
    assert labels == list(ALL_CLASSES)
    assert len(r.static["/kitchen/voxels"]["Boxes3D:centers"]) > 100
    assert "TextDocument:text" in r.static["/summary"]
    for e, row in enumerate(rows):
        p = f"/episode_{e}"
        n = row["length"] + 1  # step 0 (reset) .. length
        for spec in PER_STEP:
            ent, comp = spec.split(":", 1)
            assert r.steps(f"{p}/{ent}", comp) == list(range(n)), spec
        assert r.steps(f"{p}/dlambda", "Scalars:scalars") == list(range(1, n))
        acts = r.texts(f"{p}/actions")
        assert len(acts) == n  # one per action + the end line
        assert acts[-1].startswith("end: success=")
        # trajectory: step 0 and every step that moved
        moves = r.steps(f"{p}/trajectory", "LineStrips3D:strips")
        assert moves[0] == 0 and len(moves) <= n
        strips = r.values(f"{p}/trajectory", "LineStrips3D:strips")
        assert [len(s[0]) for s in strips] == list(range(1, len(strips) + 1))
        assert r.steps(f"{p}/summary", "TextDocument:text") == [n - 1]
        # statics of the episode
        assert len(r.static[f"{p}/objects"]["Boxes3D:centers"]) == 7
        assert "target: Apple" in r.static[f"{p}/objects/target"]["Boxes3D:labels"][0]
        assert "Pinhole:image_from_camera" in r.static[f"{p}/camera"]
        assert len(r.static[f"{p}/phi"]["Points3D:positions"]) == len(env.scenes[0].slots)
        # images: sizes
        depth_fmt = r.values(f"{p}/camera/depth", "DepthImage:format")[0][0]
        assert (depth_fmt["width"], depth_fmt["height"]) == (RES, RES)


def _replay_env(env, key, actions):
    """Step the env itself along the logged actions (the replay's documented keys)."""
    import jax
    import jax.numpy as jnp

    params = env.default_params()
    k_reset, k_steps = jax.random.split(key)
    obs, state, _ = episode.start_episode(env, params, k_reset)
    states, infos = [state], []
    for t, a in enumerate(actions):
        k_env = jax.random.split(jax.random.fold_in(k_steps, t))[1]
        obs, state, _, done, info = env.step_batch_either(k_env[None], state, jnp.asarray([a], jnp.int32), params, False)
        states.append(state)
        infos.append(info)
    return states, infos


ACTION_RE = re.compile(r"^(\d+) (\w+)")


def _logged_actions(r, prefix):
    from gtajax.env.core import ACTION_NAMES

    out = []
    for text in r.texts(f"{prefix}/actions"):
        m = ACTION_RE.match(text)
        if m:
            assert int(m.group(1)) == len(out) + 1
            out.append(ACTION_NAMES.index(m.group(2)))
    return out


@pytest.mark.parametrize("which", ["random", "scripted"])
def test_phi_colours_follow_the_env(which, random_rec, scripted_rec, env):
    from gtajax import uncertainty as unc

    out, rows, r = random_rec if which == "random" else scripted_rec
    seed = 0 if which == "random" else 1
    bank = env.default_params().bank
    n = len(env.scenes[0].slots)
    changed = False
    for e, row in enumerate(rows):
        p = f"/episode_{e}"
        actions = _logged_actions(r, p)
        assert len(actions) == row["length"]
        states, infos = _replay_env(env, episode.episode_key(seed, e), actions)
        logged = [rgba(c)[:, :3] for c in r.values(f"{p}/phi", "Points3D:colors")]
        lams = r.values(f"{p}/lambda", "Scalars:scalars")
        for t in range(len(actions)):  # every step but the last: the env's own Φ
            phi = np.asarray(states[t].phi[0, :n])
            np.testing.assert_array_equal(logged[t], log.phi_colours(phi), err_msg=f"episode {e} step {t}")
            want = float(np.asarray(infos[t - 1]["lambda_after"])[0]) if t else float(states[0].lambda0[0])
            assert lams[t][0] == pytest.approx(want, abs=1e-4)
        # the last step (its terminal view): recompute Φ as docs/design.md §4 from its inputs
        last, info = states[-2], infos[-1]
        cell, yaw, pitch = (int(np.asarray(info[k])[0]) for k in ("cell", "yaw", "pitch"))
        pose = (cell * 4 + yaw) * 4 + pitch
        vis = bank.visible[pose, :n]
        psi = unc.decay(np.linalg.norm(np.asarray(bank.slots[0, :n]) - np.asarray(bank.cams[cell]), axis=-1))
        kind = np.asarray(info["action_kind"])[0]
        ts = int(np.asarray(last.placement.slot)[0, int(last.target[0])])
        phi_end = np.asarray(unc.update(last.phi[0, :n], kind, vis, psi, ts, vis[ts], np.ones(n, bool)))
        np.testing.assert_array_equal(logged[-1], log.phi_colours(phi_end))
        lam_end = float(np.asarray(info["lambda_after"])[0])
        assert lams[-1][0] == pytest.approx(lam_end, abs=1e-4)
        assert float(phi_end.sum() - phi_end.max()) == pytest.approx(lam_end, abs=1e-4)
        changed |= not np.array_equal(logged[0], logged[-1])
    if which == "scripted":
        assert changed  # the oracle saw slots: Φ moved


def test_scripted_oracle_succeeds_and_asks(scripted_rec):
    out, rows, r = scripted_rec
    for e, row in enumerate(rows):
        assert row["success"] and row["spl"] > 0.5
        assert row["asks"] == 1
        acts = r.texts(f"/episode_{e}/actions")
        ask_lines = [a for a in acts if re.match(r"^\d+ Ask \[", a)]
        assert len(ask_lines) == 1
        assert re.search(r"\[(informative|[a-z, ]+)\]", ask_lines[0])
        # the teacher answered: a non-empty mask at the Ask step (the target is in view)
        ask_step = int(ask_lines[0].split()[0])
        masks = r.temporal[f"/episode_{e}/feedback/mask"]["SegmentationImage:buffer"]
        buf = {s: np.asarray(v.as_py()[0], np.uint8) for s, v in masks}
        assert buf[ask_step].sum() > 0
        assert all(buf[s].sum() == 0 for s in buf if s != ask_step)


def test_size_bound_of_a_500_step_episode(env, tmp_path):
    out = str(tmp_path / "wander.rrd")
    wander = policies.RandomPolicy(env.num_actions, include_stop=False)
    rows = record.record_replay(env, wander, out, episodes=1, seed=3)
    assert rows[0]["length"] == 500
    size = os.path.getsize(out)
    print(f"500-step episode at {RES} px: {size} bytes (bound {record.size_bound(500, RES)})")
    assert size < record.size_bound(500, RES)
    r = Rrd(out)
    assert r.steps("/episode_0/camera/rgb", "EncodedImage:blob") == list(range(501))
    assert not glob.glob(out + ".tmp*")  # the temporary file became the replay


# --------------------------------------------------------------------------------------------- units
def test_phi_ramp():
    c = log.phi_colours([0.0, 0.5, 1.0, -1.0, 2.0])
    np.testing.assert_array_equal(c[0], log.PHI_RAMP[0, 1:])
    np.testing.assert_array_equal(c[2], log.PHI_RAMP[-1, 1:])
    np.testing.assert_array_equal(c[3], c[0])
    np.testing.assert_array_equal(c[4], c[2])
    assert c.dtype == np.uint8 and c.shape == (5, 3)


def test_surface_boxes_cover_the_surface_exactly():
    from gtajax.world.kitchen import load_kitchen

    v = load_kitchen("kitchen_01").voxels
    surf = surface.surface_voxels(v)
    mins, sizes, mat = surface.surface_boxes(v)
    assert len(mins) < surf.sum() / 10
    cover = np.zeros(v.grid.shape, np.int32)
    lo = np.round((mins - v.origin) / v.voxel).astype(int)
    ext = np.round(sizes / v.voxel).astype(int)
    for (a, b, c), (da, db, dc), m in zip(lo, ext, mat):
        cover[a:a + da, b:b + db, c:c + dc] += 1
        assert (v.grid[a:a + da, b:b + db, c:c + dc] == m).all()
    np.testing.assert_array_equal(cover, surf.astype(np.int32))


def test_metrics_curves(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    lines = [
        {"env_steps": 0, "SR": 0.0, "loss": {"policy": 0.5, "value": 1.0}},
        {"env_steps": 1000, "SR": 0.1, "SPL": 0.05, "ask_pct": 12.5, "lambda": 30.2, "done": True, "note": "x"},
        "not json",
        {"SR": 0.9},  # no env_steps: skipped
        {"env_steps": 2000, "SR": 0.2, "loss": {"policy": 0.4}},
    ]
    (run / "metrics.jsonl").write_text("\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n\n")
    out = str(tmp_path / "curves.rrd")
    logged, skipped = curves.record_metrics(run, out)
    assert (logged, skipped) == (3, 2)
    r = Rrd(out, timeline="env_steps")
    assert r.steps("/metrics/SR", "Scalars:scalars") == [0, 1000, 2000]
    assert [v[0] for v in r.values("/metrics/SR", "Scalars:scalars")] == pytest.approx([0.0, 0.1, 0.2])
    assert r.steps("/metrics/loss/policy", "Scalars:scalars") == [0, 2000]
    assert r.steps("/metrics/SPL", "Scalars:scalars") == [1000]
    assert r.steps("/metrics/done", "Scalars:scalars") == [1000]
    assert "/metrics/note" not in r.temporal


def test_load_policy_error_paths(tmp_path):
    from gtajax.cli import UserError

    with pytest.raises(UserError, match="does not exist"):
        policies.load_policy(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "metrics.jsonl").write_text("{}\n")
    with pytest.raises(UserError, match=f"run folder {empty} has no checkpoint$"):
        policies.load_policy(empty)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "checkpoint.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match=f"run folder {junk} has no checkpoint"):
        policies.load_policy(junk)


# --------------------------------------------------------------------------------------------- command line
def test_bad_input_one_line_exit_2(tmp_path):
    (tmp_path / "emptyrun").mkdir()
    cases = {
        "kitchen": (["kitchen=kitchen_99"], "unknown kitchen 'kitchen_99'"),
        "object": (["object=Banana"], "unknown object category 'Banana'"),
        "run": ([f"run={tmp_path / 'missing'}"], "does not exist"),
        "checkpoint": ([f"run={tmp_path / 'emptyrun'}"], "has no checkpoint"),
        "out_dir": ([f"out={tmp_path / 'no' / 'such' / 'dir.rrd'}"], "cannot write out="),
        "out_folder": ([f"out={tmp_path}"], "is a folder"),
        "policy": (["policy=greedy"], "unknown policy 'greedy'"),
        "key": (["colour=red"], "unknown key 'colour'"),
        "metrics": ([f"metrics={tmp_path / 'missing'}"], "metrics file"),
        "sharpness": (["stop_sharpness=4"], "stop_sharpness=4 needs run=<folder>"),
    }
    envv = dict(os.environ, JAX_PLATFORMS="cpu")
    # one output path per process: they run at once, and each probes its path's writability
    procs = {name: subprocess.Popen([sys.executable, "-m", "gtajax.replay", *args, f"out={tmp_path / (name + '.rrd')}"]
                                    if not any(a.startswith("out=") for a in args) else
                                    [sys.executable, "-m", "gtajax.replay", *args],
                                    cwd=ROOT, env=envv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, (args, _) in cases.items()}
    for name, p in procs.items():
        stdout, stderr = p.communicate(timeout=120)
        lines = stderr.strip().splitlines()
        assert p.returncode == 2, (name, stderr)
        assert len(lines) == 1 and lines[0].startswith("error: "), (name, stderr)
        assert cases[name][1] in lines[0], (name, lines[0])
        assert "Traceback" not in stderr
        assert not (tmp_path / f"{name}.rrd").exists() and not list(tmp_path.glob(f"{name}.rrd.tmp*"))


@pytest.mark.parametrize("feedback", ["language"])  # binary: +25 s of compile; see the unit test below
def test_other_feedback_modes(feedback, tmp_path):
    """binary → Scalars (−1 off-Ask, 1 at the oracle's Ask: the target is in view); language →
    the sentence as a TextLog every step, the teacher's sentence at the Ask."""
    a = dataclasses.asdict(ReplayArgs(kitchen="kitchen_01", object="Bowl", feedback=feedback, resolution=16,
                                       max_steps=60))
    env, policy = command.build(a)
    assert isinstance(policy, policies.ScriptedPolicy) and env.config.info_classes
    out = str(tmp_path / f"{feedback}.rrd")
    rows = record.record_replay(env, policy, out, episodes=1, seed=2)
    r = Rrd(out)
    n = rows[0]["length"] + 1
    acts = r.texts("/episode_0/actions")
    ask = [int(x.split()[0]) for x in acts if re.match(r"^\d+ Ask", x)]
    assert rows[0]["success"] and len(ask) == 1
    if feedback == "binary":
        assert r.steps("/episode_0/feedback/value", "Scalars:scalars") == list(range(n))
        vals = {s: v[0] for s, v in zip(r.steps("/episode_0/feedback/value", "Scalars:scalars"),
                                        r.values("/episode_0/feedback/value", "Scalars:scalars"))}
        assert vals[ask[0]] == 1.0 and all(v == -1.0 for s, v in vals.items() if s != ask[0])
    else:
        assert r.steps("/episode_0/feedback/sentence", "TextLog:text") == list(range(n))
        said = r.texts("/episode_0/feedback/sentence")
        assert said[0] == "The target object is bowl."
        assert re.fullmatch(r"The \w+ bowl is (close|far), at the [a-z-]+ of the frame\.", said[ask[0]])
    assert "/episode_0/feedback/mask" not in r.temporal


def test_binary_feedback_is_logged_as_a_scalar(tmp_path):
    from types import SimpleNamespace

    binary_env = SimpleNamespace(config=SimpleNamespace(feedback="binary"))
    assert episode.feedback_of(binary_env, {"feedback": np.float32(-1)}) == -1.0
    scene = SimpleNamespace(cams=np.zeros((2, 3), np.float32))
    out = str(tmp_path / "b.rrd")
    rec = recording.open_recording(out, "test")
    z = np.zeros((4, 4), np.uint8)
    for t, v in enumerate([-1.0, 1.0, -1.0]):
        info = None if t == 0 else {"dlambda": 0.0, "asked": t == 1, "ask_consecutive": False, "ask_vapid": True,
                                    "ask_insignificant": False}
        r = episode.StepRecord(t, None if t == 0 else (6 if t == 1 else 1), np.zeros((4, 4, 3), np.uint8),
                               np.zeros((4, 4), np.float32), z, v, np.ones(3, np.float32), 2.0, 0, 0, 1, False, info,
                               None, None)
        log.log_step(rec, "episode_0", r, scene, [])
    recording.close_recording(rec)
    got = Rrd(out)
    assert [v[0] for v in got.values("/episode_0/feedback/value", "Scalars:scalars")] == [-1.0, 1.0, -1.0]
    assert got.texts("/episode_0/actions")[0].startswith("1 Ask [vapid]")
