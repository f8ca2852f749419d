"""Peers on the same cores: a published JAX grid world stepping random actions (issue 8, 2c).

Navix (``Navix-Empty-8x8-v0``, symbolic observation, and with its 64×64 RGB observation,
``observation_fn=navix.observations.rgb``: the peer of gtajax's rendered frames) and XLand-MiniGrid
(``MiniGrid-Empty-8x8``, symbolic 7×7×2), each with its own auto-reset, ``jit`` of a ``lax.scan``
over the ``vmap``-ped step, random actions, the same batch sizes as gtajax's env benchmark — and
gtajax's own step (bench_env's scan) timed in the same process at the same batches.

Every program is compiled first; then each round times every one of them once, in turn, so a
ratio compares two programs timed seconds apart: the host's speed drifts by up to 2× within a
minute here, more than the ratios it would otherwise blur.  ``gtajax_over_peer_same_process``
is, per peer and batch, the median over the rounds of that round's gtajax steps/s over the
peer's, everything on one device; ``gtajax_over_peer_same_process_2dev`` the same with each
program's batch split over two host devices by ``jax.shard_map`` (as bench_env's headline and
the trainer split gtajax's), at ``SPLIT_BATCHES`` — the process gets one host device per core
(none such rows on a one-core machine).  Install the peers with ``pip install -e ".[bench]"``;
a missing peer is reported as skipped.

    python -m benchmarks.bench_peers [quick=true] [out=FOLDER]
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time

from benchmarks.common import machine, table, write_json
from gtajax.cli import option, reexec_with_hugepages, run_cli

STEPS = 64
BATCHES = (64, 256, 1024, 4096, 8192)
SPLIT_BATCHES = (4096,)  # batches also timed split over two devices


def _navix_run(rgb: bool = False):
    """``(init(batch), run(ts, key) → (ts, checksum))``: Navix's scan, un-jitted."""
    import jax
    import navix as nx

    env = nx.make("Navix-Empty-8x8-v0", observation_fn=nx.observations.rgb) if rgb else nx.make("Navix-Empty-8x8-v0")
    n_act = int(env.action_space.maximum) + 1

    def init(batch):
        return jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), batch))

    def run(ts, key, steps):
        b = jax.tree.leaves(ts)[0].shape[0]

        def body(ts, k):
            a = jax.random.randint(k, (b,), 0, n_act)
            ts = jax.vmap(env.step)(ts, a)
            # the observation must stay alive (as gtajax's benchmark keeps its pixels)
            return ts, ts.reward.sum() + ts.observation.reshape(b, -1)[:, 0].sum()

        ts, out = jax.lax.scan(body, ts, jax.random.split(key, steps))
        return ts, out.sum()

    return init, run


def _navix_rgb_run():
    return _navix_run(rgb=True)


def _xminigrid_run():
    import jax
    import xminigrid
    from xminigrid.wrappers import GymAutoResetWrapper

    env, params = xminigrid.make("MiniGrid-Empty-8x8")
    env = GymAutoResetWrapper(env)
    n_act = env.num_actions(params)

    def init(batch):
        return jax.vmap(env.reset, in_axes=(None, 0))(params, jax.random.split(jax.random.PRNGKey(0), batch))

    def run(ts, key, steps):
        b = jax.tree.leaves(ts)[0].shape[0]

        def body(ts, k):
            a = jax.random.randint(k, (b,), 0, n_act)
            ts = jax.vmap(env.step, in_axes=(None, 0, 0))(params, ts, a)
            return ts, ts.reward.sum()

        ts, out = jax.lax.scan(body, ts, jax.random.split(key, steps))
        return ts, out.sum()

    return init, run


def _prepare_peer(init, run, batch: int, steps: int, devices: int):
    """Compile and warm up a peer's scan on ``devices`` devices: ``call(r)`` → seconds of the
    r-th timed call (its state carried on from the last)."""
    import functools

    import jax

    from benchmarks.bench_env import device_mesh

    ts = init(batch)
    body = functools.partial(run, steps=steps)
    mesh = device_mesh(batch, devices)  # the mesh bench_env splits gtajax's batch over
    if mesh is None:
        fn = jax.jit(body)
    else:
        from jax.sharding import NamedSharding, PartitionSpec as P

        def split(ts, key):  # each device its own envs and its own key, as bench_env splits gtajax's
            ts, out = body(ts, jax.random.fold_in(key, jax.lax.axis_index("d")))
            return ts, jax.lax.psum(out, "d")

        fn = jax.jit(jax.shard_map(split, mesh=mesh, in_specs=(P("d"), P()), out_specs=(P("d"), P()),
                                   check_vma=False))
        ts = jax.device_put(ts, NamedSharding(mesh, P("d")))
    box = [fn(ts, jax.random.PRNGKey(1))[0]]
    jax.block_until_ready(box[0])

    def call(r):
        t = time.perf_counter()
        box[0], out = fn(box[0], jax.random.PRNGKey(2 + r))
        jax.block_until_ready((box[0], out))
        return time.perf_counter() - t

    return call


_GTAJAX_ENVS: dict = {}


def _prepare_gtajax(batch: int, steps: int, devices: int, quick: bool = False):
    """gtajax's own step in this process, as bench_env times it (32 px RGB-D + segmentation, the
    teacher's mask, Φ, auto-reset; the ten both-seen kitchens; 16 px and one kitchen in quick)."""
    from benchmarks.bench_env import make_env, prepare_jax

    cfg = (("kitchen_06",), 16) if quick else ((), 32)
    if cfg not in _GTAJAX_ENVS:
        _GTAJAX_ENVS[cfg] = make_env("both_seen", *cfg)
    call, _ = prepare_jax(_GTAJAX_ENVS[cfg], batch, steps, devices=devices)
    return lambda r: call(r)[0]


GTAJAX = "gtajax ObjectNav (RGB-D + segmentation, Φ; 32 px, 16 px in quick=true)"
PEERS = {"navix Navix-Empty-8x8-v0 (symbolic)": _navix_run,
         "navix Navix-Empty-8x8-v0 (rgb 64x64)": _navix_rgb_run, "xminigrid MiniGrid-Empty-8x8 (symbolic)": _xminigrid_run}


def run(batches=BATCHES, split_batches=SPLIT_BATCHES, steps: int = STEPS, repeats: int = 5, out_dir=None,
        quick: bool = False) -> dict:
    import jax

    two = len(jax.devices()) >= 2
    layouts = [(b, 1) for b in batches] + ([(b, 2) for b in split_batches] if two else [])
    calls, rows = {}, []  # (peer, batch, devices) → call; rows of the skipped
    for b, d in layouts:
        calls[(GTAJAX, b, d)] = _prepare_gtajax(b, steps, d, quick=quick)
    for name, make in PEERS.items():
        try:
            init, peer_run = make()
        except ImportError as e:
            rows.append({"peer": name, "batch": None, "devices": None, "steps_per_s": None,
                         "skipped": f"not installed ({e.name})"})
            continue
        for b, d in layouts:
            calls[(name, b, d)] = _prepare_peer(init, peer_run, b, steps, d)
    rates = {k: [] for k in calls}
    for r in range(repeats):  # alternated: each round times every program once
        for k, call in calls.items():
            rates[k].append(k[1] * steps / call(r))
    for (name, b, d), v in rates.items():
        rows.append({"peer": name, "batch": b, "devices": d, "steps_per_s": statistics.median(v),
                     "steps_per_s_rounds": v})
    payload = {"benchmark": "peers", "steps_per_call": steps, "rounds": repeats, "rows": rows, "machine": machine(),
               "gtajax_over_peer_same_process": _ratios(rates, 1),
               "gtajax_over_peer_same_process_2dev": _ratios(rates, 2)}
    write_json("peers.json", payload, out_dir)
    print(table([r for r in rows if r.get("steps_per_s")], ["peer", "batch", "devices", "steps_per_s"]))
    return payload


def _ratios(rates: dict, devices: int) -> dict:
    """``{peer: {batch: r}}``: the median over the rounds of gtajax's steps/s over the peer's in
    that round, both on ``devices`` devices."""
    out: dict = {}
    for (name, b, d), v in rates.items():
        own = rates.get((GTAJAX, b, d))
        if name != GTAJAX and d == devices and own:
            out.setdefault(name, {})[str(b)] = statistics.median(g / p for g, p in zip(own, v))
    return out


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "tiny sizes (a smoke run)")
    out: str = option("", "results folder (default benchmarks/results)")


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(a: Options) -> None:
    reexec_with_hugepages(0)  # huge pages, and one host device per core for the split rows
    if a.quick:
        run(batches=(64,), split_batches=(64,), steps=8, repeats=3, out_dir=a.out or None, quick=True)
    else:
        run(out_dir=a.out or None)


if __name__ == "__main__":
    sys.exit(main())
