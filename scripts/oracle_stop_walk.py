"""How often would a random walk succeed if it stopped perfectly?  ``python scripts/oracle_stop_walk.py``

The stepping stone a searching agent needs (issue 22, experiments/results/trials.md): 1024 random
walks from the fixed start poses of the training kitchens (both-seen split, 32 px, a fresh
placement and target each) by ``gtajax.pretrain.random_walks``: MoveAhead with probability 0.4,
each turn 0.2, each look 0.1, never Stop; a walk "succeeds" at the first step from which Stop
would succeed (the env's ``info["stop_would_succeed"]``: the target visible and within 1.0 m).
"""
import jax
import numpy as np

from gtajax.env.core import EnvConfig, ObjectNavEnv
from gtajax.pretrain import random_walks

B, T = 1024, 200
env = ObjectNavEnv(EnvConfig(split="both_seen", feedback="none", teacher=0.0, resolution=32, max_steps=500))
ok = np.asarray(random_walks(env, env.default_params(), B, T, jax.random.PRNGKey(0),
                             lambda obs, info: info["stop_would_succeed"]))  # [T, B]
first = np.where(ok.any(0), ok.argmax(0), 10 ** 9)
for n in (5, 10, 20, 50, 100, 200):
    print(f"random walk with an oracle Stop: success within {n} steps: {np.mean(first < n):.3f}")
print(f"fraction of steps in a success state: {ok.mean():.4f}")
