"""How often would a random walk succeed if it stopped perfectly?  ``python scripts/oracle_stop_walk.py``

The stepping stone a searching agent needs (issue 22, experiments/results/trials.md): 1024 random
walks from the fixed start poses of the training kitchens (both-seen split, 32 px, a fresh
placement and target each) by ``gtajax.pretrain.random_walks``: MoveAhead with probability 0.4,
each turn 0.2, each look 0.1, never Stop; a walk "succeeds" at the first step from which Stop
would succeed (the env's ``info["stop_would_succeed"]``: the target visible and within 1.0 m).

    python scripts/oracle_stop_walk.py [walks=1024] [steps=200]
"""

from __future__ import annotations

import dataclasses
import sys

from gtajax.cli import UserError, option, run_cli


@dataclasses.dataclass
class OracleStopWalkArgs:
    """The keys of ``scripts/oracle_stop_walk.py`` (``--help`` prints them)."""

    walks: int = option(1024, "random walks, one environment each")
    steps: int = option(200, "steps of every walk")


def main(argv: list[str] | None = None) -> int:
    return run_cli(__doc__, OracleStopWalkArgs, argv, _run, name="oracle_stop_walk",
                   what="loading JAX, then the training kitchens")


def _run(a: dict) -> None:
    for k in ("walks", "steps"):
        if a[k] < 1:
            raise UserError(f"bad value {k}={a[k]}: at least 1")
    # deferred: JAX and the env load after the first line
    import jax
    import numpy as np

    from gtajax.env.core import EnvConfig, ObjectNavEnv
    from gtajax.pretrain import random_walks

    B, T = a["walks"], a["steps"]
    env = ObjectNavEnv(EnvConfig(split="both_seen", feedback="none", teacher=0.0, resolution=32, max_steps=500))
    ok = np.asarray(random_walks(env, env.default_params(), B, T, jax.random.PRNGKey(0),
                                 lambda obs, info: info["stop_would_succeed"]))  # [T, B]
    first = np.where(ok.any(0), ok.argmax(0), 10 ** 9)
    for n in (5, 10, 20, 50, 100, 200):
        print(f"random walk with an oracle Stop: success within {n} steps: {np.mean(first < n):.3f}")
    print(f"fraction of steps in a success state: {ok.mean():.4f}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
