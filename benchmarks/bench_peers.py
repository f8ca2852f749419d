"""Peers on the same cores: a published JAX grid world stepping random actions (issue 8, 2c).

Navix (``Navix-Empty-8x8-v0``, symbolic observation, and with its 64×64 RGB observation,
``observation_fn=navix.observations.rgb``: the peer of gtajax's rendered frames) and XLand-MiniGrid (``MiniGrid-Empty-8x8``,
symbolic 7×7×2), each with its own auto-reset, ``jit`` of a ``lax.scan`` over the ``vmap``-ped
step, random actions, the same batch sizes as gtajax's env benchmark — and gtajax's own step timed
in the same process at the same batches (``gtajax_over_peer_same_process``: its steps/s over each
peer's, batch by batch; one device for all).  Install the peers with
``pip install -e ".[bench]"``; a missing peer is reported as skipped.

    python -m benchmarks.bench_peers [quick=true] [out=FOLDER]
"""

from __future__ import annotations

import dataclasses
import sys

from benchmarks.common import ensure_hugepages, machine, table, timeit, write_json
from gtajax.cli import option, run_cli

STEPS = 64


def _navix_roll(batch: int, steps: int, rgb: bool = False):
    import jax
    import navix as nx

    env = nx.make("Navix-Empty-8x8-v0", observation_fn=nx.observations.rgb) if rgb else nx.make("Navix-Empty-8x8-v0")
    n_act = int(env.action_space.maximum) + 1
    ts = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))

    @jax.jit
    def roll(ts, key):
        def body(ts, k):
            a = jax.random.randint(k, (batch,), 0, n_act)
            ts = jax.vmap(env.step)(ts, a)
            # the observation must stay alive (as gtajax's benchmark keeps its pixels)
            return ts, ts.reward.sum() + ts.observation.reshape(batch, -1)[:, 0].sum()
        return jax.lax.scan(body, ts, jax.random.split(key, steps))

    return roll, ts


def _navix_rgb_roll(batch: int, steps: int):
    return _navix_roll(batch, steps, rgb=True)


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


_GTAJAX_ENVS: dict = {}


def _gtajax_roll(batch: int, steps: int, quick: bool = False):
    """gtajax's own step in this process, as bench_env times it (32 px RGB-D + segmentation, the
    teacher's mask, Φ, auto-reset; the ten both-seen kitchens), on one device like the peers."""
    import jax

    from benchmarks.bench_env import make_env, rollout_fn

    cfg = (("kitchen_06",), 16) if quick else ((), 32)
    if cfg not in _GTAJAX_ENVS:
        env = make_env("both_seen", *cfg)
        _GTAJAX_ENVS[cfg] = (env, env.default_params())
    env, params = _GTAJAX_ENVS[cfg]
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), batch), params)
    fn = rollout_fn(env, steps)

    def roll(states, key):
        states, acc, _ = fn(key, states, params)
        return states, acc

    return roll, states


GTAJAX = "gtajax ObjectNav (RGB-D + segmentation, Φ; 32 px, 16 px in quick=true)"
PEERS = {"navix Navix-Empty-8x8-v0 (symbolic)": _navix_roll,
         "navix Navix-Empty-8x8-v0 (rgb 64x64)": _navix_rgb_roll, "xminigrid MiniGrid-Empty-8x8 (symbolic)": _xminigrid_roll}


def run(batches=(64, 256, 1024, 4096, 8192), steps: int = STEPS, repeats: int = 5, out_dir=None,
        quick: bool = False) -> dict:
    import functools

    import jax

    rows = []
    for name, make in {GTAJAX: functools.partial(_gtajax_roll, quick=quick), **PEERS}.items():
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
    payload = {"benchmark": "peers", "steps_per_call": steps, "rows": rows, "machine": machine(),
               "gtajax_over_peer_same_process": _ratios(rows)}
    write_json("peers.json", payload, out_dir)
    print(table(rows, ["peer", "batch", "steps_per_s"]))
    return payload


def _ratios(rows: list[dict]) -> dict:
    """gtajax's steps/s over each peer's at the same batch, in this process: ``{peer: {batch: r}}``."""
    own = {r["batch"]: r["steps_per_s"] for r in rows if r["peer"] == GTAJAX and r.get("steps_per_s")}
    out: dict = {}
    for r in rows:
        if r["peer"] != GTAJAX and r.get("steps_per_s") and r["batch"] in own:
            out.setdefault(r["peer"], {})[str(r["batch"])] = own[r["batch"]] / r["steps_per_s"]
    return out


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "tiny sizes (a smoke run)")
    out: str = option("", "results folder (default benchmarks/results)")


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(a: Options) -> None:
    ensure_hugepages()
    if a.quick:
        run(batches=(64,), steps=8, repeats=3, out_dir=a.out or None, quick=True)
    else:
        run(out_dir=a.out or None)


if __name__ == "__main__":
    sys.exit(main())
