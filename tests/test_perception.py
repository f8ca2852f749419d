"""The frozen perception encoder (gtajax.learn.perception) and its pretraining command
(``python -m gtajax.pretrain``): the forward pass against a slow NumPy reference, the patch
targets against counting, the command on a tiny config, the shipped file's figures, and that PPO
never changes the frozen weights while the rest of the policy learns."""
from __future__ import annotations

import json
import os
import shlex

import jax
import numpy as np
import pytest

from gtajax.learn import perception as P
from gtajax.run.provenance import command_line
from gtajax.world.objects import NUM_CLASSES

TINY_PRETRAIN = ["kitchens=kitchen_06", "resolution=16", "envs=8", "frames=64", "val_frames=32",
                 "walk_steps=10", "steps=6", "batch=8"]


def _np_decode(px):
    px = px.astype(np.int64)
    r, g, b = px & 31, (px >> 5) & 63, (px >> 11) & 31
    rgb = [(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)]
    rgb = [c / 255.0 - 0.5 for c in rgb]
    d = ((px >> 16) & 32767) / 1000.0
    d = (np.clip(d, 0, 5) / 5 - 0.5) / 0.25
    return np.stack(rgb + [d], -1)


def _np_features(pp, px):
    """Obviously-correct loops: the three convolutions of perception.features written pixel by pixel."""
    pp = jax.tree.map(np.asarray, pp)
    x = _np_decode(px)
    n, hh, ww, _ = x.shape

    def patch_conv(x, p, k):
        n, h, w, c = x.shape
        out = np.zeros((n, h // k, w // k, p["w"].shape[1]))
        for i in range(h // k):
            for j in range(w // k):
                v = x[:, i * k:(i + 1) * k, j * k:(j + 1) * k, :].reshape(n, -1)  # rows (dy, dx, c)
                out[:, i, j] = v @ p["w"] + p["b"]
        return np.maximum(out, 0)

    h = patch_conv(patch_conv(x, pp["conv1"], 2), pp["conv2"], 2)
    n, g, _, c = h.shape
    w3 = pp["conv3"]["w"].reshape(3, 3, c, -1)
    out = np.zeros((n, g, g, w3.shape[-1]))
    for i in range(g):
        for j in range(g):
            acc = np.array(pp["conv3"]["b"], np.float64)[None].repeat(n, 0)
            for dy in range(3):
                for dx in range(3):
                    y, xx = i + dy - 1, j + dx - 1
                    if 0 <= y < g and 0 <= xx < g:
                        acc = acc + h[:, y, xx] @ w3[dy, dx]
            out[:, i, j] = acc
    return np.maximum(out, 0)


def test_features_equal_the_numpy_loops():
    cfg = P.PerceptionConfig(image_size=16, channels=(4, 6, 5))
    pp = P.init_perception(jax.random.PRNGKey(1), cfg)
    pp = jax.tree.map(lambda a: a + 0.05 * jax.random.normal(jax.random.PRNGKey(2), a.shape), pp)  # non-zero biases
    px = np.random.default_rng(0).integers(0, 2 ** 32, size=(3, 16, 16), dtype=np.uint64).astype(np.uint32)
    got = np.asarray(P.features(pp, px))
    assert got.shape == (3, 4, 4, 5)
    np.testing.assert_allclose(got, _np_features(pp, px), rtol=1e-4, atol=1e-4)
    assert (got > 0).any()


def test_patch_targets_count_the_classes():
    rng = np.random.default_rng(3)
    cls = rng.integers(0, NUM_CLASSES, size=(2, 8, 8)).astype(np.uint8)
    px = rng.integers(0, 2 ** 31, size=(2, 8, 8)).astype(np.uint32)
    hist, d = P.patch_targets(cls, px)
    hist = np.asarray(hist)
    assert hist.shape == (2, 2, 2, NUM_CLASSES)
    for n in range(2):
        for i in range(2):
            for j in range(2):
                counts = np.bincount(cls[n, 4 * i:4 * i + 4, 4 * j:4 * j + 4].ravel(), minlength=NUM_CLASSES)
                np.testing.assert_allclose(hist[n, i, j], counts / 16.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d), _np_decode(px)[..., 3].reshape(2, 2, 4, 2, 4).mean((2, 4)), atol=1e-5)


@pytest.fixture(scope="session")
def tiny_encoder(tmp_path_factory):
    """``python -m gtajax.pretrain`` on a tiny config (one kitchen, 16 px, a few Adam steps)."""
    from gtajax.pretrain import main

    out = str(tmp_path_factory.mktemp("perception") / "p16.npz")
    assert main([*TINY_PRETRAIN, f"out={out}"]) == 0
    return out


def test_pretrain_command_writes_a_loadable_encoder(tiny_encoder):
    pp, cfg, meta = P.load(tiny_encoder, 16)
    assert cfg.image_size == 16 and cfg.grid == 4
    assert meta["digest"] == P.params_digest(pp)
    assert meta["kitchens"] == ["kitchen_06"]
    # the command as main() was given it (not the test runner's argv), shell-quoted
    assert meta["command"] == command_line("gtajax.pretrain", [*TINY_PRETRAIN, f"out={tiny_encoder}"])
    assert shlex.split(meta["command"])[3:] == [*TINY_PRETRAIN, f"out={tiny_encoder}"]
    v = meta["validation"]
    assert 0.0 <= v["patch_accuracy"] <= 1.0 and v["patches"] == 32 * 16
    assert "test_kitchens" not in meta  # only the default (training-kitchen) run scores the test kitchens
    with np.load(tiny_encoder, allow_pickle=False) as z:  # no pickles: plain arrays only
        assert all(z[k].dtype != object for k in z.files)


def test_pretrain_and_load_bad_input(tmp_path, capsys):
    from gtajax.pretrain import main

    with pytest.raises(SystemExit) as e:
        main(["resolution=30"])
    assert e.value.code == 2 and "resolution=30" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no pretrained perception encoder"):
        P.load(str(tmp_path / "missing.npz"), 32)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a perception encoder file"):
        P.load(str(bad), 32)


@pytest.mark.parametrize("resolution", [16, 32])
def test_shipped_encoder_and_its_figures(resolution):
    """The package ships 16 and 32 px encoders made by ``python -m gtajax.pretrain`` on the
    training kitchens; their recorded figures are the ones docs/design.md quotes."""
    pp, cfg, meta = P.load(None, resolution)
    assert cfg.image_size == resolution and meta["args"]["resolution"] == resolution
    assert meta["digest"] == P.params_digest(pp)
    assert meta["command"].startswith("python -m gtajax.pretrain")
    assert meta["args"]["kitchens"] == ""  # the default: the training kitchens only
    v = meta["validation"]
    assert v["patch_accuracy"] > 0.8 and v["object_recall"] > 0.5, json.dumps(v)
    assert "test_kitchens" in meta


def test_ppo_keeps_the_encoder_frozen(tiny_encoder):
    """One PPO update: the frozen weights are bit-identical, the rest of the policy (and the
    auxiliary Stop head) moves, and the features the rollout stored are the encoder's features of
    the stored frames."""
    from gtajax.learn import trainer as T
    from gtajax.learn.policy import percept

    cfg = T.TrainConfig(curriculum="feedback", num_envs=8, num_steps=8, num_minibatches=2, resolution=16,
                        kitchens=["kitchen_06"], total_steps=64, perception_path=tiny_encoder,
                        stop_aux_coef=0.5, stop_gate=False)  # PPO's own Stop: the untrained agent stops
    tr = T.make_train(cfg, devices=jax.devices()[:1])
    state = tr.init(jax.random.PRNGKey(0))
    pp_file, _, _ = P.load(tiny_encoder, 16)
    for a, b in zip(jax.tree.leaves(pp_file), jax.tree.leaves(state.params["perception"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    before = jax.tree.map(np.asarray, state.params)
    s1, traj, _ = tr.rollout(state, tr.env_params)
    np.testing.assert_allclose(  # equal up to float summation order (another batch shape)
        np.asarray(traj["obs"]["percept"]),
        np.asarray(jax.vmap(lambda px: percept(state.params, px))(traj["obs"]["pixels"])), rtol=1e-5, atol=1e-5)
    after, _ = tr.learn(s1, traj, tr.env_params)
    after = jax.tree.map(np.asarray, after.params)
    for a, b in zip(jax.tree.leaves(before["perception"]), jax.tree.leaves(after["perception"])):
        np.testing.assert_array_equal(a, b)
    # the auxiliary Stop target is what a Stop really gets: where the agent stopped, it was
    # rewarded exactly where the target said it would succeed
    from gtajax.env.core import STOP

    stopped = np.asarray(traj["action"]) == STOP
    assert stopped.any()
    np.testing.assert_array_equal(np.asarray(traj["stop_ok"])[stopped], np.asarray(traj["reward"])[stopped] > 0)
    moved = [not np.array_equal(a, b) for k in ("encoder", "gru", "pi", "stop")
             for a, b in zip(jax.tree.leaves(before[k]), jax.tree.leaves(after[k]))]
    assert any(moved)


def test_missing_encoder_is_a_config_error(tmp_path):
    from gtajax.learn import trainer as T

    cfg = T.TrainConfig(resolution=16, perception_path=str(tmp_path / "none.npz"))
    with pytest.raises(T.ConfigError, match="none.npz"):
        T.policy_config(cfg, T.env_config(cfg))
    assert os.path.isfile(P.default_path(32))
