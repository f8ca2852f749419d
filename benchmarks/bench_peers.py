"""Peers on the same cores: a published JAX grid world stepping random actions (issue 8, 2c).

Navix (``Navix-Empty-8x8-v0``, symbolic observation) and XLand-MiniGrid (``MiniGrid-Empty-8x8``,
symbolic 7×7×2), each with its own auto-reset, ``jit`` of a ``lax.scan`` over the ``vmap``-ped
step, random actions, the same batch sizes as gtajax's env benchmark.  Install the peers with
``pip install -e ".[bench]"``; a missing peer is reported as skipped.

    python -m benchmarks.bench_peers [--quick]
"""

from __future__ import annotations

import argparse

from benchmarks.common import ensure_hugepages, machine, table, timeit, write_json

STEPS = 64


def _navix_roll(batch: int, steps: int):
    import jax
    import jax.numpy as jnp
    import navix as nx

    env = nx.make("Navix-Empty-8x8-v0")
    n_act = int(env.action_space.maximum) + 1
    ts = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))

    @jax.jit
    def roll(ts, key):
        def body(ts, k):
            a = jax.random.randint(k, (batch,), 0, n_act)
            ts = jax.vmap(env.step)(ts, a)
            return ts, ts.reward.sum()
        return jax.lax.scan(body, ts, jax.random.split(key, steps))

    return roll, ts


def _xminigrid_roll(batch: int, steps: int):
    import jax
    import xminigrid
    from xminigrid.wrappers import GymAutoResetWrapper

    env, params = xminigrid.make("MiniGrid-Empty-8x8")
    env = GymAutoResetWrapper(env)
    n_act = env.num_actions(params)
    ts = jax.vmap(env.reset, in_axes=(None, 0))(params, jax.random.split(jax.random.PRNGKey(0), batch))

    @jax.jit
    def roll(ts, key):
        def body(ts, k):
            a = jax.random.randint(k, (batch,), 0, n_act)
            ts = jax.vmap(env.step, in_axes=(None, 0, 0))(params, ts, a)
            return ts, ts.reward.sum()
        return jax.lax.scan(body, ts, jax.random.split(key, steps))

    return roll, ts


PEERS = {"navix Navix-Empty-8x8-v0 (symbolic)": _navix_roll, "xminigrid MiniGrid-Empty-8x8 (symbolic)": _xminigrid_roll}


def run(batches=(64, 256, 1024, 4096, 8192), steps: int = STEPS, repeats: int = 5, out_dir=None) -> dict:
    import jax

    rows = []
    for name, make in PEERS.items():
        for b in batches:
            try:
                roll, ts = make(b, steps)
            except ImportError as e:
                rows.append({"peer": name, "batch": b, "steps_per_s": None, "skipped": f"not installed ({e.name})"})
                break
            key = jax.random.PRNGKey(1)
            ts, out = roll(ts, key)
            jax.block_until_ready(out)
            state = {"ts": ts}

            def once():
                state["ts"], o = roll(state["ts"], key)
                jax.block_until_ready(o)

            sec = timeit(once, repeats)
            rows.append({"peer": name, "batch": b, "steps_per_s": b * steps / sec})
    payload = {"benchmark": "peers", "steps_per_call": steps, "rows": rows, "machine": machine()}
    write_json("peers.json", payload, out_dir)
    print(table(rows, ["peer", "batch", "steps_per_s"]))
    return payload


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run)")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    ensure_hugepages()
    if a.quick:
        run(batches=(64,), steps=8, repeats=3, out_dir=a.out)
    else:
        run(out_dir=a.out)


if __name__ == "__main__":
    main()
