"""The PPO trainer and ``python -m gtajax.train``: config parsing, user errors, the GRU reset in
the rollout, an end-to-end run, bit-for-bit kill-and-resume, one vs two devices, and learning.

Compilation dominates on 2 cores, so (a) the tiny configuration is shared, (b) a persistent
XLA compilation cache (a session temp dir) is shared by this process and its subprocesses, so
each distinct program compiles once per session.
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

TINY = ["curriculum=feedback", "num_envs=8", "num_steps=8", "num_minibatches=2", "resolution=16",
        "kitchens=[kitchen_06]", "total_steps=1024", "cpu_devices=1", "quiet=true",
        "checkpoint_every=4"]  # 16 updates of 64 steps
TIMING = ("time", "sps")


@pytest.fixture(scope="session")
def jax_cache(tmp_path_factory):
    import jax

    d = str(tmp_path_factory.mktemp("jax_cache"))
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return d


def _env(cache, **extra):
    env = dict(os.environ)
    env.update(GTAJAX_NO_REEXEC="1", JAX_COMPILATION_CACHE_DIR=cache,
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", PYTHONPATH=str(REPO))
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def run_cli(args, cache, timeout=600, **extra):
    return subprocess.run([sys.executable, "-m", "gtajax.train", *args], cwd=REPO, env=_env(cache, **extra),
                          capture_output=True, text=True, timeout=timeout)


def assert_user_error(rc, stderr, *words):
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert rc == 2, stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert "Traceback" not in stderr
    for w in words:
        assert w in lines[0], lines[0]


def load_params(out):
    with np.load(Path(out) / "checkpoint.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files if k.startswith("state/train/params/")}


def metric_rows(out):
    rows = [json.loads(l) for l in (Path(out) / "metrics.jsonl").read_text().splitlines() if l.strip()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


# ----------------------------------------------------------------------------- config
def test_parse_config_defaults_and_overrides():
    from gtajax.train import parse_config

    cfg = parse_config(["curriculum=semi75", "seed=3", "kitchens=[kitchen_06,kitchen_01]", "lr=1e-4",
                        "backbone=[64,64]", "quiet=true"])
    assert cfg.curriculum == "semi75" and cfg.seed == 3 and cfg.lr == 1e-4 and cfg.quiet is True
    assert cfg.kitchens == ["kitchen_06", "kitchen_01"] and cfg.backbone == [64, 64]
    assert cfg.out == os.path.join("runs", "semi75-s3")
    d = parse_config([])
    assert d.total_steps == 10_000_000 and d.split == "both_seen" and d.scenes == "builtin"
    assert (d.update_epochs, d.gamma, d.gae_lambda, d.clip_eps, d.vf_coef, d.ent_coef, d.max_grad_norm) == \
        (4, 0.99, 0.95, 0.1, 0.5, 0.01, 0.5)


def test_curricula_map_to_env_and_policy():
    from gtajax.learn import trainer as T
    from gtajax.train import parse_config

    expect = {"baseline": ("none", 0.0, 6), "feedback": ("segmentation", 1.0, 7),
              "semi25": ("segmentation", 0.25, 7), "semi75": ("segmentation", 0.75, 7),
              "binary": ("binary", 1.0, 7), "language": ("language", 1.0, 7)}
    assert set(T.CURRICULA) == set(expect)
    for name, (mode, eta, na) in expect.items():
        cfg = parse_config([f"curriculum={name}", "resolution=16"])
        e = T.env_config(cfg)
        p = T.policy_config(cfg, e)
        assert (e.feedback, e.teacher, e.num_actions, p.num_actions) == (mode, eta, na, na)
        assert p.use_mask == (mode == "segmentation")
        assert p.use_feedback_scalar == (mode == "binary")
        assert p.use_feedback_embedding == (mode == "language")


def test_help_lists_every_key(capsys):
    import dataclasses

    from gtajax.learn.trainer import TrainConfig
    from gtajax.train import main

    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for f in dataclasses.fields(TrainConfig):
        assert f"  {f.name} " in text, f.name
        assert f.metadata.get("help"), f"{f.name} has no help"


@pytest.mark.parametrize("args,words", [
    (["curriculum=nope"], ["nope", "baseline"]),
    (["bogus_key=1"], ["bogus_key"]),
    (["num_envs=abc"], ["num_envs"]),
    (["num_envs=0"], ["num_envs"]),
    (["positional"], ["positional"]),
    (["split=train2"], ["train2"]),
    (["categories=[Banana]"], ["Banana"]),
    (["num_envs=8", "num_minibatches=3"], ["num_minibatches"]),
    (["resolution=20"], ["20"]),
])
def test_bad_config_in_process(args, words, capsys, tmp_path):
    from gtajax.train import main

    out = tmp_path / "run"
    rc = main(args + [f"out={out}", "cpu_devices=1"])
    assert_user_error(rc, capsys.readouterr().err, *words)
    assert not out.exists()


def test_bad_input_cli_subprocess(tmp_path, jax_cache):
    out = tmp_path / "r"
    r = run_cli(["curriculum=nope", f"out={out}"], jax_cache)
    assert_user_error(r.returncode, r.stderr, "nope")
    r = run_cli(["num_steps=1.5", f"out={out}"], jax_cache)
    assert_user_error(r.returncode, r.stderr, "num_steps")
    # two (fake) devices: the env batch must split evenly
    r = run_cli(["num_envs=7", "num_minibatches=1", f"out={out}"], jax_cache,
                XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert_user_error(r.returncode, r.stderr, "num_envs=7", "device count 2")
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run_cli(["resume=true", f"out={empty}"], jax_cache)
    assert_user_error(r.returncode, r.stderr, "resume=true")
    assert not out.exists() and list(empty.iterdir()) == []


def test_reexec_sets_huge_pages(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("GTAJAX_NO_REEXEC", None)
    env.pop("GLIBC_TUNABLES", None)
    # _setup_process re-execs `python -m gtajax.train <argv>` with the tunable set
    r = subprocess.run([sys.executable, "-c",
                        "import sys, gtajax.train as t; t._setup_process(['--help']); "
                        "import os; print('NOEXEC')"], env=env, cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "usage: python -m gtajax.train" in r.stdout and "NOEXEC" not in r.stdout  # it exec'ed
    r = subprocess.run([sys.executable, "-c", "import os, sys, gtajax.train as t; t._setup_process(['--help']); "
                        "print('NOEXEC', os.environ.get('GLIBC_TUNABLES'))"],
                       env=dict(env, GTAJAX_NO_REEXEC="1"), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert "NOEXEC None" in r.stdout


# ----------------------------------------------------------------------------- the trainer
@pytest.fixture(scope="session")
def tiny_trainer(jax_cache):
    from gtajax.learn import trainer as T
    from gtajax.train import parse_config

    cfg = parse_config(TINY + ["out=/nonexistent"])
    return T.make_train(cfg)


def test_rollout_gru_reset_and_derived_feedback(tiny_trainer):
    """Through the trainer's own rollout: resets are exactly the episode starts, the GRU state
    is zeroed exactly there, the stored compact obs reproduce the env's mask, and the update's
    sequence forward pass (BPTT from hidden0) reproduces the rollout's log-probs and values."""
    import jax
    import jax.numpy as jnp

    from gtajax.env.core import ASK
    from gtajax.learn import trainer as T
    from gtajax.learn.distributions import log_prob
    from gtajax.learn.policy import apply_policy, apply_policy_seq, patch_pixels, patch_pixels_kmajor

    tr = tiny_trainer
    pcfg = tr.policy_cfg
    emb = tr.env_params.embeddings
    state = tr.init(jax.random.PRNGKey(0))
    seen_reset = seen_cont = 0
    for _ in range(3):
        h_before = state.hidden
        state, traj, _ = tr.rollout(state, tr.env_params)
        obs, reset, done = traj["obs"], np.asarray(traj["reset"]), np.asarray(traj["done"])
        assert np.array_equal(np.asarray(traj["hidden0"]), np.asarray(h_before))
        # reset[t] = done[t-1]; and an episode start is where prev_action is "none"
        assert np.array_equal(reset[1:], done[:-1].astype(np.float32))
        assert np.array_equal(reset == 1, np.asarray(obs["prev_action"]) == tr.env.num_actions)
        pobs = T.policy_obs(obs, emb, pcfg)
        params = state.params  # rollout does not change the params
        logits_seq, values_seq, _ = apply_policy_seq(params, pcfg, pobs, traj["hidden0"], traj["reset"])
        np.testing.assert_allclose(np.asarray(log_prob(logits_seq, traj["action"])), np.asarray(traj["logp"]),
                                   rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(np.asarray(values_seq), np.asarray(traj["value"]), rtol=1e-4, atol=1e-4)
        # zero-state check: a huge hidden state in place of the real one changes nothing at resets
        h = traj["hidden0"]
        for t in range(reset.shape[0]):
            o_t = {k: v if k == "target_rows" else v[t] for k, v in pobs.items()}  # the table is not per step
            lg, _, h_next = apply_policy(params, pcfg, o_t, h, traj["reset"][t])
            lg_junk, _, _ = apply_policy(params, pcfg, o_t, h + 100.0, traj["reset"][t])
            lg_zero, _, _ = apply_policy(params, pcfg, o_t, jnp.zeros_like(h), jnp.zeros_like(traj["reset"][t]))
            r = reset[t] == 1
            np.testing.assert_array_equal(np.asarray(lg)[r], np.asarray(lg_junk)[r])
            np.testing.assert_allclose(np.asarray(lg)[r], np.asarray(lg_zero)[r], rtol=1e-6, atol=1e-6)
            if (~r).any():
                assert not np.allclose(np.asarray(lg)[~r], np.asarray(lg_junk)[~r])
            seen_reset += int(r.sum())
            seen_cont += int((~r).sum())
            h = h_next
        # the derived segmentation mask equals the env's definition
        asked = (np.asarray(obs["prev_action"]) == ASK) & np.asarray(obs["teacher_present"])
        bit = (np.asarray(obs["pixels"]) >> 31).astype(bool)
        ref = T.policy_obs(obs, emb, pcfg, packed_pixels=False)
        np.testing.assert_array_equal(np.asarray(ref["mask"]) > 0, bit & asked[..., None, None])
        np.testing.assert_array_equal(np.asarray(pobs["mask_gate"]), asked)
        # the packed fast path of the policy equals the decoded reference path
        lg_ref, v_ref, _ = apply_policy_seq(params, pcfg, ref, traj["hidden0"], traj["reset"])
        np.testing.assert_allclose(np.asarray(lg_ref), np.asarray(logits_seq), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(v_ref), np.asarray(values_seq), rtol=1e-5, atol=1e-5)
        # ... and so does the update's input: pixels laid out in patch order ahead of time
        obs_patched = dict(obs, pixels=patch_pixels(obs["pixels"], pcfg.encoder_patches[0]))
        patched = T.policy_obs(obs_patched, emb, pcfg)
        lg_p, v_p, _ = apply_policy_seq(params, pcfg, patched, traj["hidden0"], traj["reset"])
        np.testing.assert_allclose(np.asarray(lg_p), np.asarray(logits_seq), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(v_p), np.asarray(values_seq), rtol=1e-6, atol=1e-6)
        # ... and the layout the update really uses: patch position leading, channel-major encoder
        obs_k = {k: v for k, v in obs.items() if k != "pixels"}
        obs_k["pixels_kmajor"] = patch_pixels_kmajor(obs["pixels"], pcfg.encoder_patches[0])
        lg_k, v_k, _ = apply_policy_seq(params, pcfg, T.policy_obs(obs_k, emb, pcfg), traj["hidden0"], traj["reset"])
        np.testing.assert_allclose(np.asarray(lg_k), np.asarray(logits_seq), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(v_k), np.asarray(values_seq), rtol=1e-5, atol=1e-5)
        # binary feedback (any target pixel in view) reads every layout alike
        bcfg = dataclasses.replace(pcfg, use_feedback_scalar=True)
        fb = T.policy_obs(obs, emb, bcfg)["feedback_scalar"]
        fb_p = T.policy_obs(obs_patched, emb, bcfg)["feedback_scalar"]
        fb_k = T.policy_obs(obs_k, emb, bcfg)["feedback_scalar"]
        assert fb.shape == reset.shape
        np.testing.assert_array_equal(np.asarray(fb), np.asarray(fb_p))
        np.testing.assert_array_equal(np.asarray(fb), np.asarray(fb_k))
        np.testing.assert_array_equal(np.asarray(fb), np.where(asked, bit.any(axis=(-2, -1)), -1.0))
    assert seen_reset > 0 and seen_cont > 0


def test_derived_mask_matches_env_obs(tiny_trainer):
    """compact_obs + policy_obs reproduce obs["mask"] of the env exactly, Asks included."""
    import jax
    import jax.numpy as jnp

    from gtajax.env.core import ASK
    from gtajax.learn import trainer as T

    tr = tiny_trainer
    env, p = tr.env, tr.env_params
    B = 16
    obs, st = env.reset_batch(jax.random.split(jax.random.PRNGKey(1), B), p)
    key = jax.random.PRNGKey(2)
    asked_nonzero = 0
    for i in range(60):
        key, ka, ks = jax.random.split(key, 3)
        # mostly Ask and turning, so masks appear
        a = jnp.where(jax.random.uniform(ka, (B,)) < 0.5, ASK, jax.random.randint(ka, (B,), 0, 7))
        obs, st, _, _, _ = env.step_batch(jax.random.split(ks, B), st, a, p)
        derived = T.policy_obs(T.compact_obs(obs, "segmentation"), p.embeddings, tr.policy_cfg,
                               packed_pixels=False)["mask"]
        np.testing.assert_array_equal(np.asarray(derived), np.asarray(obs["mask"]))
        asked_nonzero += int(np.asarray(obs["mask"]).sum() > 0)
    assert asked_nonzero > 0


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="session")
def run_a(tmp_path_factory, jax_cache):
    """The uninterrupted tiny run (in-process)."""
    from gtajax.train import main

    out = tmp_path_factory.mktemp("runs") / "A"
    assert main(TINY + [f"out={out}"]) == 0
    return out


def test_end_to_end_writes_every_file(run_a):
    import yaml

    names = {p.name for p in run_a.iterdir()}
    assert {"config.yaml", "metrics.jsonl", "checkpoint.npz", "checkpoint.json"} <= names
    assert not [n for n in names if ".tmp" in n]
    cfg = yaml.safe_load((run_a / "config.yaml").read_text())
    assert cfg["curriculum"] == "feedback" and cfg["num_envs"] == 8 and cfg["out"] == str(run_a)
    rows = [json.loads(l) for l in (run_a / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == list(range(1, 17))
    assert rows[-1]["env_steps"] == 1024
    for k in ("sps", "loss", "policy_loss", "value_loss", "entropy", "approx_kl", "sr", "spl", "ask_pct",
              "episodes", "lambda0", "lambda_final", "nav_dlambda", "lr"):
        assert k in rows[-1], k
    assert sum(r["episodes"] for r in rows) > 0
    assert all(np.isfinite(r["loss"]) for r in rows)
    meta = json.loads((run_a / "checkpoint.json").read_text())
    assert meta["update"] == 16 and meta["finished"] is True and meta["config"]["seed"] == 0
    with np.load(run_a / "checkpoint.npz", allow_pickle=False) as z:
        files = set(z.files)
    for prefix in ("state/train/params/", "state/train/opt/", "state/train/key", "state/train/env_state/",
                   "state/train/obs/pixels", "state/train/hidden", "state/train/reset", "__meta__"):
        assert any(f.startswith(prefix) for f in files), prefix


def test_kill_and_resume_is_bit_identical(run_a, tmp_path, jax_cache):
    out = tmp_path / "B"
    # checkpoints at 4 and 8; SIGKILL right after update 10 was logged (lines 9-10 are orphans)
    r = run_cli(TINY + [f"out={out}"], jax_cache, GTAJAX_DEBUG_SIGKILL_AT_UPDATE="10")
    assert r.returncode == -signal.SIGKILL, r.stderr
    assert json.loads((out / "checkpoint.json").read_text())["update"] == 8
    assert len(metric_rows(out)) == 10
    r = run_cli(TINY + [f"out={out}", "resume=true"], jax_cache)
    assert r.returncode == 0, r.stderr
    pa, pb = load_params(run_a), load_params(out)
    assert pa.keys() == pb.keys() and pa
    for k in pa:
        assert np.array_equal(pa[k], pb[k]), k
    assert metric_rows(run_a) == metric_rows(out)
    # a finished run resumes to a no-op
    r = run_cli(TINY + [f"out={out}", "resume=true"], jax_cache)
    assert r.returncode == 0 and "already finished" in r.stdout


def test_out_folder_conflicts_and_bad_checkpoints(run_a, tmp_path, jax_cache, capsys):
    from gtajax.train import main

    before = {p.name: p.read_bytes() for p in run_a.iterdir()}
    # the same run again without resume, and a different run in the same folder
    rc = main(TINY + [f"out={run_a}"])
    assert_user_error(rc, capsys.readouterr().err, "resume=true")
    rc = main(TINY + [f"out={run_a}", "seed=1"])
    assert_user_error(rc, capsys.readouterr().err, "different run", "seed")
    rc = main(TINY + [f"out={run_a}", "seed=1", "resume=true"])
    assert_user_error(rc, capsys.readouterr().err, "different run")
    assert {p.name: p.read_bytes() for p in run_a.iterdir()} == before
    # corrupt and foreign checkpoints
    for name, payload in [("corrupt", b"not a zip file at all"), ("foreign", None)]:
        d = tmp_path / name
        d.mkdir()
        (d / "config.yaml").write_text((run_a / "config.yaml").read_text().replace(str(run_a), str(d)))
        if payload is None:
            np.savez(d / "checkpoint.npz", weights=np.zeros(3))
        else:
            (d / "checkpoint.npz").write_bytes(payload)
        snap = {p.name: p.read_bytes() for p in d.iterdir()}
        rc = main(TINY + [f"out={d}", "resume=true"])
        assert_user_error(rc, capsys.readouterr().err, "checkpoint")
        assert {p.name: p.read_bytes() for p in d.iterdir()} == snap
    # a truncated real checkpoint
    d = tmp_path / "truncated"
    d.mkdir()
    (d / "config.yaml").write_text((run_a / "config.yaml").read_text().replace(str(run_a), str(d)))
    (d / "checkpoint.npz").write_bytes((run_a / "checkpoint.npz").read_bytes()[:5000])
    rc = main(TINY + [f"out={d}", "resume=true"])
    assert_user_error(rc, capsys.readouterr().err, "checkpoint")


def test_one_vs_two_devices(tmp_path, jax_cache):
    """Same seed, num_minibatches=1: 1 device and 2 fake devices agree within float rounding."""
    args = [a for a in TINY if not a.startswith(("num_minibatches", "total_steps"))] + \
        ["num_minibatches=1", "total_steps=256"]
    r1 = run_cli(args + [f"out={tmp_path / 'one'}"], jax_cache)
    assert r1.returncode == 0, r1.stderr
    r2 = run_cli(args + [f"out={tmp_path / 'two'}"], jax_cache,
                 XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert r2.returncode == 0, r2.stderr
    assert json.loads((tmp_path / "two" / "checkpoint.json").read_text())["devices"] == 2
    p1, p2 = load_params(tmp_path / "one"), load_params(tmp_path / "two")
    for k in p1:
        np.testing.assert_allclose(p1[k], p2[k], rtol=1e-3, atol=1e-5, err_msg=k)
    m1, m2 = metric_rows(tmp_path / "one"), metric_rows(tmp_path / "two")
    for a, b in zip(m1, m2):
        assert a["episodes"] == b["episodes"] and a["sr"] == b["sr"]
        np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-3, atol=1e-5)

    # multi-host: two processes of one device each (jax.distributed over localhost, gloo
    # collectives) run the same global program as one process with two devices: equal results
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    dist = args + [f"out={tmp_path / 'dist'}", "distributed=true", f"coordinator=localhost:{port}",
                   "num_processes=2"]
    worker = subprocess.Popen([sys.executable, "-m", "gtajax.train", *dist, "process_id=1"], cwd=REPO,
                              env=_env(jax_cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    r3 = run_cli(dist + ["process_id=0"], jax_cache)
    _, err1 = worker.communicate(timeout=600)
    assert r3.returncode == 0 and worker.returncode == 0, r3.stderr + err1
    p3 = load_params(tmp_path / "dist")
    for k in p2:
        np.testing.assert_array_equal(p2[k], p3[k], err_msg=k)
    assert [r["loss"] for r in metric_rows(tmp_path / "dist")] == [r["loss"] for r in m2]


def test_learning_beats_random(tmp_path, jax_cache):
    """One small kitchen, one target (Apple), teacher always present, 16 px, short episodes:
    the success rate must rise well above a random policy's (≈1–2 % here)."""
    from gtajax.train import main

    out = tmp_path / "learn"
    args = ["curriculum=feedback", "num_envs=64", "num_steps=32", "num_minibatches=2", "resolution=16",
            "kitchens=[kitchen_06]", "categories=[Apple]", "max_episode_steps=100", "lr=1e-3",
            "total_steps=163840", "log_every=10", "cpu_devices=1", "quiet=true", f"out={out}"]
    assert main(args) == 0
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-3:]
    sr_last = sum(r["sr"] * r["episodes"] for r in last) / sum(r["episodes"] for r in last)
    assert first["sr"] < 0.05, first
    assert sr_last > 0.10 and sr_last > 3 * max(first["sr"], 0.01), (first["sr"], sr_last)


def test_ctrl_c_saves_and_resumes(run_a, tmp_path, jax_cache):
    """SIGINT after update 6: a checkpoint of update 6, exit 130 without a traceback; resuming
    then ends exactly where the uninterrupted run does."""
    out = tmp_path / "C"
    r = run_cli(TINY + [f"out={out}"], jax_cache, GTAJAX_DEBUG_SIGINT_AT_UPDATE="6")
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr and "interrupted" in r.stderr
    assert json.loads((out / "checkpoint.json").read_text())["update"] == 6
    r = run_cli(TINY + [f"out={out}", "resume=true"], jax_cache)
    assert r.returncode == 0, r.stderr
    pa, pc = load_params(run_a), load_params(out)
    assert all(np.array_equal(pa[k], pc[k]) for k in pa)
    assert metric_rows(run_a) == metric_rows(out)


def test_compile_cache_folder_and_switch(tmp_path):
    """gtajax.compile_cache: on in the folder GTAJAX_COMPILE_CACHE names (a compiled program lands
    there), off with GTAJAX_COMPILE_CACHE=0, and a user's JAX_COMPILATION_CACHE_DIR wins."""
    code = ("import jax, jax.numpy as jnp; from gtajax import compile_cache as c; print(c.enable()); "
            "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0); "
            "jax.jit(lambda x: jnp.linalg.qr(x)[0].sum())(jnp.ones((96, 96))).block_until_ready()")
    base = {k: v for k, v in os.environ.items() if k not in ("GTAJAX_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")}

    def run(**env):
        r = subprocess.run([sys.executable, "-c", code], env=dict(base, **env), capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
        return r.stdout.strip().splitlines()[-1]

    on = tmp_path / "xla"
    assert run(GTAJAX_COMPILE_CACHE=str(on)) == str(on)
    assert any(on.iterdir())  # the program was written
    assert run(GTAJAX_COMPILE_CACHE="0") == "None"
    mine = tmp_path / "mine"
    assert run(GTAJAX_COMPILE_CACHE=str(on), JAX_COMPILATION_CACHE_DIR=str(mine)) == str(mine)
    assert run(GTAJAX_COMPILE_CACHE="1", XDG_CACHE_HOME=str(tmp_path / "xdg")) == str(tmp_path / "xdg" / "gtajax" / "xla")
