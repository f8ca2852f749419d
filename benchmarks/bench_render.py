"""Rendering throughput (frames/s): the cached path and the direct path, batched over poses.

cached : gather the static frame from ``scene.cache_*`` (``frame.static_cached``) and compose the
         7 objects of a random placement (``frame.compose_objects``), ``jax.vmap`` over a batch
         of random navigable poses, jitted, outputs rgbc (uint32) and depth (float32) per pixel.
direct : raycast the static voxels now (``frame.static_direct``) + compose the same objects.
ablations (cached, batch 4096): gather only; compose 1 object; 7 objects without the small-object
         anti-aliasing blend; 7 objects keeping only one of the two outputs (rgbc or depth).
one-off: ``build_scene`` seconds and cache MB per kitchen; process peak RSS.
env variants (separate processes): ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` and
         ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` with the batch split over the two
         devices by ``jax.shard_map`` (docs/performance_notes.md).

    python benchmarks/bench_render.py              # full run (several minutes on 2 cores)
    python benchmarks/bench_render.py devices=1    # the hot path on one XLA device only
    python benchmarks/bench_render.py quick=true   # smoke run, tiny sizes, no env variants

Timings: one warm-up call (compile) + one more, then ``repeats`` timed calls with
``block_until_ready``; the table shows the median (and the best, steadier on a shared machine).
Writes ``benchmarks/results/render.json`` (``out=`` to change) and prints a table.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.cli import option, parse_kv, run_cli
from gtajax.render import camera
from gtajax.render.frame import compose_objects, packed_view, ray_tables, static_cached, static_direct
from gtajax.render.objects import compose
from gtajax.scene import build_scene
from gtajax.world import objects
from gtajax.world.kitchen import load_kitchen
from gtajax.world.placement import Placement, object_boxes, object_colours

ROOT = Path(__file__).resolve().parent
DEFAULT_OUT = ROOT / "results" / "render.json"
TARGETS = {32: 200_000, 64: 60_000}  # cached, 7 objects, batch 4096 (frames/s)

FULL = dict(
    resolutions=(32, 64, 128),
    batches=(256, 1024, 4096, 8192),
    direct_batches={32: (64, 256, 1024), 64: (64, 256), 128: (16, 64)},
    ablation_res=(32, 64),
    ablation_batch=4096,
    ablation_variants=("gather", "1obj", "no_aa", "rgbc_only", "depth_only"),
    repeats=7,
)
QUICK = dict(  # exercises every code path at toy sizes; compile time dominates it
    resolutions=(8,),
    batches=(4, 16),
    direct_batches={8: (4,)},
    ablation_res=(8,),
    ablation_batch=16,
    ablation_variants=("gather", "no_aa"),
    repeats=2,
)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def timeit(fn, args, repeats: int) -> dict:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return {"median_s": float(np.median(ts)), "best_s": float(min(ts)), "first_call_s": compile_s}


def random_inputs(scene, batch: int, seed: int = 0):
    """Random navigable poses (pose index, camera) and random placements of the 7 objects."""
    rng = np.random.default_rng(seed)
    pose = rng.integers(scene.num_poses, size=batch).astype(np.int32)
    s = len(scene.slots)
    slot = np.argsort(rng.random((batch, s)), axis=1)[:, : objects.NUM_CATEGORIES].astype(np.int32)
    colour = (rng.random((batch, objects.NUM_CATEGORIES)) * objects.PALETTE_SIZES).astype(np.int32)
    return jnp.asarray(pose), Placement(jnp.asarray(slot), jnp.asarray(colour))


def _split_pose(pose):
    cell = pose // camera.POSES_PER_CELL
    yaw = (pose // camera.NUM_PITCHES) % camera.NUM_YAWS
    pitch = pose % camera.NUM_PITCHES
    return cell, yaw, pitch


def cached_frame_fn(resolution: int, variant: str = "full"):
    """One frame from the cache: (cache_rgbc, cache_depth, cams, slots, pose, placement) → outputs."""
    tables = ray_tables(resolution)

    def one(cache_rgbc, cache_depth, cams, slots, pose, placement):
        rgbc, depth = static_cached(cache_rgbc, cache_depth, pose, resolution)
        if variant == "gather":
            return rgbc, depth
        cell, yaw, pitch = _split_pose(pose)
        if variant == "full":
            rgbc, depth, _, _ = compose_objects(tables, rgbc, depth, cams[cell], yaw, pitch, slots, placement)
            return rgbc, depth
        if variant == "packed":  # the env's hot-path format: one fenced uint32 per pixel
            return packed_view(cache_rgbc, cache_depth, pose, cams[cell], yaw, pitch, slots, placement, 0, resolution)
        lo, hi = object_boxes(slots, placement)
        rgb = object_colours(placement)
        cls = jnp.asarray(objects.OBJECT_CLASS_IDS)
        n = 1 if variant == "1obj" else objects.NUM_CATEGORIES
        aa = variant not in ("no_aa",)
        rgbc, depth, _, _ = compose(tables, rgbc, depth, cams[cell], yaw, pitch, lo[:n], hi[:n], rgb[:n], cls[:n],
                                    antialias=aa)
        if variant == "rgbc_only":
            return rgbc
        if variant == "depth_only":
            return depth
        return rgbc, depth

    return one


def direct_frame_fn(resolution: int):
    tables = ray_tables(resolution)

    def one(static, cams, slots, pose, placement):
        cell, yaw, pitch = _split_pose(pose)
        rgbc, depth = static_direct(static, cams[cell], yaw, pitch, resolution)
        rgbc, depth, _, _ = compose_objects(tables, rgbc, depth, cams[cell], yaw, pitch, slots, placement)
        return rgbc, depth

    return one


def batched_cached(resolution: int, variant: str = "full", shard: bool = False):
    f = jax.vmap(cached_frame_fn(resolution, variant), in_axes=(None, None, None, None, 0, 0))
    if shard and len(jax.devices()) > 1:
        from jax.sharding import PartitionSpec as P

        mesh = jax.make_mesh((len(jax.devices()),), ("d",))
        f = jax.shard_map(f, mesh=mesh, in_specs=(P(), P(), P(), P(), P("d"), P("d")), out_specs=P("d"),
                          check_vma=False)
        return jax.jit(f), mesh
    return jax.jit(f), None


def cached_args(scene, pose, placement, mesh=None):
    args = (scene.cache_rgbc, scene.cache_depth, jnp.asarray(scene.cams), jnp.asarray(scene.slots), pose, placement)
    if mesh is None:
        return args
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    rep, bat = NamedSharding(mesh, P()), NamedSharding(mesh, P("d"))
    return tuple(jax.device_put(a, rep) for a in args[:4]) + (jax.device_put(pose, bat),
                                                                jax.tree.map(lambda x: jax.device_put(x, bat), placement))


def bench_cached(scene, res, batches, repeats, variant="full", shard=False) -> list[dict]:
    fn, mesh = batched_cached(res, variant, shard)
    rows = []
    for b in batches:
        pose, pl = random_inputs(scene, b, seed=b)
        t = timeit(fn, cached_args(scene, pose, pl, mesh), repeats)
        rows.append({"path": "cached", "variant": variant, "resolution": res, "batch": b, "devices": 1 if mesh is None
                     else len(jax.devices()), "fps_median": b / t["median_s"], "fps_best": b / t["best_s"], **t})
    return rows


def bench_direct(scene, res, batches, repeats) -> list[dict]:
    fn = jax.jit(jax.vmap(direct_frame_fn(res), in_axes=(None, None, None, 0, 0)))
    rows = []
    for b in batches:
        pose, pl = random_inputs(scene, b, seed=b)
        t = timeit(fn, (scene.static, jnp.asarray(scene.cams), jnp.asarray(scene.slots), pose, pl), max(2, repeats // 2))
        rows.append({"path": "direct", "variant": "full", "resolution": res, "batch": b, "devices": 1,
                     "fps_median": b / t["median_s"], "fps_best": b / t["best_s"], **t})
    return rows


def hlo_cost(scene, res, batch) -> dict:
    """XLA's own cost estimate of the compiled cached path, per frame."""
    fn, _ = batched_cached(res)
    pose, pl = random_inputs(scene, batch)
    try:
        ca = fn.lower(*cached_args(scene, pose, pl)).compile().cost_analysis()
        if isinstance(ca, list):
            ca = ca[0]
        return {k.replace(" ", "_") + "_per_frame": float(ca[k]) / batch for k in ("flops", "bytes accessed") if k in ca}
    except Exception as e:  # noqa: BLE001 - cost analysis is best effort
        return {"error": str(e)}


def one_off(name, resolutions) -> list[dict]:
    rows = []
    k = load_kitchen(name)
    for res in resolutions:
        s = build_scene(k, res)
        rows.append({"kitchen": name, "resolution": res, "build_seconds": s.build_seconds,
                     "cache_mb": s.cache_bytes / 2**20, "poses": s.num_poses, "cells": len(s.cams),
                     "slots": len(s.slots), "peak_rss_mb_after": peak_rss_mb()})
        del s
    return rows


def env_variant_run(args) -> dict:
    """Child process of the env sweep: cached path at the ablation sizes, sharded if >1 device."""
    cfg = QUICK if args.quick else FULL
    k = load_kitchen(args.kitchen)
    rows = []
    for res in cfg["ablation_res"]:
        s = build_scene(k, res)
        rows += bench_cached(s, res, (cfg["ablation_batch"],), cfg["repeats"], shard=True)
        del s
    return {"rows": rows, "devices": len(jax.devices()), "peak_rss_mb": peak_rss_mb()}


ENV_VARIANTS = {
    "baseline": {},
    "hugetlb": {"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"},
    "2dev_shard_map": {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
    "hugetlb+2dev_shard_map": {"GLIBC_TUNABLES": "glibc.malloc.hugetlb=1",
                               "XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
}


VARIANT_CHILD = "--variant-child"  # internal: env_sweep's child processes, `--variant-child PATH key=value...`


def env_sweep(args) -> dict:
    out = {}
    for name, env in ENV_VARIANTS.items():
        e = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", "XLA_FLAGS")}
        e.update(env)
        with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
            path = f.name
        cmd = [sys.executable, __file__, VARIANT_CHILD, path, f"kitchen={args.kitchen}", f"quick={args.quick}"]
        r = subprocess.run(cmd, env=e, capture_output=True, text=True)
        if r.returncode != 0:
            out[name] = {"env": env, "error": r.stderr[-2000:]}
        else:
            out[name] = {"env": env, **json.loads(Path(path).read_text())}
        os.unlink(path)
        print(f"  env variant {name}: " + ", ".join(
            f"{row['resolution']}px {row['fps_median']:,.0f} fps ({row['devices']} dev)" for row in out[name].get("rows", [])),
            flush=True)
    return out


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "tiny sizes: a smoke test, not a measurement")
    kitchen: str = option("kitchen_01", "kitchen for the throughput runs")
    out: str = option(str(DEFAULT_OUT), "JSON output path")
    repeats: int = option(0, "timed calls per measurement (0 = the run's own: 7, quick 2)")
    no_env_sweep: bool = option(False, "skip the GLIBC_TUNABLES / 2-device processes")
    devices: int = option(0, "host devices for the main run (0 = one per core)")
    one_off_all: bool = option(False, "build every built-in kitchen at 32 px for the one-off table")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == [VARIANT_CHILD]:  # a child of env_sweep: its JSON to PATH, no table
        args = Options(**parse_kv(argv[2:], Options))
        Path(argv[1]).write_text(json.dumps(env_variant_run(args)))
        return 0
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(args: Options) -> int:
    cfg = dict(QUICK if args.quick else FULL)
    if args.repeats:
        cfg["repeats"] = args.repeats
    t_start = time.perf_counter()
    result = {
        "benchmark": "render", "quick": args.quick, "kitchen": args.kitchen,
        "jax": jax.__version__, "backend": jax.default_backend(), "devices": len(jax.devices()),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "processor": platform.processor()},
        "env": {k: os.environ.get(k) for k in ("XLA_FLAGS", "GLIBC_TUNABLES")},
        "objects": objects.NUM_CATEGORIES, "targets_fps_cached_batch4096": TARGETS,
    }
    # --- one-off cost per kitchen
    one = one_off(args.kitchen, cfg["resolutions"])
    if args.one_off_all and not args.quick:
        from gtajax.world.kitchen_file import builtin_kitchen_names

        for n in builtin_kitchen_names():
            if n != args.kitchen:
                one += one_off(n, (32,))
    result["one_off"] = one
    print(f"one-off ({args.kitchen}): " + ", ".join(
        f"{r['resolution']}px {r['build_seconds']:.1f}s {r['cache_mb']:.0f}MB" for r in one if r["kitchen"] == args.kitchen),
        flush=True)

    rows, ablations, costs = [], [], {}
    k = load_kitchen(args.kitchen)
    for res in cfg["resolutions"]:
        s = build_scene(k, res)
        # the hot path on all of the host's devices (one per core, as training and bench_env run),
        # and at the target's batch on one device too: the scaling
        r = bench_cached(s, res, cfg["batches"], cfg["repeats"], variant="packed", shard=True)
        if len(jax.devices()) > 1:
            r += bench_cached(s, res, (cfg["ablation_batch"],), cfg["repeats"], variant="packed")
        rows += r
        print(f"cached {res}px: " + ", ".join(f"B={x['batch']} {x['fps_median']:,.0f} ({x['devices']} dev)"
                                              for x in r), flush=True)
        r = bench_direct(s, res, cfg["direct_batches"][res], cfg["repeats"])
        rows += r
        print(f"direct {res}px: " + ", ".join(f"B={x['batch']} {x['fps_median']:,.0f}" for x in r), flush=True)
        if res in cfg["ablation_res"]:
            costs[res] = hlo_cost(s, res, cfg["ablation_batch"])
            for v in cfg["ablation_variants"]:
                ablations += bench_cached(s, res, (cfg["ablation_batch"],), cfg["repeats"], variant=v)
            print(f"ablations {res}px: " + ", ".join(
                f"{x['variant']} {x['fps_median']:,.0f}" for x in ablations if x["resolution"] == res), flush=True)
        del s
    result["throughput"] = rows
    result["ablations"] = ablations
    result["hlo_cost"] = {str(k_): v for k_, v in costs.items()}
    result["env_variants"] = {} if (args.quick or args.no_env_sweep) else env_sweep(args)
    result["peak_rss_mb"] = peak_rss_mb()
    result["wall_seconds"] = time.perf_counter() - t_start

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print_table(result)
    print(f"wrote {out}")
    return 0


def target_row(result: dict, res: int):
    """The hot-path row the target is read from: cached, packed, batch 4096, the most devices."""
    got = [r for r in result["throughput"] if r["path"] == "cached" and r["variant"] == "packed"
           and r["resolution"] == res and r["batch"] == 4096]
    return max(got, key=lambda r: r["devices"]) if got else None


def print_table(result: dict) -> None:
    print(f"\nrender throughput, {result['kitchen']}, {result['objects']} objects, jax {result['jax']} "
          f"({result['backend']}, {result['machine']['cpus']} CPUs)")
    print(f"{'path':8s} {'variant':11s} {'px':>4s} {'batch':>6s} {'dev':>3s} {'frames/s (median)':>18s} {'best':>11s}")
    for r in result["throughput"] + result["ablations"]:
        print(f"{r['path']:8s} {r['variant']:11s} {r['resolution']:4d} {r['batch']:6d} {r['devices']:3d} "
              f"{r['fps_median']:18,.0f} {r['fps_best']:11,.0f}")
    for res, tgt in TARGETS.items():
        got = target_row(result, res)
        if got:
            print(f"target {res}px cached B=4096 ({got['devices']} dev): {tgt:,} frames/s; measured "
                  f"{got['fps_median']:,.0f} ({'met' if got['fps_median'] >= tgt else 'NOT met'})")
    print(f"\n{'kitchen':12s} {'px':>4s} {'build s':>8s} {'cache MB':>9s} {'poses':>6s} {'slots':>6s}")
    for r in result["one_off"]:
        print(f"{r['kitchen']:12s} {r['resolution']:4d} {r['build_seconds']:8.2f} {r['cache_mb']:9.1f} {r['poses']:6d} "
              f"{r['slots']:6d}")
    for name, v in result.get("env_variants", {}).items():
        if "rows" in v:
            print(f"env {name:24s} " + ", ".join(f"{r['resolution']}px B={r['batch']} {r['fps_median']:,.0f} fps "
                                                  f"({r['devices']} dev)" for r in v["rows"]))
        else:
            print(f"env {name:24s} failed: {v.get('error', '')[-300:]}")
    print(f"peak RSS {result['peak_rss_mb']:.0f} MB, wall {result['wall_seconds']:.0f} s")


if __name__ == "__main__":
    if VARIANT_CHILD not in sys.argv:  # the env-variant children run with the env they are given
        if str(ROOT.parent) not in sys.path:  # run as a script: `benchmarks.*` must import
            sys.path.insert(0, str(ROOT.parent))
        from benchmarks.common import devices_arg
        from gtajax.cli import reexec_with_hugepages

        # as `python -m gtajax.train` runs: huge-page malloc and one XLA host device per core (devices=N)
        reexec_with_hugepages(devices_arg(sys.argv[1:]))
    sys.exit(main())
