"""End-to-end training throughput of gtajax.learn.trainer (env steps/s of whole PPO updates).

For each (resolution, num_envs) it builds the trainer, compiles the fused update (timed apart),
then times ``updates`` updates and splits one update's time into

- env      : a rollout of random actions (the env alone, same batch, same devices);
- forward  : rollout with the policy minus the env-only rollout (policy forward + sampling);
- learn    : GAE + the epochs of minibatch forward+backward+Adam (``Trainer.learn``).

and projects the wall time of ``total_steps`` (default 10M) env steps. Peak memory is the
process's max RSS (``resource.getrusage``). JSON -> benchmarks/results/train.json.

The limit (issue 8, part 4): the FLOPs and bytes of the compiled programs (XLA's cost analysis,
with loop bodies × trip counts: see ``benchmarks/xla_cost.py``) per env step —
``flops_per_step`` / ``bytes_per_step`` = {rollout, learn, env, policy_forward, total} and
``obs_bytes_per_step`` (the stored observation) — and, measured at the end of the same process
on the same devices, this machine's ``ceiling``: matmul GFLOP/s, stream GB/s, and the fractions
of them the training reaches (FLOPs per step × steps/s ÷ matmul peak; bytes likewise).  XLA's
"bytes accessed" ignores caches (operands + result of every post-fusion op), so the bytes
fraction is of an upper bound on the traffic and may exceed 1 when the working set fits in cache.

    python benchmarks/bench_train.py                    # the default grid, 2 host devices
    python benchmarks/bench_train.py quick=true         # one tiny config (smoke test)
    python benchmarks/bench_train.py envs=1024,2048 resolutions=32 curriculum=semi25

The process re-execs itself with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` and
``--xla_force_host_platform_device_count=<devices>`` (as ``python -m gtajax.train`` does).
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: `benchmarks.*` must import
    sys.path.insert(0, str(ROOT))
from gtajax.cli import UserError, option, run_cli  # noqa: E402

DEFAULT_OUT = ROOT / "benchmarks" / "results" / "train.json"


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "one tiny config (16 px, 16 envs)")
    curriculum: str = option("semi25", "the training's curriculum")
    envs: list[int] = option([512, 1024, 2048], "num_envs of the configs")
    resolutions: list[int] = option([32], "resolutions of the configs")
    num_steps: int = option(0, "rollout steps per update (0 = TrainConfig's default)")
    minibatch: int = option(0, "samples per minibatch (0 = use num_minibatches)")
    num_minibatches: int = option(0, "minibatches per epoch (0 = TrainConfig's default)")
    updates: int = option(3, "timed updates per config")
    devices: int = option(0, "host devices (0 = one per core)")
    kitchens: list[str] = option([], "override the split's kitchens")
    total_steps: int = option(10_000_000, "for the projection")
    set: str = option("", "extra train config key=value, comma separated (set=lr=1e-3,backbone=[128,128])")
    out: str = option(str(DEFAULT_OUT), "JSON output path")


def train_overrides(text: str) -> list[str]:
    """``set=``'s ``key=value`` items: split at the commas that start a new ``key=`` (a list value,
    ``backbone=[128,128]``, keeps its own commas)."""
    items: list[str] = []
    for piece in text.split(","):
        if "=" in piece.split("[", 1)[0] or not items:
            items.append(piece)
        else:
            items[-1] += "," + piece
    return [x for x in items if x.strip()]


def config_args(args, resolution, num_envs) -> list[str]:
    """The ``python -m gtajax.train`` keys of one benchmarked config: TrainConfig's defaults
    (``num_steps``, ``num_minibatches`` when 0) at this resolution and env count, then ``set=``."""
    from gtajax.learn.trainer import TrainConfig

    num_steps = args.num_steps or TrainConfig().num_steps
    M = (max(1, (num_envs * num_steps) // args.minibatch) if args.minibatch
         else args.num_minibatches or TrainConfig().num_minibatches)
    dl = [f"curriculum={args.curriculum}", f"num_envs={num_envs}", f"num_steps={num_steps}",
          f"num_minibatches={M}", f"resolution={resolution}", f"total_steps={args.total_steps}", "out=/dev/null"]
    if args.kitchens:
        dl.append("kitchens=[" + ",".join(args.kitchens) + "]")
    return dl + train_overrides(args.set)


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(f, updates, *a):
    """Median seconds of ``f(*a)`` over ``max(2, updates - 1)`` calls after one warm-up call."""
    import jax

    jax.block_until_ready(f(*a))
    ts = []
    for _ in range(max(2, updates - 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t0)
    return float(sorted(ts)[len(ts) // 2])


def _time_updates(tr, state, updates):
    """The fused update compiled (timed) and run ``updates`` times after a warm-up: (compiled
    update, state, last metrics, compile s, median update s, CPU s per update)."""
    import jax

    t0 = time.perf_counter()
    upd = tr.update.lower(state, tr.env_params).compile()
    compile_s = time.perf_counter() - t0
    state, m = upd(state, tr.env_params)  # warm-up (page faults of fresh buffers)
    jax.block_until_ready(state)
    times = []
    cpu0 = os.times()
    for _ in range(updates):
        t0 = time.perf_counter()
        state, m = upd(state, tr.env_params)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    cpu1 = os.times()
    cpu_per_update = ((cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)) / updates
    return upd, state, m, compile_s, float(sorted(times)[len(times) // 2]), cpu_per_update


def _env_only(tr, cfg):
    """jit(shard_map(scan of the vmapped env step with random actions)) over the trainer's mesh:
    the rollout's env alone, same batch, same devices."""
    import jax
    from jax.sharding import PartitionSpec as P

    from gtajax.learn import trainer as T

    env, B, Tn, A = tr.env, cfg.num_envs, cfg.num_steps, tr.env.num_actions
    Bl = B // tr.num_devices

    def env_only_local(env_state, eparams, key):
        d = jax.lax.axis_index(T.AXIS)

        def step(es, k):
            k1, k2 = jax.random.split(k)
            a = jax.lax.dynamic_slice_in_dim(jax.random.randint(k1, (B,), 0, A), d * Bl, Bl)
            ks = jax.lax.dynamic_slice_in_dim(jax.random.split(k2, B), d * Bl, Bl)
            o, es, r, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(ks, es, a, eparams)
            return es, (o["pixels"][:, 0, 0], done)

        es, out = jax.lax.scan(step, env_state, jax.random.split(key, Tn))
        return es, out

    return jax.jit(jax.shard_map(env_only_local, mesh=tr.mesh, in_specs=(P(T.AXIS), P(), P()),
                                 out_specs=(P(T.AXIS), P(None, T.AXIS)), check_vma=False))


def _split_times(tr, cfg, state, updates):
    """One update's parts, each compiled and timed alone: (programs {rollout, learn, env},
    seconds {rollout, learn, env}, observation bytes per env step)."""
    import jax

    roll = tr.rollout.lower(state, tr.env_params).compile()
    st2, traj, _ = roll(state, tr.env_params)
    jax.block_until_ready(traj)
    learn = tr.learn.lower(st2, traj, tr.env_params).compile()
    t_roll = _timed(roll, updates, state, tr.env_params)
    t_learn = _timed(learn, updates, st2, traj, tr.env_params)
    obs_bytes = sum(x.nbytes for x in jax.tree.leaves(traj["obs"])) / tr.steps_per_update  # the whole batch
    del traj, st2
    env_key = jax.random.PRNGKey(1)
    env_c = _env_only(tr, cfg).lower(state.env_state, tr.env_params, env_key).compile()
    t_env = _timed(env_c, updates, state.env_state, tr.env_params, env_key)
    return {"rollout": roll, "learn": learn, "env": env_c}, {"rollout": t_roll, "learn": t_learn, "env": t_env}, obs_bytes


COST_PARTS = ("rollout", "learn", "env", "policy_forward", "total")


def _costs(tr, state, progs):
    """The limit: FLOPs and bytes per env step of each compiled program (``progs``, plus the
    policy's own step), and the cost analysis's bookkeeping.  The env step's FLOPs and bytes are
    the per-frame pass's, every frame composing all seven objects (an upper bound on the culled
    pass's, whose loop XLA counts once; below).

    Under shard_map the compiled module is the per-device SPMD program, so XLA's cost analysis
    counts ONE device's share (checked: quick config, 16 envs, rollout 7.1e7 FLOPs at 1 device,
    3.6e7 at 2; learn 4.7e8 vs 2.5e8 — a bit over half, since the replicated work, Adam and the
    gradient clipping, runs on every device). × devices = what the whole machine executes for the
    whole batch (replicated work counted once per device, as it is executed)."""
    import jax

    from benchmarks.xla_cost import program_cost
    from gtajax.learn import agent

    nd, steps, B = tr.num_devices, tr.steps_per_update, tr.cfg.num_envs
    t0 = time.perf_counter()
    costs = {k: program_cost(f) for k, f in progs.items()}
    per_step = {k: {"flops": c["flops"] * nd / steps, "bytes": c["bytes accessed"] * nd / steps}
                for k, c in costs.items()}
    # the env's frame pass is culled (gtajax.render.culling): its chunk loop starts at a count
    # known at run time, so it is counted once, and XLA's bytes count its gathers' whole operand,
    # the frame cache, once per chunk.  The env step's FLOPs and bytes are taken from the same
    # step traced with the per-frame pass, in every program that steps the env
    from gtajax.render import culling

    with culling.per_frame():
        env_pf = program_cost(_env_only(tr, tr.cfg).lower(state.env_state, tr.env_params, jax.random.PRNGKey(1))
                              .compile())
    with_env = ("rollout", "env", "total")
    for m, key in (("flops", "flops"), ("bytes", "bytes accessed")):
        excess = per_step["env"][m] - env_pf[key] * nd / steps
        for k in with_env:
            per_step[k][m] -= excess
    culled_loops = costs["env"]["unknown_trip_counts"] - env_pf["unknown_trip_counts"]  # one per env step traced
    pcfg = tr.policy_cfg  # the policy alone: the agent's step (learn/agent.act, greedy), whole batch, one device

    def policy_step(params, cobs, hidden, reset, embeddings):
        return agent.act(params, pcfg, cobs, embeddings, hidden, reset)

    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype),
                            (state.params, state.obs, state.hidden, state.reset, tr.env_params.embeddings))
    costs["policy_forward"] = program_cost(jax.jit(policy_step).lower(*abstract).compile())
    per_step["policy_forward"] = {"flops": costs["policy_forward"]["flops"] / B,
                                  "bytes": costs["policy_forward"]["bytes accessed"] / B}
    return {
        "flops_per_step": {k: per_step[k]["flops"] for k in COST_PARTS},
        "bytes_per_step": {k: per_step[k]["bytes"] for k in COST_PARTS},
        "cost_analysis": {
            "seconds": time.perf_counter() - t0,
            "scope": f"per-device SPMD program x {nd} devices" if nd > 1 else "one device",
            "loop_aware": all(c["loop_aware"] for c in costs.values()),
            "loops": {k: c["loops"] for k, c in costs.items()},
            # loops counted once and not corrected for: the culled pass's, replaced by the per-frame
            # pass's cost above, are not among them
            "unknown_trip_counts": sum(c["unknown_trip_counts"] for c in costs.values()) - len(with_env) * culled_loops,
            "culled_loops_replaced": len(with_env) * culled_loops,
            # XLA's raw figures (loop bodies once), per program call, per device
            "xla_raw_flops": {k: c["xla_flops"] for k, c in costs.items()},
            "errors": {k: c["loop_aware_error"] for k, c in costs.items() if "loop_aware_error" in c},
        },
    }


def bench_one(args, resolution, num_envs):
    """One config: build, compile, time the update and its parts, and the cost analysis."""
    import jax

    from gtajax.learn import trainer as T
    from gtajax.learn.policy import num_params
    from gtajax.train import parse_config

    cfg = parse_config(config_args(args, resolution, num_envs))
    t0 = time.perf_counter()
    tr = T.make_train(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    build_s = time.perf_counter() - t0
    upd, state, m, compile_s, t_update, cpu_per_update = _time_updates(tr, state, args.updates)
    progs, secs, obs_bytes = _split_times(tr, cfg, state, args.updates)
    cost = _costs(tr, state, {**progs, "total": upd})
    steps = tr.steps_per_update
    n_updates = args.total_steps // steps
    return {
        "curriculum": cfg.curriculum, "resolution": resolution, "num_envs": num_envs,
        "num_steps": cfg.num_steps, "num_minibatches": cfg.num_minibatches,
        "minibatch_samples": steps // cfg.num_minibatches, "update_epochs": cfg.update_epochs,
        "devices": tr.num_devices, "kitchens": len(tr.env.scenes), "num_params": num_params(state.params),
        "policy": {"perception_merge": cfg.perception_merge, "encoder_dense": cfg.encoder_dense, "gru": cfg.gru_size,
                   "backbone": list(cfg.backbone)},
        "build_s": build_s, "compile_s": compile_s, "update_s": t_update, "steps_per_update": steps,
        "sps": steps / t_update, "rollout_s": secs["rollout"], "learn_s": secs["learn"], "env_s": secs["env"],
        "split": {"env": secs["env"] / t_update, "forward": max(secs["rollout"] - secs["env"], 0.0) / t_update,
                  "learn": secs["learn"] / t_update},
        "updates_in_total": n_updates,
        "projected_total_min": n_updates * t_update / 60.0,
        # the machine is shared: CPU seconds per update / cores = the wall time on an idle machine
        # if the work spread perfectly over the cores (an optimistic bound)
        "cpu_s_per_update": cpu_per_update,
        "projected_total_min_idle": n_updates * cpu_per_update / (os.cpu_count() or 1) / 60.0,
        "load_avg": os.getloadavg()[0],
        "peak_rss_mb": peak_rss_mb(),
        "flops_per_step": cost["flops_per_step"], "bytes_per_step": cost["bytes_per_step"],
        "obs_bytes_per_step": obs_bytes,
        "cost_analysis": cost["cost_analysis"],
        "sr_last": float(m["success"] / max(float(m["episodes"]), 1.0)),
    }


def ceiling(results, quick: bool) -> dict:
    """This machine's matmul and stream ceilings, measured now on all of this process's devices
    (``benchmarks.bench_machine.measure``, a few seconds; writes no machine.json), and each
    result's ``ceiling`` entry: the fraction of them the training reaches."""
    import jax

    from benchmarks.bench_machine import measure

    m = measure(n=512, mem_mb=32, repeats=2, devices=jax.devices()) if quick else \
        measure(n=2048, mem_mb=512, repeats=5, devices=jax.devices())
    for r in results:
        gflops = r["flops_per_step"]["total"] * r["sps"] / 1e9
        gbs = r["bytes_per_step"]["total"] * r["sps"] / 1e9
        r["ceiling"] = {"matmul_gflops": m["matmul_gflops"], "memory_gb_per_s": m["memory_gb_per_s"],
                        "matmul_n": m["matmul_n"], "memory_mb": m["memory_mb"], "devices": m["ceiling_devices"],
                        "train_gflops_achieved": gflops, "train_flop_fraction": gflops / m["matmul_gflops"],
                        "train_gb_per_s_achieved": gbs, "train_bytes_fraction": gbs / m["memory_gb_per_s"]}
    return m


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(args: Options) -> int:
    if not args.envs or not args.resolutions:
        raise UserError("envs= and resolutions= need at least one value each")
    if args.quick:
        args.envs, args.resolutions, args.num_steps, args.updates = [16], [16], 8, 2
        args.kitchens = args.kitchens or ["kitchen_06"]
        args.num_minibatches, args.minibatch = 2, 0
        args.total_steps = 10_000_000
    import jax

    from gtajax.learn.trainer import TrainConfig

    default_mb = TrainConfig().num_minibatches
    if args.minibatch:
        print(f"minibatches per epoch: {args.minibatch} samples each")
    else:
        print(f"minibatches per epoch: {args.num_minibatches or default_mb}"
              + ("" if args.num_minibatches else " (TrainConfig default)"))
    results = []
    print(f"{'res':>4} {'envs':>6} {'mb':>3} {'dev':>3} {'compile s':>9} {'update s':>9} {'steps/s':>9} "
          f"{'env%':>5} {'fwd%':>5} {'learn%':>6} {'10M min':>8} {'idle min':>8} {'load':>5} {'RSS MB':>7}")
    for res in args.resolutions:
        for n in args.envs:
            r = bench_one(args, res, n)
            results.append(r)
            s = r["split"]
            print(f"{res:>4} {n:>6} {r['num_minibatches']:>3} {r['devices']:>3} {r['compile_s']:>9.1f} "
                  f"{r['update_s']:>9.3f} {r['sps']:>9,.0f} {100 * s['env']:>5.0f} {100 * s['forward']:>5.0f} "
                  f"{100 * s['learn']:>6.0f} {r['projected_total_min']:>8.1f} {r['projected_total_min_idle']:>8.1f} "
                  f"{r['load_avg']:>5.1f} {r['peak_rss_mb']:>7.0f}", flush=True)
    m = ceiling(results, args.quick)
    print(f"\nthe limit: this machine ({m['ceiling_devices']} device(s)) does {m['matmul_gflops']:.1f} GFLOP/s "
          f"(matmul {m['matmul_n']}) and {m['memory_gb_per_s']:.1f} GB/s (stream {m['memory_mb']} MB); "
          "per env step (XLA cost analysis, loops x trip counts):")
    print(f"{'res':>4} {'envs':>6} {'dev':>3} {'kFLOP roll':>10} {'learn':>8} {'env':>7} {'policy':>7} {'total':>8} "
          f"{'kB total':>8} {'obs B':>6} {'GFLOP/s':>8} {'%peak':>6} {'GB/s':>6} {'%BW':>5}")
    for r in results:
        f, c = r["flops_per_step"], r["ceiling"]
        print(f"{r['resolution']:>4} {r['num_envs']:>6} {r['devices']:>3} {f['rollout'] / 1e3:>10.1f} "
              f"{f['learn'] / 1e3:>8.1f} {f['env'] / 1e3:>7.1f} {f['policy_forward'] / 1e3:>7.1f} "
              f"{f['total'] / 1e3:>8.1f} {r['bytes_per_step']['total'] / 1e3:>8.1f} {r['obs_bytes_per_step']:>6.0f} "
              f"{c['train_gflops_achieved']:>8.2f} {100 * c['train_flop_fraction']:>6.1f} "
              f"{c['train_gb_per_s_achieved']:>6.2f} {100 * c['train_bytes_fraction']:>5.1f}", flush=True)
    doc = {"benchmark": "train", "quick": args.quick, "jax": jax.__version__, "machine": platform.machine(),
           "cpus": os.cpu_count(), "devices": [str(d) for d in jax.devices()],
           "glibc_tunables": os.environ.get("GLIBC_TUNABLES"), "total_steps": args.total_steps,
           "num_minibatches_default": default_mb, "ceiling": m, "results": results}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    from benchmarks.common import devices_arg
    from gtajax.cli import reexec_with_hugepages

    reexec_with_hugepages(devices_arg(sys.argv[1:]))  # as python -m gtajax.train runs
    sys.exit(main())
