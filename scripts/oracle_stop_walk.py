"""How often would a random walk succeed if it stopped perfectly?  ``python scripts/oracle_stop_walk.py``

The stepping stone a searching agent needs (issue 22, experiments/results/trials.md): 1024 random
walks from the fixed start poses of the training kitchens (both-seen split, 32 px, a fresh
placement and target each), MoveAhead with probability 0.4, each turn 0.2, each look 0.1, never
Stop; a walk "succeeds" at the first step from which Stop would succeed (the env's
``info["stop_would_succeed"]``: the target visible and within 1.0 m).
"""
import jax
import jax.numpy as jnp
import numpy as np

from gtajax.env.core import EnvConfig, ObjectNavEnv

B, T = 1024, 200
env = ObjectNavEnv(EnvConfig(split="both_seen", feedback="none", teacher=0.0, resolution=32, max_steps=500))
params = env.default_params()
logits = jnp.log(jnp.array([0.4, 0.2, 0.2, 0.1, 0.1]))


@jax.jit
def walk(key):
    k0, k1 = jax.random.split(key)
    _, s = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, B), params)

    def step(s, k):
        ka, ke = jax.random.split(k)
        a = jax.random.categorical(ka, logits, shape=(B,)).astype(jnp.int32)
        _, s2, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(jax.random.split(ke, B), s, a, params)
        return s2, info["stop_would_succeed"]

    return jax.lax.scan(step, s, jax.random.split(k1, T))[1]


ok = np.asarray(walk(jax.random.PRNGKey(0)))  # [T, B]
first = np.where(ok.any(0), ok.argmax(0), 10 ** 9)
for n in (5, 10, 20, 50, 100, 200):
    print(f"random walk with an oracle Stop: success within {n} steps: {np.mean(first < n):.3f}")
print(f"fraction of steps in a success state: {ok.mean():.4f}")
