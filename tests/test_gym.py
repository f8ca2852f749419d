"""The gymnasium adapters (gtajax.interop.gym): check_env, SAME_STEP vector env, truncation, seeding.

Compile time dominates: every test uses one tiny configuration (16 px, one kitchen, short
episodes) so that all envs share one core env and one set of compiled functions
(``gtajax.interop.gym`` caches both per ``EnvConfig``); the vector tests all use ``N`` sub-envs.
"""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import gtajax  # noqa: F401  (registers gtajax/ObjectNav-v0)
from gtajax.interop.gym import ObjectNavGymEnv, ObjectNavVectorEnv
from gtajax.interop.registration import ENV_ID, register_envs

MAX_STEPS = 12
KW = dict(resolution=16, kitchens=("kitchen_06",), max_steps=MAX_STEPS)
N = 3


@pytest.fixture(scope="module")
def seg_env():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(ENV_ID, feedback="segmentation", teacher=1.0, render_mode="rgb_array", **KW)
    yield env
    env.close()


@pytest.fixture(scope="module")
def vec_env():
    env = ObjectNavVectorEnv(N, feedback="segmentation", teacher=1.0, **KW)
    yield env
    env.close()


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def _assert_obs_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


# ---------------------------------------------------------------------------- check_env
@pytest.mark.parametrize("feedback", ["segmentation", "none", "binary", "language"])
def test_check_env_no_warnings(feedback):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # segmentation: the fixture's configuration (η = 1), so its compiled functions are shared
        env = gymnasium.make(ENV_ID, feedback=feedback, teacher=1.0 if feedback == "segmentation" else 0.5, **KW)
        check_env(env.unwrapped)
        # the wrapped env (PassiveEnvChecker, OrderEnforcing) is clean too
        obs, _ = env.reset(seed=0)
        assert obs in env.observation_space
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        env.close()
    assert env.unwrapped.action_space.n == (6 if feedback == "none" else 7)
    keys = set(env.unwrapped.observation_space.spaces)
    base = {"rgb", "depth", "target", "target_embedding", "teacher_present", "prev_action"}
    extra = {"segmentation": {"mask"}, "none": set(), "binary": {"feedback"},
             "language": {"feedback_embedding", "feedback_index"}}[feedback]
    assert keys == base | extra


def test_spaces_and_render(seg_env):
    env = seg_env.unwrapped
    sp = env.observation_space
    assert sp["rgb"].shape == (16, 16, 3) and sp["rgb"].dtype == np.uint8
    assert sp["depth"].shape == (16, 16) and sp["depth"].dtype == np.float32
    assert sp["mask"].shape == (16, 16) and sp["target"].n == 7 and sp["prev_action"].n == 8
    assert sp["target_embedding"].shape == (384,)
    obs, info = seg_env.reset(seed=1)
    assert obs["prev_action"] == 7  # "none" at the episode start
    assert not obs["mask"].any()  # no feedback before an Ask
    np.testing.assert_array_equal(seg_env.render(), obs["rgb"])
    assert info["uncertainty"] == info["uncertainty_initial"] > 0
    obs, *_ = seg_env.step(6)  # Ask: the teacher is present (η = 1), the mask is the target's pixels
    assert obs["teacher_present"][0] == 1 and obs["prev_action"] == 6
    np.testing.assert_array_equal(seg_env.render(), obs["rgb"])


# ---------------------------------------------------------------------------- episodes
def test_truncation_at_max_steps_and_info(seg_env):
    seg_env.reset(seed=2)
    for t in range(1, MAX_STEPS + 1):
        obs, reward, terminated, truncated, info = seg_env.step(1)  # RotateLeft: never ends by itself
        assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        assert terminated is False
        assert truncated is (t == MAX_STEPS)
        for k in ("uncertainty", "uncertainty_initial", "success", "spl", "lambda_after", "cell"):
            assert isinstance(info[k], np.generic), k
        assert ("episode_metrics" in info) is (t == MAX_STEPS) and "episode" not in info
    ep = info["episode_metrics"]
    assert int(ep["length"]) == MAX_STEPS and not ep["success"] and ep["spl"] == 0.0
    assert info["uncertainty"] == ep["lambda_final"] and info["uncertainty_initial"] == ep["lambda0"]
    # no auto-reset: the returned observation is the terminal one (12 left turns: the start yaw)
    assert obs["prev_action"] == 1
    with pytest.raises(gymnasium.error.ResetNeeded):
        seg_env.step(0)


def test_stop_terminates(seg_env):
    seg_env.reset(seed=3)
    obs, reward, terminated, truncated, info = seg_env.step(5)
    assert terminated is True and truncated is False
    assert obs["prev_action"] == 5  # the terminal view, not a fresh episode
    assert reward == pytest.approx(10.0 - 0.01 if info["success"] else -0.01)
    assert "episode_metrics" in info and int(info["episode_metrics"]["length"]) == 1


def test_reset_seed_determinism(seg_env):
    rng = np.random.default_rng(0)
    actions = rng.choice([0, 1, 2, 3, 4, 6], size=8)
    r1 = _rollout(seg_env, 11, actions)
    r2 = _rollout(seg_env, 11, actions)
    assert len(r1) == len(r2)
    for (o1, rw1, te1, tr1, i1), (o2, rw2, te2, tr2, i2) in zip(r1, r2):
        _assert_obs_equal(o1, o2)
        assert (rw1, te1, tr1) == (rw2, te2, tr2)
        assert i1.keys() == i2.keys()
    # the unseeded reset after a seeded one continues that stream deterministically
    seg_env.reset(seed=11)
    a, _ = seg_env.reset()
    seg_env.reset(seed=11)
    b, _ = seg_env.reset()
    _assert_obs_equal(a, b)
    # different seeds give different episodes (target, placement or teacher differ somewhere)
    firsts = [seg_env.reset(seed=s)[0] for s in range(6)]
    assert any(not np.array_equal(firsts[0]["rgb"], f["rgb"]) or firsts[0]["target"] != f["target"] for f in firsts[1:])


# ---------------------------------------------------------------------------- errors
def test_invalid_action_raises(seg_env):
    seg_env.reset(seed=0)
    for bad in (7, -1, 2.0, "0"):
        with pytest.raises(ValueError, match=r"invalid action .*allowed are integers in \[0, 6\]"):
            seg_env.step(bad)
    seg_env.step(np.int64(0))  # numpy integers are fine


def test_invalid_action_raises_without_ask():
    env = ObjectNavGymEnv(feedback="none", teacher=0.5, **KW)  # compiled already by the check_env test
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action 6: allowed are integers in \[0, 5\]"):
        env.step(6)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(teacher=1.5), r"teacher \(η\) must be a probability in \[0, 1\], got 1.5"),
        (dict(teacher=-0.1), r"teacher \(η\) must be a probability"),
        (dict(feedback="shouting"), r"unknown feedback mode 'shouting'"),
        (dict(split="kitchen_zoo"), r"unknown split 'kitchen_zoo'"),
        (dict(resolution=0), r"resolution must be a positive integer"),
        (dict(resolution="16"), r"resolution must be a positive integer"),
    ],
)
def test_bad_config_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gymnasium.make(ENV_ID, **{**KW, **kwargs})
    with pytest.raises(ValueError, match=message):
        gymnasium.make_vec(ENV_ID, num_envs=2, **{**KW, **kwargs})


# ---------------------------------------------------------------------------- vector env
def test_vector_env_spaces(vec_env):
    assert vec_env.num_envs == N
    assert vec_env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec_env.single_action_space == gymnasium.spaces.Discrete(7)
    assert vec_env.action_space == gymnasium.spaces.MultiDiscrete([7] * N)
    assert vec_env.observation_space["rgb"].shape == (N, 16, 16, 3)
    obs, info = vec_env.reset(seed=0)
    assert obs in vec_env.observation_space
    assert info["uncertainty"].shape == (N,) and info["_uncertainty"].all()
    obs, rew, term, trunc, info = vec_env.step(np.zeros(N, np.int64))
    assert obs in vec_env.observation_space
    assert rew.dtype == np.float64 and term.dtype == np.bool_ and trunc.dtype == np.bool_
    with pytest.raises(ValueError, match=r"invalid action"):
        vec_env.step(np.full(N, 7))
    with pytest.raises(ValueError, match=r"invalid action"):
        vec_env.step(np.zeros(N + 1, np.int64))


def _compare_infos(a, b, mask=None, path="info"):
    """``a`` (ours) equals ``b`` (SyncVectorEnv) wherever ``b``'s masks say a value is present."""
    for k, vb in b.items():
        if k.startswith("_"):
            np.testing.assert_array_equal(a[k], vb, err_msg=f"{path}[{k}]")
            continue
        va = a[k]
        m = b[f"_{k}"]
        if k == "final_obs":
            for i in np.flatnonzero(m):
                _assert_obs_equal(va[i], vb[i])
        elif isinstance(vb, dict):
            _compare_infos(va, vb, path=f"{path}[{k}]")
        else:
            np.testing.assert_allclose(np.asarray(va[m], np.float64), np.asarray(vb[m], np.float64),
                                       rtol=1e-6, atol=1e-6, err_msg=f"{path}[{k}]")


def test_vector_env_matches_sync_vector_of_single_envs(vec_env):
    """Same seeds and actions → the same observations, rewards, flags and (masked) infos as
    gymnasium's SyncVectorEnv over ObjectNavGymEnv in SAME_STEP mode, across several episode
    ends (Stops and truncations).  The randomness matches by construction: sub-env i gets seed
    seed + i, each reset/step splits that env's key, auto-reset is a seedless reset."""
    sync = SyncVectorEnv([lambda: ObjectNavGymEnv(feedback="segmentation", teacher=1.0, **KW)] * N,
                         autoreset_mode=AutoresetMode.SAME_STEP)
    oa, ia = vec_env.reset(seed=5)
    ob, ib = sync.reset(seed=5)
    _assert_obs_equal(oa, ob)
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(30):
        actions = rng.choice(7, size=N, p=[0.3, 0.2, 0.2, 0.1, 0.1, 0.03, 0.07])
        oa, ra, ta, tra, ia = vec_env.step(actions)
        ob, rb, tb, trb, ib = sync.step(actions)
        _assert_obs_equal(oa, ob)
        np.testing.assert_allclose(ra, rb, rtol=0, atol=1e-7)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(tra, trb)
        assert {k for k in ib if k in ia} == set(ib)
        _compare_infos(ia, ib)
        ends += int(np.sum(ta | tra))
    assert ends >= N  # the run crossed episode boundaries (12-step episodes, 30 steps)
    sync.close()


def test_vector_final_obs_is_terminal_view(vec_env):
    vec_env.reset(seed=9)
    for t in range(MAX_STEPS):
        obs, rew, term, trunc, info = vec_env.step(np.full(N, 1))
    assert trunc.all() and not term.any()
    assert info["_final_obs"].all() and info["_final_info"].all()
    assert all(fo["prev_action"] == 1 for fo in info["final_obs"])  # the old episode's last view
    assert (obs["prev_action"] == 7).all()  # the returned obs are the new episodes' first views
    assert (info["final_info"]["episode_metrics"]["length"] == MAX_STEPS).all()
    assert not info["_success"].any()  # step-only keys are absent at top level for reset sub-envs
    assert info["_uncertainty"].all()  # reset info keys are present (the fresh episodes' λ₀)
    np.testing.assert_array_equal(info["uncertainty"], info["uncertainty_initial"])


# ---------------------------------------------------------------------------- registration
def test_make_vec_modes(vec_env):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for mode in (None, "vector_entry_point"):
            kwargs = {} if mode is None else {"vectorization_mode": mode}
            env = gymnasium.make_vec(ENV_ID, num_envs=N, feedback="segmentation", teacher=1.0, **KW, **kwargs)
            assert isinstance(env.unwrapped, ObjectNavVectorEnv) and env.num_envs == N
            obs, _ = env.reset(seed=0)
            obs, *_ = env.step(np.ones(N, np.int64))
            assert obs in env.observation_space
            env.close()
        env = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", feedback="segmentation", **KW)
        assert isinstance(env.unwrapped, SyncVectorEnv)
        env.reset(seed=0)
        env.step(np.zeros(2, np.int64))
        env.close()


def test_register_idempotent_and_import_light():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()
    spec = gymnasium.spec(ENV_ID)
    assert spec.entry_point == "gtajax.interop.gym:ObjectNavGymEnv"
    assert spec.vector_entry_point == "gtajax.interop.gym:ObjectNavVectorEnv"
    code = ("import sys, gtajax, gymnasium; assert 'gtajax/ObjectNav-v0' in gymnasium.registry; "
            "bad = [m for m in ('jax', 'brax', 'gtajax.env.core', 'gtajax.interop.gym') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------- gymnasium's own wrappers
def test_record_episode_statistics_single_env(seg_env):
    """Issue 23, item 12: gymnasium.wrappers.RecordEpisodeStatistics (CleanRL's default) on the
    single env: info["episode"] is the wrapper's (r, l, t), gtajax's record is episode_metrics."""
    from gymnasium.wrappers import RecordEpisodeStatistics

    env = RecordEpisodeStatistics(seg_env)
    env.reset(seed=4)
    total = 0.0
    for t in range(1, MAX_STEPS + 1):
        _, r, term, trunc, info = env.step(1)
        total += r
    assert trunc and set(info["episode"]) == {"r", "l", "t"}
    assert int(info["episode"]["l"]) == MAX_STEPS == int(info["episode_metrics"]["length"])
    assert float(info["episode"]["r"]) == pytest.approx(total)
    assert len(env.length_queue) == 1


@pytest.mark.parametrize("mode", ["default (SAME_STEP)", "sync (NEXT_STEP)"])
def test_vector_wrappers_in_both_autoreset_modes(mode):
    """gymnasium.wrappers.vector.RecordEpisodeStatistics over make_vec's default (our vector env,
    SAME_STEP) and vectorization_mode="sync" (SyncVectorEnv, NEXT_STEP): the same episodes of 12
    left turns are counted, with their lengths, in both — though the NEXT_STEP stream has one
    extra reset step per episode (reward 0, the action ignored), as the module docstring says."""
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    sync = mode.startswith("sync")
    kwargs = {"vectorization_mode": "sync"} if sync else {}
    env = RecordEpisodeStatistics(gymnasium.make_vec(ENV_ID, num_envs=2, feedback="segmentation", teacher=1.0,
                                                     **KW, **kwargs))
    assert env.env.metadata["autoreset_mode"] == (AutoresetMode.NEXT_STEP if sync else AutoresetMode.SAME_STEP)
    env.reset(seed=0)
    ends, rewards_after_end = [], []
    prev_done = np.zeros(2, bool)
    for t in range(2 * MAX_STEPS + 1):
        _, r, term, trunc, info = env.step(np.ones(2, np.int64))
        rewards_after_end += list(r[prev_done])
        done = term | trunc
        if done.any():
            assert info["_episode"].tolist() == done.tolist()
            ends.append((t, info["episode"]["l"][done].tolist()))
            key = "episode_metrics"
            got = info[key]["length"] if sync else info["final_info"][key]["length"]
            assert (np.asarray(got)[done] == MAX_STEPS).all()
        prev_done = done
    # SAME_STEP: episodes end at calls 12 and 24; NEXT_STEP: at 12 and 25 (call 13 was the reset)
    assert ends == ([(11, [12, 12]), (24, [12, 12])] if sync else [(11, [12, 12]), (23, [12, 12])])
    assert (rewards_after_end == [0.0, 0.0]) if sync else all(x != 0.0 for x in rewards_after_end)
    env.close()
