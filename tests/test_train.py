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
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

TINY = ["curriculum=feedback", "num_envs=8", "num_steps=8", "num_minibatches=1", "resolution=16",
        "kitchens=[kitchen_06]", "total_steps=1024", "cpu_devices=1", "quiet=true",
        "checkpoint_every=4", "max_episode_steps=16"]  # 16 updates of 64 steps; the gated Stop of an
# untrained policy never fires, so episodes end by the step limit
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
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f)
    if "XLA_FLAGS" in extra:  # added to the session's test flags (conftest), not instead of them
        extra = dict(extra, XLA_FLAGS=f"{flags} {extra['XLA_FLAGS']}".strip())
    env["XLA_FLAGS"] = flags
    env.update(extra)
    return env


def _default_sigint():
    # pytest-xdist's workers ignore SIGINT, and an ignored signal is inherited: Python then never
    # installs its KeyboardInterrupt handler. Reset it, as for a command run from a terminal.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_cli(args, cache, timeout=600, **extra):
    return subprocess.run([sys.executable, "-m", "gtajax.train", *args], cwd=REPO, env=_env(cache, **extra),
                          capture_output=True, text=True, timeout=timeout, preexec_fn=_default_sigint)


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
    assert (d.num_envs, d.num_steps, d.num_minibatches) == (256, 64, 16)
    assert (d.update_epochs, d.gamma, d.gae_lambda, d.clip_eps, d.vf_coef, d.ent_coef, d.max_grad_norm) == \
        (2, 0.99, 0.95, 0.1, 0.5, 0.01, 0.5)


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
    (["resolution=20"], ["resolution", "multiple of 8", "20"]),
    (["resolution=30"], ["resolution", "multiple of 8", "30"]),
    (["stop_sharpness=-1"], ["stop_sharpness", "-1.0"]),
    (["stop_sharpness=0"], ["stop_sharpness", "0.0"]),
    (["ent_coef=-0.1"], ["ent_coef", ">= 0", "-0.1"]),
    (["vf_coef=-1"], ["vf_coef", ">= 0"]),
    (["stop_aux_coef=-1"], ["stop_aux_coef", ">= 0"]),
    (["encoder_dense=-3"], ["encoder_dense", "-3"]),
    (["target_proj=0"], ["target_proj", "positive"]),
    (["perception_merge=0"], ["perception_merge", "positive"]),
    (["perception=false"], ["perception", "removed", "frozen"]),
    (["encoder=[8,16]"], ["encoder", "removed"]),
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
    is zeroed exactly there, the stored compact obs reproduce the env's mask and the frozen
    features of the frames, and the update's sequence forward pass (BPTT from hidden0)
    reproduces the rollout's log-probs and values."""
    import jax
    import jax.numpy as jnp

    from gtajax.env.core import ASK
    from gtajax.learn import agent
    from gtajax.learn.distributions import log_prob
    from gtajax.learn.policy import apply_policy, apply_policy_seq, percept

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
        pobs = agent.policy_obs(obs, emb, pcfg)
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
        np.testing.assert_array_equal(np.asarray(pobs["mask_gate"]), asked)
        # the stored features are the frozen encoder's of the stored frames
        px = np.asarray(obs["pixels"])
        again = percept(params, jnp.asarray(px.reshape((-1,) + px.shape[2:])))
        np.testing.assert_allclose(np.asarray(obs["percept"]).reshape(again.shape), np.asarray(again),
                                   rtol=1e-6, atol=1e-6)
        # binary feedback (any target pixel in view where the Ask was answered)
        bcfg = dataclasses.replace(pcfg, use_feedback_scalar=True)
        fb = agent.policy_obs(obs, emb, bcfg)["feedback_scalar"]
        assert fb.shape == reset.shape
        np.testing.assert_array_equal(np.asarray(fb), np.where(asked, bit.any(axis=(-2, -1)), -1.0))
        assert pcfg.stop_gate
    assert seen_reset > 0 and seen_cont > 0


def test_derived_mask_matches_env_obs(tiny_trainer):
    """compact_obs + policy_obs reproduce obs["mask"] of the env exactly, Asks included."""
    import jax
    import jax.numpy as jnp

    from gtajax.env.core import ASK
    from gtajax.learn import agent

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
        po = agent.policy_obs(agent.compact_obs(obs, "segmentation"), p.embeddings, tr.policy_cfg)
        derived = ((np.asarray(po["pixels"]) >> 31) == 1) & np.asarray(po["mask_gate"])[:, None, None]
        np.testing.assert_array_equal(derived, np.asarray(obs["mask"]) > 0)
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
    # a Feedback run's episodes all have the teacher: its SR with the teacher is its SR, alone none
    # (NaN, written as null like every undefined figure)
    ended = [r for r in rows if r["episodes"]]
    assert ended and all(r["sr_teacher"] == pytest.approx(r["sr"]) and r["sr_alone"] is None for r in ended)
    meta = json.loads((run_a / "checkpoint.json").read_text())
    assert meta["update"] == 16 and meta["finished"] is True and meta["config"]["seed"] == 0
    # where the run came from: one start, the command as given, this checkout's commit
    from gtajax.cli import git_commit

    (start,) = meta["provenance"]
    words = shlex.split(start["command"])  # a command a shell can run again
    assert words[:3] == ["python", "-m", "gtajax.train"] and words[3:] == TINY + [f"out={run_a}"]
    assert start["from_update"] == 0 and start["devices"] == meta["devices"]
    assert start["commit"].split("+")[0] == git_commit()
    with np.load(run_a / "checkpoint.npz", allow_pickle=False) as z:
        files = set(z.files)
    for prefix in ("state/train/params/", "state/train/opt/", "state/train/key", "state/train/env_state/",
                   "state/train/obs/pixels", "state/train/hidden", "state/train/reset", "__meta__"):
        assert any(f.startswith(prefix) for f in files), prefix


def test_code_version_names_the_package_state(tmp_path):
    """A run's commit is the checkout's, +dirty only when the package's own tracked files changed
    (results written beside it do not count); '' outside git."""
    from gtajax.run.provenance import code_version

    repo, pkg = tmp_path / "repo", tmp_path / "repo" / "gtajax"
    pkg.mkdir(parents=True)
    (pkg / "core.py").write_text("x = 1\n")
    (repo / "results.md").write_text("SR 30\n")
    git = lambda *a: subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *a], cwd=repo,  # noqa: E731
                                    check=True, capture_output=True)
    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "one")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True).stdout.strip()
    assert code_version(str(pkg)) == head
    (repo / "results.md").write_text("SR 31\n")  # a result, not the code
    (pkg / "new_untracked.py").write_text("")
    assert code_version(str(pkg)) == head
    (pkg / "core.py").write_text("x = 2\n")
    assert code_version(str(pkg)) == head + "+dirty"
    outside = tmp_path / "plain"
    outside.mkdir()
    assert code_version(str(outside)) == ""


def test_provenance_summary_lines():
    """runs.md's two cells from a run's starts: the first command and where it was resumed; each
    commit once, in order; a run resumed from a checkpoint older than provenance says what is missing."""
    from gtajax.run.provenance import summary

    a = {"command": "python -m gtajax.train seed=0", "commit": "aaa", "from_update": 0}
    b = {"command": "python -m gtajax.train seed=0 resume=true", "commit": "bbb", "from_update": 50}
    assert summary([]) == ("", "")
    assert summary([a, b, dict(b, from_update=90)]) == ("python -m gtajax.train seed=0 (resumed at update 50, 90)",
                                                        "aaa, bbb")
    assert summary([b]) == ("(updates 0–50 not recorded) python -m gtajax.train seed=0 resume=true", "bbb")
    assert summary([dict(a, commit="")])[1].startswith("gtajax ")  # outside git: the version


def test_kill_and_resume_is_bit_identical(run_a, tmp_path, jax_cache):
    out = tmp_path / "B"
    # checkpoints at 4 and 8; SIGKILL right after update 10 was logged (lines 9-10 are orphans)
    r = run_cli(TINY + [f"out={out}"], jax_cache, GTAJAX_DEBUG_SIGKILL_AT_UPDATE="10")
    assert r.returncode == -signal.SIGKILL, r.stderr
    # the start-up benchmark times this output's milestones: they are all there, in order
    from benchmarks.bench_startup import missing_milestones

    assert not missing_milestones(r.stdout.splitlines()), (missing_milestones(r.stdout.splitlines()), r.stdout)
    assert json.loads((out / "checkpoint.json").read_text())["update"] == 8
    assert len(metric_rows(out)) == 10
    r = run_cli(TINY + [f"out={out}", "resume=true"], jax_cache)
    assert r.returncode == 0, r.stderr
    pa, pb = load_params(run_a), load_params(out)
    assert pa.keys() == pb.keys() and pa
    for k in pa:
        assert np.array_equal(pa[k], pb[k]), k
    assert metric_rows(run_a) == metric_rows(out)
    # both starts are on record: the first from update 0, the resumption from its checkpoint's
    starts = json.loads((out / "checkpoint.json").read_text())["provenance"]
    assert [(e["from_update"], e["command"].endswith("resume=true")) for e in starts] == [(0, False), (8, True)]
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


def test_one_vs_two_devices(tmp_path, jax_cache, run_a):
    """Same seed, num_minibatches=1 (TINY's): 1 device (run_a) and 2 fake devices agree within
    float rounding."""
    r2 = run_cli(TINY + [f"out={tmp_path / 'two'}"], jax_cache,
                 XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert r2.returncode == 0, r2.stderr
    assert json.loads((run_a / "checkpoint.json").read_text())["devices"] == 1
    assert json.loads((tmp_path / "two" / "checkpoint.json").read_text())["devices"] == 2
    p1, p2 = load_params(run_a), load_params(tmp_path / "two")
    for k in p1:
        np.testing.assert_allclose(p1[k], p2[k], rtol=1e-3, atol=1e-5, err_msg=k)
    m1, m2 = metric_rows(run_a), metric_rows(tmp_path / "two")
    assert len(m1) == len(m2) == 16
    for a, b in zip(m1, m2):
        assert a["episodes"] == b["episodes"] and a["sr"] == b["sr"]
        np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-3, atol=1e-5)

    # multi-host: two processes of one device each (jax.distributed over localhost, gloo
    # collectives) run the same global program as one process with two devices: equal results
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        port = sock.getsockname()[1]
    dist = TINY + [f"out={tmp_path / 'dist'}", "distributed=true", f"coordinator=localhost:{port}",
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


# ----------------------------------------------------------------------------- issue 23: run folders, faults
def _copy_run(src, dst):
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("train.lock"))
    (dst / "config.yaml").write_text((src / "config.yaml").read_text().replace(str(src), str(dst)))
    return dst


def _snapshot(d):
    return {p.name: p.read_bytes() for p in Path(d).iterdir()}


def test_second_training_in_a_locked_folder_is_refused(tmp_path, capsys):
    """Item 1: while a process holds the run folder (here a child holding its train.lock), a
    second training there gets one line naming the holder and exit 2, and writes nothing; the
    holder's SIGKILL releases the lock."""
    from gtajax.runlock import RunLock
    from gtajax.train import main

    d = tmp_path / "busy"
    d.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from gtajax.runlock import RunLock; "
                               "lock = RunLock(sys.argv[1]).acquire(); print('locked', flush=True); time.sleep(600)", str(d)],
                              cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = _snapshot(d)
        rc = main(TINY + [f"out={d}"])
        assert_user_error(rc, capsys.readouterr().err, "in use", f"pid {holder.pid}")
        assert _snapshot(d) == before
    finally:
        holder.kill()
        holder.wait()
    with RunLock(str(d)):  # a killed holder's lock is free
        pass


def test_interrupted_before_the_first_checkpoint_resumes_from_update_0(run_a, tmp_path, capsys):
    """Items 2, 3 and 10: a run killed in its build or compile left config.yaml, an empty
    metrics.jsonl and a temporary file of a checkpoint write; ``out=X resume=true`` alone (the
    README's form) starts it from update 0, removes the stale temporary file and ends exactly
    where the uninterrupted run does."""
    from gtajax.train import main

    d = tmp_path / "early"
    d.mkdir()
    (d / "config.yaml").write_text((run_a / "config.yaml").read_text().replace(str(run_a), str(d)))
    (d / "metrics.jsonl").write_text("")
    (d / "checkpoint.npz.tmp.99999").write_bytes(b"half a checkpoint")
    assert main([f"out={d}", "resume=true"]) == 0
    assert "starting its run from update 0" in capsys.readouterr().err
    pa, pd = load_params(run_a), load_params(d)
    assert pa.keys() == pd.keys() and all(np.array_equal(pa[k], pd[k]) for k in pa)
    assert metric_rows(run_a) == metric_rows(d)
    assert not [p.name for p in d.iterdir() if ".tmp" in p.name]


def test_folders_that_are_not_this_run_are_left_alone(run_a, tmp_path, capsys):
    """Item 2: a folder holding only a metrics.jsonl is not truncated; a run that logged updates
    but has no checkpoint yet is not restarted without resume=true."""
    from gtajax.train import main

    d = tmp_path / "foreign"
    d.mkdir()
    (d / "metrics.jsonl").write_text('{"update": 1, "mine": true}\n')
    rc = main(TINY + [f"out={d}"])
    assert_user_error(rc, capsys.readouterr().err, "metrics.jsonl", "no config.yaml")
    assert _snapshot(d) == {"metrics.jsonl": b'{"update": 1, "mine": true}\n'}
    e = tmp_path / "logged"
    e.mkdir()
    (e / "config.yaml").write_text((run_a / "config.yaml").read_text().replace(str(run_a), str(e)))
    (e / "metrics.jsonl").write_text((run_a / "metrics.jsonl").read_text().splitlines()[0] + "\n")
    before = _snapshot(e)
    rc = main(TINY + [f"out={e}"])
    assert_user_error(rc, capsys.readouterr().err, "resume=true", "update 0")
    assert _snapshot(e) == before
    # a crash in the first updates (before the first checkpoint): resume=true starts over from 0
    assert main([f"out={e}", "resume=true"]) == 0
    assert metric_rows(e) == metric_rows(run_a)


def test_resume_reads_the_runs_config(run_a, tmp_path, capsys):
    """Item 10: ``out=X resume=true`` alone continues the run with its config.yaml (here: it is
    finished, a no-op); the README's ``curriculum=… out=X resume=true`` too; a key given beside it
    that differs from the run's is refused in one line; volatile keys may differ."""
    from gtajax.train import main, resolve_config

    d = _copy_run(run_a, tmp_path / "fb")
    cfg = resolve_config([f"out={d}", "resume=true"])
    assert (cfg.total_steps, cfg.num_envs, cfg.kitchens, cfg.out, cfg.resume) == (1024, 8, ["kitchen_06"], str(d), True)
    assert main([f"out={d}", "resume=true"]) == 0
    assert "already finished" in capsys.readouterr().out
    assert main(["curriculum=feedback", f"out={d}", "resume=true", "quiet=false", "checkpoint_every=7"]) == 0
    rc = main([f"out={d}", "resume=true", "total_steps=2048"])
    assert_user_error(rc, capsys.readouterr().err, "different run", "total_steps=2048", "1024")
    # a config.yaml written before a key existed: that key takes its default
    import yaml

    saved = yaml.safe_load((d / "config.yaml").read_text())
    saved.pop("stop_bias")
    (d / "config.yaml").write_text(yaml.safe_dump(saved))
    assert main([f"out={d}", "resume=true"]) == 0


def test_checkpoint_is_one_unit_and_json_is_a_copy(run_a, tmp_path, capsys):
    """Item 3: checkpoint.json lagging the npz (a kill between the two writes) or corrupt does not
    mislead anyone: the npz carries its own metadata, readers use it, and the next start rewrites
    the copy."""
    from gtajax import checkpoint as C
    from gtajax.train import main

    d = _copy_run(run_a, tmp_path / "lag")
    stale = json.loads((d / "checkpoint.json").read_text())
    stale.update(update=4, finished=False)
    (d / "checkpoint.json").write_text(json.dumps(stale))
    assert C.read_meta(str(d))["update"] == 16 and C.read_meta(str(d))["finished"] is True
    assert main([f"out={d}", "resume=true"]) == 0
    assert json.loads((d / "checkpoint.json").read_text()) == C.read_meta(str(d))
    (d / "checkpoint.json").write_text("{ not json")
    assert main([f"out={d}", "resume=true"]) == 0
    assert json.loads((d / "checkpoint.json").read_text())["update"] == 16


def _nan_run(run_a, dst, value=np.nan):
    """A copy of run_a whose checkpoint says update 8 of 16 and has ``value`` in one array of its
    policy (a bias: NaN; the value head's weights: huge and finite, so the value loss overflows)."""
    from gtajax import checkpoint as C

    d = _copy_run(run_a, dst)
    with np.load(d / "checkpoint.npz", allow_pickle=False) as z:
        arrays = {k[len("state/"):]: z[k] for k in z.files if k.startswith("state/")}
    meta = C.read_meta(str(d))
    names = sorted(k for k in arrays if k.startswith("train/params/"))
    if np.isnan(value):
        name = next(k for k in names if k.endswith("/b"))
        arrays[name] = arrays[name].copy()
        arrays[name].flat[0] = np.nan
        payload = {f"state/{k}": v for k, v in arrays.items()}
        payload["__meta__"] = np.frombuffer(json.dumps(dict(meta, update=8, finished=False)).encode(), np.uint8)
        np.savez(d / "checkpoint.npz", **payload)  # what a buggy writer could leave (save_checkpoint refuses)
    else:
        name = "train/params/v/w"
        arrays[name] = np.full_like(arrays[name], value)
        C.save_checkpoint(str(d), arrays, dict(meta, update=8, finished=False))
    return d, name


def test_non_finite_checkpoints_are_refused_and_divergence_stops(run_a, tmp_path, capsys):
    """Item 4: a checkpoint with one NaN bias is refused by resume, evaluate and replay; an
    update that turns the parameters or the loss non-finite stops training with one line naming
    the update, exit 3, and the last good checkpoint untouched."""
    from gtajax import checkpoint as C
    from gtajax.cli import UserError
    from gtajax.evaluate.run_policy import load_run
    from gtajax.replay.policies import load_policy
    from gtajax.train import main

    d, name = _nan_run(run_a, tmp_path / "nan")
    rc = main([f"out={d}", "resume=true"])
    assert_user_error(rc, capsys.readouterr().err, "non-finite", name)
    for load in (load_run, load_policy):
        with pytest.raises(UserError, match="non-finite"):
            load(str(d))
    with pytest.raises(ValueError, match="non-finite"):
        C.save_checkpoint(str(tmp_path), {"train/params/x": np.array([np.inf])}, {})
    assert not (tmp_path / "checkpoint.npz").exists()

    h, _ = _nan_run(run_a, tmp_path / "huge", value=3e38)
    before = (h / "checkpoint.npz").read_bytes()
    rc = main([f"out={h}", "resume=true"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == 3 and len(lines) == 1 and "Traceback" not in err, err
    assert "diverged at update 9" in lines[0] and "update 8" in lines[0], lines[0]
    assert (h / "checkpoint.npz").read_bytes() == before
    assert [r["update"] for r in metric_rows(h)] == list(range(1, 9))


def test_huge_learning_rate_stops_at_update_1(tmp_path, jax_cache):
    """Item 4, as reported: lr=1e30 max_grad_norm=1e30 (a new program: one compile) ends at update 1
    with one line instead of a TypeError from the log line, and writes no checkpoint."""
    out = tmp_path / "lr"
    args = [a for a in TINY if not a.startswith("total_steps")] + ["total_steps=64", "lr=1e30",
                                                                   "max_grad_norm=1e30", f"out={out}"]
    r = run_cli(args, jax_cache)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 3 and "Traceback" not in r.stderr, r.stderr
    assert len(lines) == 1 and "diverged at update 1" in lines[0], r.stderr
    assert not (out / "checkpoint.npz").exists()


def _read_only(folder: Path, cmd: list[str], **env):
    """Run ``cmd`` with ``folder`` mounted read-only (a private mount namespace); None where this
    machine cannot make one."""
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount --bind {folder} {folder} && "
                            f"mount -o remount,bind,ro {folder} && ! touch {folder}/.probe"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return None
    import shlex

    script = (f"mount --bind {folder} {folder} && mount -o remount,bind,ro {folder} && exec "
              + " ".join(shlex.quote(c) for c in cmd))
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], cwd=REPO, capture_output=True, text=True,
                          timeout=300, env=env or None)


def test_unwritable_places_fail_at_once(run_a, tmp_path, jax_cache, capsys):
    """Item 5: out= on a read-only filesystem (training, resume=true, evaluate out=) fails in one
    line before any kitchen is built; so does out= under a file."""
    import time

    from gtajax.train import main

    f = tmp_path / "a_file"
    f.write_text("x")
    rc = main(TINY + [f"out={f}/run"])
    assert_user_error(rc, capsys.readouterr().err, "not a folder")
    ro = tmp_path / "ro"
    ro.mkdir()
    d = _copy_run(run_a, ro / "fb")
    ev = ro / "eval.json"
    env = _env(jax_cache)
    cases = [[sys.executable, "-m", "gtajax.train", *TINY, f"out={ro}/new"],
             [sys.executable, "-m", "gtajax.train", f"out={d}", "resume=true"],
             [sys.executable, "-m", "gtajax.evaluate", f"run={d}", f"out={ev}", "quiet=true"]]
    for cmd in cases:
        t0 = time.perf_counter()
        r = _read_only(ro, cmd, **env)
        if r is None:
            pytest.skip("no read-only mount possible here (unshare)")
        assert_user_error(r.returncode, r.stderr, "cannot write", "Read-only")
        assert time.perf_counter() - t0 < 60, cmd  # no kitchen build, no evaluation first
    assert not (ro / "new").exists() and not ev.exists()


@pytest.mark.parametrize("phase", ["build", "compile"])
def test_ctrl_c_in_the_start_is_one_line(phase, tmp_path, jax_cache):
    """Item 6: Ctrl-C during the kitchen build or the compile: one line, exit 130, no traceback;
    the folder then resumes (from update 0: test_interrupted_before_the_first_checkpoint…)."""
    out = tmp_path / phase
    r = run_cli(TINY + [f"out={out}"], jax_cache, GTAJAX_DEBUG_SIGINT_AT_PHASE=phase)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 130 and "Traceback" not in r.stderr, r.stderr
    assert len(lines) == 1 and "interrupted" in lines[0] and phase[:6] in lines[0], r.stderr
    assert (out / "config.yaml").exists() and not (out / "checkpoint.npz").exists()


def test_values_are_literal_and_integral_floats_are_ints(run_a, tmp_path):
    """Item 9: ``${…}`` in a value is text (no interpolation, no environment lookup), str keys keep
    the text as typed, ``total_steps=1e6`` is 1000000 (``num_steps=1.5`` stays an error), and a
    run folder whose path has ``${`` in it is evaluated with that path."""
    from gtajax.cli import UserError
    from gtajax.evaluate.run_policy import load_run
    from gtajax.train import parse_config

    cfg = parse_config(["out=/x/run_${x}", "kitchens=[kitchen_06, '${oc.env:HOME}']", "total_steps=1e6",
                        "num_envs=2.56e2", "scenes=${oc.env:HOME}", "seed=3"])
    assert cfg.out == "/x/run_${x}" and cfg.kitchens == ["kitchen_06", "${oc.env:HOME}"]
    assert cfg.scenes == "${oc.env:HOME}"
    assert cfg.total_steps == 1_000_000 and isinstance(cfg.total_steps, int) and cfg.num_envs == 256
    assert parse_config(["out=007", r"out=a\${b}"]).out == r"a\${b}"
    for bad in (["num_steps=1.5"], ["total_steps=1e400"], ["kitchens=[a, b"]):
        with pytest.raises(UserError):
            parse_config(bad)
    d = _copy_run(run_a, tmp_path / "run_${x}")
    assert load_run(str(d))[0].out == str(d)


def test_a_config_that_never_trained_is_replaced(run_a, tmp_path, capsys, monkeypatch):
    """Item 2: a fresh start into a folder whose (other) config never logged an update — a start
    killed in its build — writes its own config instead of a dead end (stopped here by Ctrl-C as
    the build begins: nothing is compiled; in process)."""
    import yaml

    from gtajax.train import main

    d = tmp_path / "never"
    d.mkdir()
    other = yaml.safe_load((run_a / "config.yaml").read_text())
    other.update(seed=5, out=str(d))
    (d / "config.yaml").write_text(yaml.safe_dump(other))
    (d / "metrics.jsonl").write_text("")
    monkeypatch.setenv("GTAJAX_DEBUG_SIGINT_AT_PHASE", "build")
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # xdist's workers ignore it
    try:
        assert main(TINY + [f"out={d}"]) == 130
    finally:
        signal.signal(signal.SIGINT, previous)
    err = capsys.readouterr().err
    assert "replacing the config.yaml" in err and "interrupted (Ctrl-C) during the kitchen build" in err
    assert yaml.safe_load((d / "config.yaml").read_text())["seed"] == 0


def test_summarize_splits_the_success_rate_by_teacher():
    """sr_teacher / sr_alone: the success rate of the window's episodes with / without the
    teacher, which recombine to sr; NaN where the window has none of that kind."""
    from gtajax.learn.trainer import WINDOW_KEYS, summarize

    m = {k: 0.0 for k in WINDOW_KEYS}
    m.update(episodes=20.0, success=7.0, length=900.0, teacher_episodes=15.0, teacher_success=6.0)
    f = summarize(m)
    assert f["sr_teacher"] == 6 / 15 and f["sr_alone"] == 1 / 5 and f["teacher_pct"] == 75.0
    assert f["sr"] == pytest.approx((15 * f["sr_teacher"] + 5 * f["sr_alone"]) / 20)
    m.update(teacher_episodes=0.0, teacher_success=0.0)
    f = summarize(m)
    assert np.isnan(f["sr_teacher"]) and f["sr_alone"] == 7 / 20 == pytest.approx(f["sr"])


def test_a_config_written_before_the_new_defaults_reads_as_it_was_trained():
    """A run's config.yaml without the keys whose default changed (issue 22: the Stop head and
    gate, the presence map) was trained without them: it reads back so, not as today's default.
    One that names the removed CNN encoder's keys reads without them if it saw through the frozen
    encoder, and is refused in one line if it trained the CNN (perception false, or the CNN's keys
    without perception: older than the frozen encoder)."""
    from gtajax.cli import UserError
    from gtajax.learn.trainer import TrainConfig
    from gtajax.learn.config import LEGACY_DEFAULTS, config_from_dict

    new = TrainConfig()
    assert new.target_presence and new.stop_gate and new.stop_aux_coef > 0 and not hasattr(new, "perception")
    old = config_from_dict({"curriculum": "baseline", "resolution": 16, "perception": True,
                            "encoder": [8, 16], "encoder_patches": [4, 2]})
    for k, v in LEGACY_DEFAULTS.items():
        assert getattr(old, k) == v, k
    assert old.curriculum == "baseline" and old.resolution == 16
    # a config that names them keeps its own values
    assert config_from_dict({"perception": True, "stop_gate": True, "stop_aux_coef": 0.5}).stop_gate
    assert config_from_dict({"curriculum": "baseline"}).curriculum == "baseline"  # written by today's gtajax
    for cnn in ({"perception": False}, {"curriculum": "baseline", "encoder": [8, 16], "encoder_patches": [4, 2]}):
        with pytest.raises(UserError, match="from-scratch CNN encoder.*c31e7e0"):
            config_from_dict(cnn)
    # a lever that lost its trials: a run that names it at the value that trains as today reads
    # back (and is the same run), any other value is one line naming the last commit that had it
    from gtajax.learn.config import config_dict, run_identity

    assert config_from_dict({"curriculum": "semi25", "stop_pos_weight": 1.0}) == config_from_dict({"curriculum": "semi25"})
    assert run_identity({"stop_pos_weight": 1.0}) == run_identity({})
    assert run_identity({"stop_pos_weight": 5.0}) != run_identity(config_dict(TrainConfig()))
    # the identity of a config.yaml as written (the run folder's check on resume) is the one it
    # reads back as: the keys it lacks take their LEGACY_DEFAULTS, not today's defaults
    raw = {"curriculum": "semi75", "seed": 2}
    assert run_identity(raw) == run_identity(config_dict(config_from_dict(raw)))
    assert run_identity(raw) != run_identity(config_dict(TrainConfig(curriculum="semi75", seed=2)))
    with pytest.raises(UserError, match="stop_pos_weight=5.0.*S0 and S1.*390041f"):
        config_from_dict({"stop_pos_weight": 5.0})
    assert config_from_dict({"curriculum": "semi75", "absent_share": 0.0}) == config_from_dict({"curriculum": "semi75"})
    with pytest.raises(UserError, match="absent_share=0.5.*U2.*60ce4f2"):
        config_from_dict({"curriculum": "semi75", "absent_share": 0.5})
    assert config_from_dict({"curriculum": "semi75", "teacher_input": "gru"}) == config_from_dict({"curriculum": "semi75"})
    with pytest.raises(UserError, match="teacher_input='backbone'.*LF2.*5018941"):
        config_from_dict({"curriculum": "semi75", "teacher_input": "backbone"})
    assert config_from_dict({"mask_into_presence": False}) == config_from_dict({})
    with pytest.raises(UserError, match="mask_into_presence=True.*MP2.*db566d5"):
        config_from_dict({"mask_into_presence": True})
    assert config_from_dict({"curriculum": "semi75", "stop_blind_coef": 0.0}) == config_from_dict({"curriculum": "semi75"})
    with pytest.raises(UserError, match="stop_blind_coef=0.5.*SB2.*1ed0cc3"):
        config_from_dict({"curriculum": "semi75", "stop_blind_coef": 0.5})
    assert config_from_dict({"blind_pg_coef": 0.0}) == config_from_dict({})
    with pytest.raises(UserError, match="blind_pg_coef=0.5.*BP2 and BP2v.*9052293"):
        config_from_dict({"curriculum": "semi75", "blind_pg_coef": 0.5})
    assert config_from_dict({"goal_aux_coef": 0.0, "goal_blind": False}) == config_from_dict({})
    with pytest.raises(UserError, match="goal_aux_coef=0.5.*GB2.*a4326c1"):
        config_from_dict({"curriculum": "semi75", "goal_aux_coef": 0.5, "goal_blind": True})
    assert config_from_dict({"curriculum": "semi75", "value_split": False}) == config_from_dict({"curriculum": "semi75"})
    with pytest.raises(UserError, match="value_split=True.*VS2.*57156fd"):
        config_from_dict({"curriculum": "semi75", "value_split": True})
    from gtajax.train import parse_config

    with pytest.raises(UserError, match="stop_pos_weight is no longer a key"):
        parse_config(["stop_pos_weight=5"])
