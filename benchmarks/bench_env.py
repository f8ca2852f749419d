"""Environment steps/s with random actions versus the number of environments.

jax       : one jitted ``lax.scan`` over ``T`` steps of the vmapped ``ObjectNavEnv.step`` (random
            actions drawn inside the scan, auto-reset included), feedback = segmentation, the
            uncertainty map on, default resolution (32 px), the both_seen split (10 kitchens).  The
            observation is kept alive by folding a checksum of its pixels and feedback mask into
            the carry (otherwise XLA would drop the render).  Timed after a warm-up call; median
            (and best) of ``repeats`` calls.  The batch is split over the host's XLA devices
            (one per core, ``devices=N``) by ``jax.shard_map``, as the trainer splits it; the
            map-off batch is also timed on one device (``jax_1dev``: the scaling).
gym       : the same through ``gtajax.interop.gym.ObjectNavVectorEnv`` (numpy actions in, numpy
            observations/infos out, per step), when that module exists.
reference : ``tests/reference_env.py`` — the NumPy one-env-at-a-time step (rendering each frame with
            the package's cached renderer) — stepping environments one at a time in a Python
            loop: "the classic simulator".  Measured in the same run; the speed-up ratio is
            jax steps/s ÷ reference steps/s.
map off   : the same jax scan with the Φ update replaced by the identity
            (``gtajax.uncertainty.update`` monkeypatched to return ``phi``: "phi_update_off") and
            additionally λ = ΣΦ − max Φ replaced by 0 ("map_off"); the map's share of the step is
            ``1 − t(off) / t(on)``, the median over rounds in which the three scans (Φ on, Φ update
            off, map off) are called in turn (issue 4 wants < 20 %).
hires     : the jax scan at 64 and 128 px for 4096 environments, on two kitchens (a bank of all
            ten at 128 px takes minutes to build, and steps/s hardly depends on the kitchen
            count: the step gathers from one kitchen's cache per env); full run only.

    python benchmarks/bench_env.py               # full run (~7 min on 2 cores)
    python benchmarks/bench_env.py quick=true    # smoke run: one small kitchen, 16 px, 8 envs, no 64 px

The script re-executes itself with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` when that is not set
(it gave 1.7× on rendering here).  Writes ``benchmarks/results/env.json`` (``out=``) and prints a
table.  The machine may be shared: the load average is recorded with the results.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.atomic import write_text
from gtajax.cli import option, run_cli
from gtajax.render import culling
from gtajax.world import objects

ROOT = Path(__file__).resolve().parent
REPO = ROOT.parent
DEFAULT_OUT = ROOT / "results" / "env.json"

FULL = dict(
    split="both_seen",
    kitchens=(),
    resolution=32,
    batches=(64, 256, 1024, 4096, 8192),
    steps_total=1 << 16,  # env steps per timed call: T = clip(steps_total / batch, 16, 256)
    map_off_batches=(4096,),
    map_off_variants=("phi_update_off", "map_off"),
    map_off_rounds=6,  # alternated rounds of Φ on / Φ update off / map off
    hires=((64, 4096), (128, 4096)),  # (resolution, batch) of the high-resolution runs
    hires_kitchens=("kitchen_01", "kitchen_02"),
    gym_batches=(64, 1024),  # 4096 (16 K/s, below 1024's 27 K) dropped to keep the suite under 15 min
    gym_steps_total=1 << 15,
    reference_envs=16,
    reference_seconds=10.0,
    repeats=3,
    limits_batch=4096,  # the batch whose FLOPs and bytes are set against the machine's ceilings
)
QUICK = dict(
    split="both_seen",
    kitchens=("kitchen_06",),
    resolution=16,
    batches=(8,),
    steps_total=32,
    map_off_batches=(8,),
    map_off_variants=("map_off",),
    map_off_rounds=2,
    hires=(),  # no high-resolution runs in the smoke run
    hires_kitchens=(),
    gym_batches=(8,),
    gym_steps_total=32,
    reference_envs=2,
    reference_seconds=0.5,
    repeats=2,
    limits_batch=None,  # the largest
)


def _scan_len(cfg, batch):
    return int(np.clip(cfg["steps_total"] // batch, 2 if cfg is QUICK else 16, 256))


def make_env(split, kitchens, resolution):
    """The core env (shared with the gymnasium adapter's cache when that module exists)."""
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    config = EnvConfig(split=split, kitchens=tuple(kitchens), feedback="segmentation", teacher=1.0,
                       resolution=resolution)
    try:
        from gtajax.interop.gym import core_env

        return core_env(config)
    except ImportError:
        env = ObjectNavEnv(config)
        env.default_params()
        return env


def obs_bytes_per_step(env) -> int:
    """Bytes of one env's observation as the trainer stores it (``trainer.compact_obs``: the packed
    uint32 pixels, H·W·4 bytes, plus the target, teacher and previous-action scalars) — what a
    step must write at the least; the decoded rgb/depth/mask are fused away when unused."""
    from gtajax.learn.agent import compact_obs

    params = env.default_params()
    obs, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), params)
    cobs = jax.eval_shape(lambda o: compact_obs(o, env.config.feedback), obs)
    return int(sum(np.prod(x.shape, dtype=np.int64) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(cobs)))


def rollout_fn(env, steps: int, mesh=None):
    """jit(scan of the vmapped step): (key, states, params) → (states, checksum, episodes ended).

    ``params`` (the bank, hundreds of MB) enter as an argument, never as a compiled constant.
    With a ``mesh`` (axis "d") the batch is split over its devices by ``jax.shard_map``, as the
    trainer splits it: each device steps its own envs with its own key."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    n_actions = env.num_actions

    def run(key, states, params):
        if mesh is not None:
            key = jax.random.fold_in(key, jax.lax.axis_index("d"))
        def body(carry, _):
            key, states, acc, eps = carry
            key, ka, ks = jax.random.split(key, 3)
            b = states.t.shape[0]
            actions = jax.random.randint(ka, (b,), 0, n_actions)
            obs, states, reward, done, info = step(jax.random.split(ks, b), states, actions, params)
            # keep the observation alive as the trainer consumes it: the packed pixels (their target
            # bit is the feedback mask; the float obs["mask"] decoded from it is for gym users)
            acc = acc + jnp.sum(obs["pixels"])
            return (key, states, acc, eps + jnp.sum(done)), None

        init = (key, states, jnp.uint32(0), jnp.int32(0))
        (key, states, acc, eps), _ = jax.lax.scan(body, init, None, length=steps)
        if mesh is not None:
            acc, eps = jax.lax.psum(acc, "d"), jax.lax.psum(eps, "d")
        return states, acc, eps

    if mesh is None:
        return jax.jit(run)
    from jax.sharding import PartitionSpec as P

    return jax.jit(jax.shard_map(run, mesh=mesh, in_specs=(P(), P("d"), P()), out_specs=(P("d"), P(), P()),
                                 check_vma=False))


def device_mesh(batch, devices):
    """A 1-D mesh over ``devices`` host devices (None: one device, or a batch they do not divide)."""
    n = min(devices, len(jax.devices()))
    if n <= 1 or batch % n:
        return None
    return jax.make_mesh((n,), ("d",), devices=jax.devices()[:n])


def prepare_jax(env, batch, steps, seed=0, devices=1):
    """Compile and warm up the jax scan: ``(call, row)``. ``call(r)`` makes the r-th timed call
    (its states carried on from the last) and returns ``(seconds, episodes ended)``; ``row`` holds
    what :func:`timed_row` completes with the times."""
    params = env.default_params()
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    mesh = device_mesh(batch, devices)
    if mesh is not None:
        from jax.sharding import NamedSharding, PartitionSpec as P

        states = jax.device_put(states, NamedSharding(mesh, P("d")))
        params = jax.device_put(params, NamedSharding(mesh, P()))
    fn = rollout_fn(env, steps, mesh)
    t0 = time.perf_counter()
    states, acc, eps = fn(jax.random.PRNGKey(seed + 1), states, params)  # compile + warm-up
    jax.block_until_ready(acc)
    compile_s = time.perf_counter() - t0
    box = [states]

    def call(r):
        t0 = time.perf_counter()
        states, acc, eps = fn(jax.random.PRNGKey(seed + 2 + r), box[0], params)
        jax.block_until_ready((states, acc))
        box[0] = states
        return time.perf_counter() - t0, int(eps)

    return call, {"batch": batch, "devices": 1 if mesh is None else mesh.size, "scan_steps": steps,
                  "compile_and_first_call_s": compile_s}


def timed_row(row: dict, times, episodes) -> dict:
    """A :func:`prepare_jax` row with its calls' times: steps/s (median, best)."""
    n = row["batch"] * row["scan_steps"]
    return dict(row, steps_per_s_median=n / statistics.median(times), steps_per_s_best=n / min(times),
                seconds_median=statistics.median(times), episodes_ended_per_call=sum(episodes) / len(times))


def time_prepared(call, row: dict, repeats: int) -> dict:
    """``repeats`` calls of a :func:`prepare_jax` scan, timed: its row with steps/s."""
    times, episodes = zip(*(call(r) for r in range(repeats)))
    return timed_row(row, times, episodes)


def time_jax(env, batch, steps, repeats, seed=0, devices=1):
    """The jax scan's steps/s at ``batch`` envs: the median and best of ``repeats`` calls."""
    return time_prepared(*prepare_jax(env, batch, steps, seed, devices), repeats)


def time_alternated(calls: dict, rounds: int) -> dict:
    """Prepared scans called in turn, one call each per round (A B C, A B C, …), so that a host
    whose speed drifts over minutes slows each alike: ``{name: (times, episodes)}``."""
    out = {k: ([], []) for k in calls}
    for r in range(rounds):
        for k, call in calls.items():
            t, e = call(r)
            out[k][0].append(t)
            out[k][1].append(e)
    return out


def round_shares(on_times, off_times) -> list[float]:
    """The map's share of the step in each round of alternated calls, ``1 − t(off) / t(on)``
    (each round's two calls ran back to back); the benchmark reports their median."""
    return [1.0 - off / on for on, off in zip(on_times, off_times)]


def limits(env, batch: int, steps: int, devices: int, sps: float, quick: bool) -> dict:
    """The env's cost against this machine's limits at ``batch`` envs (issue 25): FLOPs and bytes
    per env step of the compiled scan (XLA's cost analysis, loop bodies × trip counts:
    ``benchmarks/xla_cost.py``; under ``shard_map`` one device's program, × devices), per pixel,
    and the fractions of the measured element-wise and matmul FLOP rates and of the stream
    bandwidth that ``sps`` steps/s reach (the element-wise rate, ``bench_machine``'s chain in
    cache, is the ceiling of code like the step's; the matmul rate one it cannot reach).  XLA's
    "bytes accessed" counts every post-fusion op's operands and result and ignores caches: an
    upper bound on the traffic, whose fraction may exceed 1 when the working set stays in cache.
    The frame's pass composes only the objects that can show (``gtajax.render.culling``), which
    XLA's count cannot see: the FLOPs are the culled step's with no object composed plus the
    objects' share of the per-frame pass's (every frame with all seven, less with none), at the
    mean the culled pass composes per frame's worth of tiles (``objects_composed_per_frame``);
    ``flops_per_step_all_objects`` is the per-frame pass's own count.  The bytes are those of the step traced
    with the per-frame pass (``culling.per_frame``): XLA counts a gather's whole operand, and the
    culled pass gathers from the frame cache once per chunk."""
    from benchmarks.bench_machine import measure
    from benchmarks.xla_cost import program_cost

    params = env.default_params()
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), batch), params)
    mesh = device_mesh(batch, devices)
    if mesh is not None:  # laid out as time_jax lays them out: the program is the same
        from jax.sharding import NamedSharding, PartitionSpec as P

        states = jax.device_put(states, NamedSharding(mesh, P("d")))
        params = jax.device_put(params, NamedSharding(mesh, P()))
    fn = rollout_fn(env, steps, mesh)
    key = jax.random.PRNGKey(1)
    compiled = lambda: program_cost(rollout_fn(env, steps, mesh).lower(key, states, params).compile())  # noqa: E731
    with culling.only_sizes((0,)):  # the culled step with no object composed: no chunk loop
        bare = compiled()
    with culling.per_frame():  # every frame's own pass, all seven objects, whose gathers XLA counts once
        whole = compiled()
        with culling.only_sizes((0,)):  # and none
            whole_bare = compiled()
    nd = 1 if mesh is None else mesh.size
    n = batch * steps
    pixels = env.config.resolution ** 2
    # XLA counts the culled pass's loop once (it starts where the chunks with objects do, a
    # count known at run time) and its switch at the largest branch, so the objects' FLOPs are
    # the per-frame pass's (every frame all seven, minus none) at the share of them the culled
    # pass composes on frames after `steps` random steps, on top of the culled step without
    # objects.  Its bytes count the frame cache (every gather's whole operand) once per chunk:
    # the bytes are the per-frame pass's, the frame cache counted once per step as before culling
    composed = composed_objects(env, fn(key, states, params)[0], params, nd)
    share = composed / objects.NUM_CATEGORIES
    flops = (bare["flops"] + share * (whole["flops"] - whole_bare["flops"])) * nd / n
    nbytes = whole["bytes accessed"] * nd / n
    m = measure(n=512, mem_mb=32, repeats=2, devices=jax.devices()) if quick else \
        measure(n=2048, mem_mb=512, repeats=5, devices=jax.devices())
    gflops, gbs = flops * sps / 1e9, nbytes * sps / 1e9
    return {"batch": batch, "devices": nd, "steps_per_s": sps, "flops_per_step": flops, "bytes_per_step": nbytes,
            "objects_composed_per_frame": composed, "flops_per_step_all_objects": whole["flops"] * nd / n,
            "flops_per_pixel": flops / pixels, "bytes_per_pixel": nbytes / pixels,
            "loop_aware": whole["loop_aware"], "matmul_gflops": m["matmul_gflops"],
            "elementwise_gflops": m["elementwise_gflops"], "memory_gb_per_s": m["memory_gb_per_s"],
            "gflops_achieved": gflops, "flop_fraction": gflops / m["matmul_gflops"],
            "elementwise_fraction": gflops / m["elementwise_gflops"], "gb_per_s_achieved": gbs,
            "bytes_fraction": gbs / m["memory_gb_per_s"]}


def composed_objects(env, states, params, devices: int) -> float:
    """The mean number of objects the env's culled frame pass composes per frame for ``states``:
    per tile of ``culling.tile_rows`` rows (``gtajax.render.culling.composed``; each device
    schedules its own share of the batch), averaged over the tiles, so one object over a whole
    frame counts 1."""
    from gtajax.render.frame import ray_tables, showable_tiles

    b, tables = params.bank, ray_tables(env.config.resolution)
    rows = culling.tile_rows(env.config.resolution)
    tiles = env.config.resolution // rows

    def count(st):
        show = showable_tiles(tables, rows, b.cams[st.cell], st.yaw, st.pitch, b.slots[st.kitchen], st.placement,
                              st.target)[3]
        return show.sum(-1)  # [T]

    counts = jax.jit(jax.vmap(count))(jax.device_get(states))
    per_device = jnp.split(counts, devices)
    return float(np.mean([np.asarray(culling.composed(c.reshape(-1), objects.NUM_CATEGORIES, tiles))
                          for c in per_device]))


class _MapOff:
    """Context manager: the Φ update is the identity (and, with ``lam``, λ is 0)."""

    def __init__(self, lam: bool):
        self.lam = lam

    def __enter__(self):
        from gtajax import uncertainty as unc

        self.unc = unc
        self.saved = (unc.update, unc.uncertainty)
        unc.update = lambda phi, *a, **k: phi
        if self.lam:
            unc.uncertainty = lambda phi, mask: jnp.zeros(phi.shape[:-1], jnp.float32)
        return self

    def __exit__(self, *exc):
        self.unc.update, self.unc.uncertainty = self.saved


def time_gym(cfg, batch, repeats, seed=0):
    try:
        from gtajax.interop.gym import ObjectNavVectorEnv
    except ImportError as e:
        return {"batch": batch, "skipped": f"gtajax.interop.gym.ObjectNavVectorEnv unavailable ({e})"}
    venv = ObjectNavVectorEnv(num_envs=batch, split=cfg["split"], feedback="segmentation", teacher=1.0,
                              resolution=cfg["resolution"], kitchens=tuple(cfg["kitchens"]))
    rng = np.random.default_rng(seed)
    steps = max(2, cfg["gym_steps_total"] // batch)
    t0 = time.perf_counter()
    venv.reset(seed=seed)
    venv.step(rng.integers(0, venv.single_action_space.n, batch))  # compile + warm-up
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        acts = rng.integers(0, venv.single_action_space.n, (steps, batch))
        t0 = time.perf_counter()
        for a in acts:
            obs, reward, term, trunc, info = venv.step(a)
        times.append(time.perf_counter() - t0)
    n = batch * steps
    return {
        "batch": batch,
        "steps_per_call": steps,
        "steps_per_s_median": n / statistics.median(times),
        "steps_per_s_best": n / min(times),
        "compile_and_first_call_s": compile_s,
    }


def _reference_env_module():
    """The tests' NumPy oracle (tests/reference_env.py), loaded from its file: the benchmark times
    it, and tests/ stays off sys.path."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gtajax_reference_env", REPO / "tests" / "reference_env.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def time_reference(env, cfg, seed=0):
    ref_mod = _reference_env_module()
    ReferenceEnv, run_loop = ref_mod.ReferenceEnv, ref_mod.run_loop

    params = env.default_params()
    ref = ReferenceEnv(env.scenes, env.config, np.asarray(params.categories),
                       cache=(params.bank.cache_rgbc, params.bank.cache_depth), seed=seed)
    n_envs = cfg["reference_envs"]
    run_loop(ref, n_envs, 2, seed)  # compile the renderer
    steps, elapsed, rounds = 0, 0.0, 0
    while elapsed < cfg["reference_seconds"] or rounds < 2:
        t0 = time.perf_counter()
        steps += run_loop(ref, n_envs, 10, seed + rounds)
        elapsed += time.perf_counter() - t0
        rounds += 1
    return {"envs": n_envs, "steps": steps, "seconds": elapsed, "steps_per_s": steps / elapsed}


def _row(label, r):
    if "skipped" in r:
        return f"{label:<28s} {r['batch']:>6d}   skipped: {r['skipped']}"
    return (f"{label:<28s} {r['batch']:>6d} {r['steps_per_s_median']:>14,.0f} {r['steps_per_s_best']:>14,.0f}"
            f" {r.get('compile_and_first_call_s', 0):>9.1f}")


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "tiny smoke run")
    out: str = option(str(DEFAULT_OUT), "JSON output path")
    repeats: int = option(0, "timed calls per measurement (0 = the run's own: 3, quick 2)")
    devices: int = option(0, "XLA host devices the jax scan is split over (0 = one per core; set at start-up)")


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(args: Options) -> int:
    cfg = dict(QUICK if args.quick else FULL)
    if args.repeats:
        cfg["repeats"] = args.repeats
    t_start = time.perf_counter()
    result = {
        "benchmark": "env",
        "quick": bool(args.quick),
        "split": cfg["split"],
        "kitchens": list(cfg["kitchens"]),
        "resolution": cfg["resolution"],
        "feedback": "segmentation",
        "teacher": 1.0,
        "uncertainty_map": True,
        "auto_reset": True,
        "actions": "uniform random over the 7 actions",
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_start": list(os.getloadavg()),
    }
    print(f"gtajax env benchmark ({'quick' if args.quick else 'full'}): {cfg['resolution']} px, "
          f"segmentation feedback, Φ on, auto-reset; backend {jax.default_backend()}, "
          f"GLIBC_TUNABLES={result['glibc_tunables'] or '(unset)'}", flush=True)

    t0 = time.perf_counter()
    env = make_env(cfg["split"], cfg["kitchens"], cfg["resolution"])
    result["bank_build_s"] = time.perf_counter() - t0
    result["num_kitchens"] = len(env.scenes)
    result["obs_bytes_per_step"] = obs_bytes_per_step(env)
    result["bank_cache_mb"] = float(sum(s.cache_bytes for s in env.scenes) / 1e6)
    print(f"bank: {len(env.scenes)} kitchens, {result['bank_cache_mb']:.0f} MB cache, "
          f"{result['bank_build_s']:.1f} s", flush=True)

    jax_rows = _jax_rows(env, cfg, result)
    _reference_and_limits(env, cfg, result, jax_rows, args.quick)
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result["load_average_end"] = list(os.getloadavg())
    result["total_seconds"] = time.perf_counter() - t_start
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(str(out), json.dumps(result, indent=2))
    print(f"wrote {out} ({result['total_seconds']:.0f} s)")
    return 0


def _jax_rows(env, cfg, result: dict) -> list[dict]:
    """The jax scan at every batch (and on one device, with the map off, at high resolution):
    ``result``'s ``jax``, ``jax_1dev``, ``map_off`` and ``hires``; returns the ``jax`` rows."""
    header = f"{'path':<28s} {'envs':>6s} {'steps/s (med)':>14s} {'steps/s (best)':>14s} {'compile s':>9s}"
    print(header)
    nd = len(jax.devices())  # one per core unless devices= says otherwise (see __main__)
    jax_rows, on_calls = [], {}
    for b in cfg["batches"]:
        call, row = prepare_jax(env, b, _scan_len(cfg, b), devices=nd)
        r = time_prepared(call, row, cfg["repeats"])
        if b in cfg["map_off_batches"]:  # compiled once: the map-share rounds below call it again
            on_calls[b] = (call, row)
        jax_rows.append(r)
        print(_row(f"jax scan (Φ on), {r['devices']} dev", r), flush=True)
    result["jax"] = jax_rows
    result["jax_1dev"] = []  # the scaling: the same scan on one device
    if nd > 1:
        for b in cfg["map_off_batches"]:
            r = time_jax(env, b, _scan_len(cfg, b), cfg["repeats"], devices=1)
            result["jax_1dev"].append(r)
            print(_row("jax scan (Φ on), 1 dev", r), flush=True)

    # The map's share: the scans with and without it compiled first, then called in turn for
    # map_off_rounds rounds. Timed minutes apart, as the rows above are, on a host whose speed
    # drifts, the share read -29 % in one run and +25 % in another (issue 25's notes, 2026-12-25).
    off_rows = []
    for b in cfg["map_off_batches"]:
        steps = _scan_len(cfg, b)
        prepared = {"on": on_calls[b]}
        for variant in cfg["map_off_variants"]:
            with _MapOff(variant == "map_off"):  # traced and compiled inside: the patch is baked in
                prepared[variant] = prepare_jax(env, b, steps, devices=nd)
        times = time_alternated({k: call for k, (call, _) in prepared.items()}, cfg["map_off_rounds"])
        on = timed_row(prepared["on"][1], *times["on"])
        for variant in cfg["map_off_variants"]:
            r = timed_row(prepared[variant][1], *times[variant])
            r["variant"] = variant
            r["rounds"] = cfg["map_off_rounds"]
            r["on_steps_per_s_median"] = on["steps_per_s_median"]
            r["map_share_rounds"] = round_shares(times["on"][0], times[variant][0])
            r["map_share_of_step"] = statistics.median(r["map_share_rounds"])
            off_rows.append(r)
            print(_row(f"jax scan ({variant})", r) + f"   map share {100 * r['map_share_of_step']:+.1f} % "
                  f"(median of {r['rounds']} alternated rounds; Φ on {on['steps_per_s_median']:,.0f}/s)", flush=True)
    result["map_off"] = off_rows

    result["hires"] = []
    for res_hi, b_hi in cfg["hires"]:
        t0 = time.perf_counter()
        env_hi = make_env(cfg["split"], cfg["hires_kitchens"], res_hi)
        hb = time.perf_counter() - t0
        r = time_jax(env_hi, b_hi, _scan_len(cfg, b_hi), cfg["repeats"], devices=nd)
        r.update(resolution=res_hi, bank_build_s=hb, kitchens=list(cfg["hires_kitchens"]))
        result["hires"].append(r)
        print(_row(f"jax scan (Φ on) {res_hi} px", r), flush=True)
        del env_hi
    return jax_rows


def _reference_and_limits(env, cfg, result: dict, jax_rows: list[dict], quick: bool) -> None:
    """The gym adapter, the NumPy reference, the speed-up over it and the limits, into ``result``."""
    nd = len(jax.devices())
    gym_rows = []
    for b in cfg["gym_batches"]:
        r = time_gym(cfg, b, cfg["repeats"])
        gym_rows.append(r)
        print(_row("gym ObjectNavVectorEnv", r), flush=True)
        if "skipped" in r:
            break
    result["gym"] = gym_rows

    ref = time_reference(env, cfg)
    result["reference"] = ref
    print(f"{'numpy reference (1 by 1)':<28s} {ref['envs']:>6d} {ref['steps_per_s']:>14,.0f}", flush=True)
    best = max(jax_rows, key=lambda r: r["steps_per_s_median"])
    result["speedup_vs_reference"] = {
        "best_jax_batch": best["batch"],
        "best_jax_steps_per_s": best["steps_per_s_median"],
        "reference_steps_per_s": ref["steps_per_s"],
        "ratio": best["steps_per_s_median"] / ref["steps_per_s"],
        "per_batch": {str(r["batch"]): r["steps_per_s_median"] / ref["steps_per_s"] for r in jax_rows},
    }
    gym_ok = [r for r in gym_rows if "skipped" not in r]
    if gym_ok:
        g = max(gym_ok, key=lambda r: r["steps_per_s_median"])
        result["speedup_vs_reference"]["best_gym_ratio"] = g["steps_per_s_median"] / ref["steps_per_s"]
    print(f"speed-up over the NumPy reference: {result['speedup_vs_reference']['ratio']:,.0f}× "
          f"(jax scan, {best['batch']} envs)")
    big = max(jax_rows, key=lambda r: r["batch"]) if cfg["limits_batch"] is None else \
        next(r for r in jax_rows if r["batch"] == cfg["limits_batch"])
    lim = result["limits"] = limits(env, big["batch"], big["scan_steps"], nd, big["steps_per_s_median"], quick)
    print(f"the limit at {lim['batch']} envs ({lim['objects_composed_per_frame']:.2f} objects composed per frame; "
          f"all seven: {lim['flops_per_step_all_objects'] / 1e3:,.0f} kFLOP): "
          f"{lim['flops_per_step'] / 1e3:,.0f} kFLOP and {lim['bytes_per_step'] / 1e3:,.0f} kB "
          f"(XLA's bytes accessed) per step = {lim['flops_per_pixel']:,.0f} FLOP / {lim['bytes_per_pixel']:,.0f} B per "
          f"pixel; at {lim['steps_per_s']:,.0f} steps/s {lim['gflops_achieved']:.1f} GFLOP/s = "
          f"{100 * lim['elementwise_fraction']:.0f} % of the element-wise rate ({lim['elementwise_gflops']:.0f}), "
          f"{100 * lim['flop_fraction']:.1f} % of the matmul peak ({lim['matmul_gflops']:.0f}), "
          f"{lim['gb_per_s_achieved']:.1f} GB/s = {100 * lim['bytes_fraction']:.0f} % of the stream bandwidth "
          f"({lim['memory_gb_per_s']:.1f})", flush=True)


if __name__ == "__main__":
    if str(REPO) not in sys.path:  # run as a script: `benchmarks.*` must import
        sys.path.insert(0, str(REPO))
    from benchmarks.common import devices_arg
    from gtajax.cli import reexec_with_hugepages

    # as `python -m gtajax.train` runs: huge-page malloc and one XLA host device per core (devices=N)
    reexec_with_hugepages(devices_arg(sys.argv[1:]))
    sys.exit(main())
