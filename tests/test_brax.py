"""The Brax adapter (gtajax.interop.brax_env) under Brax's training wrappers."""

from __future__ import annotations

import subprocess
import sys
import warnings

import pytest

with warnings.catch_warnings():  # brax imports jaxopt, which warns that it is unmaintained
    warnings.simplefilter("ignore", DeprecationWarning)
    pytest.importorskip("brax")
    import brax.envs.wrappers.training  # noqa: F401

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from brax.envs.base import Env  # noqa: E402
from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper, VmapWrapper  # noqa: E402

from gtajax.interop.brax_env import ObjectNavBraxEnv  # noqa: E402

MAX_STEPS = 12
B = 4
STEPS = 300


@pytest.fixture(scope="module")
def base():
    return ObjectNavBraxEnv(feedback="segmentation", teacher=1.0, resolution=16, kitchens=("kitchen_06",),
                            max_steps=MAX_STEPS)


def test_sizes(base):
    assert isinstance(base, Env)
    assert base.action_size == 7 and base.backend == "gtajax" and base.episode_length == MAX_STEPS
    assert base.observation_size == 16 * 16 * 3 + 16 * 16 + 16 * 16 + 7 + 384 + 1 + 8
    d = ObjectNavBraxEnv(base.config, obs_mode="dict")
    assert d.observation_size["rgb"] == (16, 16, 3) and d.observation_size["mask"] == (16, 16)
    with pytest.raises(ValueError, match="unknown obs_mode"):
        ObjectNavBraxEnv(base.config, obs_mode="pixels")


def test_wrapped_rollout_jitted(base):
    env = AutoResetWrapper(VmapWrapper(EpisodeWrapper(base, base.episode_length, 1), batch_size=B))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert state.obs.shape == (B, base.observation_size) and state.obs.dtype == jnp.float32

    # mostly navigation, rare Stops: episodes end both by Stop (termination) and by the step limit
    probs = jnp.array([0.3, 0.2, 0.2, 0.1, 0.1, 0.02, 0.08])

    @jax.jit
    def rollout(state, key):
        def body(s, k):
            logits = jnp.log(probs)
            a = jax.random.categorical(k, logits, shape=(B,))
            onehot = jax.nn.one_hot(a, base.action_size)  # Brax passes float action vectors
            s = env.step(s, onehot)
            stopped = a == 5
            first = jnp.all(s.obs == s.info["first_obs"], axis=-1)
            return s, (s.reward, s.done, s.info["truncation"], first, s.info["uncertainty"], stopped)

        return jax.lax.scan(body, state, jax.random.split(key, STEPS))

    state, (reward, done, trunc, first, lam, stopped) = rollout(state, jax.random.PRNGKey(1))
    reward, done, trunc, first, lam, stopped = map(np.asarray, (reward, done, trunc, first, lam, stopped))
    assert reward.shape == (STEPS, B) and np.isfinite(reward).all()
    assert done.sum() > B  # many episode ends over 300 steps of 12-step episodes
    assert trunc.sum() > 0 and ((done - trunc) > 0).sum() > 0  # both truncations and Stops
    assert (trunc <= done).all()
    assert (done[stopped] == 1).all()  # Stop terminates; the adapter itself sets done only then
    assert (trunc[stopped] == 0).all()
    assert ((done > 0) == (stopped | (trunc > 0))).all()
    # Brax's auto-reset restores the cached first state/obs where done
    assert first[done > 0].all()
    assert (lam >= 0).all()
    m = state.info["episode_metrics"]
    assert set(m) >= {"sum_reward", "length", "success", "spl", "asks"}
    assert (np.asarray(state.info["steps"]) <= MAX_STEPS).all()


def test_action_forms(base):
    """Integer ids and float vectors (one-hot or logits: argmax) name the same action (no compile)."""
    for a in (0, 2, 5, 6):
        assert int(base._action(jnp.int32(a))) == a
        assert int(base._action(jnp.array([a], jnp.int32))) == a
        assert int(base._action(jax.nn.one_hot(a, base.action_size))) == a
        assert int(base._action(jnp.arange(7.0) * (jnp.arange(7) == a) - 1.0)) == a


def test_rest_of_gtajax_does_not_import_brax():
    code = ("import sys, gtajax, gtajax.interop.gym, gtajax.env.core; "
            "assert 'brax' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_step_keeps_wrapper_keys(base):
    """Keys a wrapper put in state.metrics / state.info survive step (EvalWrapper adds "reward"),
    so a scan over the wrapped step sees one pytree; traced with eval_shape (nothing compiled)."""
    state = jax.eval_shape(base.reset, jax.random.PRNGKey(0))
    state = state.replace(metrics=dict(state.metrics, reward=state.reward),
                          info=dict(state.info, mine=jax.ShapeDtypeStruct((3,), jnp.float32)))
    out = jax.eval_shape(base.step, state, jax.ShapeDtypeStruct((), jnp.int32))
    assert jax.tree_util.tree_structure(out.metrics) == jax.tree_util.tree_structure(state.metrics)
    assert set(out.info) == set(state.info)


def test_brax_ppo_trains_on_the_adapter():
    """Issue 23, item 11: brax's own trainer, brax.training.agents.ppo.train, runs two
    iterations (training and its EvalWrapper evaluation) on the adapter — with JAX's removed
    device_put_replicated restored by gtajax.interop.brax_env (see its docstring)."""
    from brax.training.agents.ppo import train as ppo

    assert hasattr(jax, "device_put_replicated")
    env = ObjectNavBraxEnv(feedback="segmentation", teacher=1.0, resolution=16, kitchens=("kitchen_06",),
                           max_steps=MAX_STEPS)
    progress = []
    make_policy, params, metrics = ppo.train(
        env, num_timesteps=64, episode_length=MAX_STEPS, num_envs=4, batch_size=4, num_minibatches=1,
        unroll_length=4, num_updates_per_batch=1, num_evals=2, num_eval_envs=4, learning_rate=1e-3, seed=0,
        progress_fn=lambda step, m: progress.append((step, dict(m))))
    assert [s for s, _ in progress] == [0, 64]
    m = progress[-1][1]
    for k in ("eval/episode_reward", "eval/episode_success", "eval/episode_spl", "eval/avg_episode_length"):
        assert k in m and np.isfinite(float(m[k])), k
    # the trained policy acts: a continuous vector whose argmax is the discrete action
    policy = make_policy(params, deterministic=True)
    state = env.reset(jax.random.PRNGKey(1))
    action, _ = policy(state.obs, jax.random.PRNGKey(2))
    assert action.shape == (env.action_size,)
    assert 0 <= int(env._action(action)) < env.action_size
