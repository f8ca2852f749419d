"""Throughput of the actor-critic: forward and forward+backward samples/s.

forward   : one rollout step, ``apply_policy`` on a batch of B environments (the frozen
            encoder included).
fwd+bwd   : ``value_and_grad`` of the PPO loss over a minibatch of B samples laid out as
            ``[T=32, B/32]`` sequences (as the PPO update sees them: the frozen features
            computed once by the rollout), plus one Adam step.

    python benchmarks/bench_policy.py                      # default config, 16 and 32 px
    python benchmarks/bench_policy.py variants=true        # also the sizes compared in the notes

Prints a table and writes benchmarks/results/policy.json: medians and bests over repeats
after compile (the best is the steadier figure when other jobs share the 2 cores).
Try ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` (docs/performance_notes.md) for large batches.
"""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.cli import UserError, option, run_cli
from gtajax.learn.adam import adam_init, adam_update, clip_by_global_norm
from gtajax.learn.policy import PolicyConfig, apply_policy, init_policy, initial_hidden, num_params, percept
from gtajax.learn.ppo import PPOLossConfig, make_ppo_loss
from gtajax.world.objects import NUM_CATEGORIES

SEQ_LEN = 32


def fake_obs(key, cfg: PolicyConfig, lead: tuple[int, ...], params=None):
    """Random packed frames and the rest of the policy's input; with ``params`` also the frozen
    features of those frames (``percept``), as the PPO update reads them from the rollout."""
    s = cfg.image_size
    k = jax.random.split(key, 7)
    depth_mm = jax.random.randint(k[0], lead + (s, s), 0, 8000).astype(jnp.uint32)
    px = jax.random.randint(k[1], lead + (s, s), 0, 1 << 16).astype(jnp.uint32) | (depth_mm << 16)
    px = px | ((jax.random.uniform(k[6], lead + (s, s)) > 0.95).astype(jnp.uint32) << 31)
    obs = {
        "pixels": px,
        "target_index": jax.random.randint(k[2], lead, 0, NUM_CATEGORIES),
        "target_rows": jax.random.normal(k[2], (NUM_CATEGORIES, cfg.embedding_dim)),
        "teacher_present": (jax.random.uniform(k[3], lead) > 0.5).astype(jnp.float32),
        "prev_action": jax.random.randint(k[4], lead, -1, cfg.num_actions),
    }
    if cfg.use_mask:
        obs["mask_gate"] = jax.random.uniform(k[5], lead) > 0.5
    if cfg.use_feedback_scalar:
        obs["feedback_scalar"] = jnp.zeros(lead, jnp.float32)
    if cfg.use_feedback_embedding:
        obs["feedback_embedding"] = jax.random.normal(k[5], lead + (cfg.embedding_dim,))
    if params is not None:
        obs["percept"] = jax.jit(percept)(params, px.reshape((-1, s, s))).reshape(lead + (s // 4, s // 4, -1))
    return obs


def timeit(fn, args, repeats):
    out = fn(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.min(times))


def bench(cfg: PolicyConfig, batch: int, repeats: int):
    key = jax.random.PRNGKey(0)
    params = jax.jit(init_policy, static_argnums=1)(key, cfg)

    fwd = jax.jit(lambda p, o, h, r: apply_policy(p, cfg, o, h, r))
    obs = fake_obs(key, cfg, (batch,))
    h = initial_hidden(cfg, batch)
    reset = jnp.zeros((batch,), jnp.float32)
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(params, obs, h, reset))
    fwd_compile = time.perf_counter() - t0
    t_fwd, t_fwd_min = timeit(fwd, (params, obs, h, reset), repeats)

    loss_fn = make_ppo_loss(cfg, PPOLossConfig())
    nb = batch // SEQ_LEN
    shape = (SEQ_LEN, nb)
    ks = jax.random.split(key, 4)
    mb = {
        "obs": fake_obs(ks[0], cfg, shape, params),
        "resets": (jax.random.uniform(ks[1], shape) > 0.98).astype(jnp.float32),
        "hidden0": initial_hidden(cfg, nb),
        "actions": jax.random.randint(ks[2], shape, 0, cfg.num_actions),
        "old_log_probs": jnp.full(shape, -np.log(cfg.num_actions), jnp.float32),
        "old_values": jnp.zeros(shape),
        "advantages": jax.random.normal(ks[3], shape),
        "returns": jax.random.normal(ks[3], shape),
    }

    def train_step(p, opt, b):
        (loss, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(p, b)
        g, _ = clip_by_global_norm(g, 0.5)
        p, opt = adam_update(g, opt, p, 3e-4)
        return p, opt, loss

    step = jax.jit(train_step)
    opt = adam_init(params)
    t0 = time.perf_counter()
    jax.block_until_ready(step(params, opt, mb))
    bwd_compile = time.perf_counter() - t0
    t_bwd, t_bwd_min = timeit(step, (params, opt, mb), repeats)
    return {
        "image_size": cfg.image_size, "batch": batch, "num_params": num_params(params),
        "forward_samples_per_s": batch / t_fwd, "fwd_bwd_samples_per_s": batch / t_bwd,
        "forward_samples_per_s_best": batch / t_fwd_min,
        "fwd_bwd_samples_per_s_best": batch / t_bwd_min,
        "forward_ms": 1e3 * t_fwd, "fwd_bwd_ms": 1e3 * t_bwd,
        "compile_forward_s": fwd_compile, "compile_fwd_bwd_s": bwd_compile,
    }


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    batches: list[int] = option([1024, 4096], "batch sizes (samples)")
    sizes: list[int] = option([16, 32], "frame sizes with a frozen encoder (shipped: 16, 32; others: python -m gtajax.pretrain)")
    repeats: int = option(7, "timed calls per measurement")
    variants: bool = option(False, "also benchmark alternative sizes")
    out: str = option(os.path.join(os.path.dirname(__file__), "results", "policy.json"), "JSON output path")


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(args: Options) -> None:
    if not args.batches or not args.sizes:
        raise UserError("batches= and sizes= need at least one value each")
    variants = {"default": {}}
    if args.variants:
        variants.update({
            "trainer: 2x128, mask, presence, stop": dict(
                backbone=(128, 128), use_mask=True, target_presence=True, stop_head=True, stop_gate=True),
            "paper-ish: gru 256, 2x256": dict(gru_size=256),
            "encoder dense 256": dict(encoder_dense=256),
            "merge 64": dict(perception_merge=64),
        })
    rows = []
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {os.cpu_count()} cpus")
    hdr = (f"{'variant':34s} {'px':>3s} {'batch':>6s} {'params':>8s} {'fwd/s med':>10s} "
           f"{'(best)':>8s} {'fwd+bwd/s med':>14s} {'(best)':>8s} {'compile s':>10s}")
    print(hdr)
    print("-" * len(hdr))
    for name, over in variants.items():
        for size in args.sizes:
            cfg = dataclasses.replace(PolicyConfig(image_size=size), **over)
            for batch in args.batches:
                r = bench(cfg, batch, args.repeats)
                r["variant"] = name
                r["config"] = {k: (list(v) if isinstance(v, tuple) else v)
                               for k, v in dataclasses.asdict(cfg).items()}
                rows.append(r)
                print(f"{name:34s} {size:3d} {batch:6d} {r['num_params']:8d} "
                      f"{r['forward_samples_per_s']:10.0f} {r['forward_samples_per_s_best']:8.0f} "
                      f"{r['fwd_bwd_samples_per_s']:14.0f} {r['fwd_bwd_samples_per_s_best']:8.0f} "
                      f"{r['compile_forward_s']:4.1f}/{r['compile_fwd_bwd_s']:4.1f}", flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"jax": jax.__version__, "machine": platform.machine(), "cpus": os.cpu_count(),
                   "seq_len": SEQ_LEN, "results": rows}, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    sys.exit(main())
