"""This machine's ceilings, measured in the same run as the other benchmarks (issue 8, part 4).

- matmul GFLOP/s: ``jnp.dot`` of two ``n × n`` float32 matrices (2n³ flops), jitted;
- memory GB/s: a jitted elementwise ``x + 1`` over a large float32 array (reads and writes
  every byte once: 2 · nbytes per call).

    python -m benchmarks.bench_machine [--quick]
"""

from __future__ import annotations

import argparse

from benchmarks.common import ensure_hugepages, machine, timeit, write_json


def run(n: int = 2048, mem_mb: int = 512, repeats: int = 5, out_dir=None) -> dict:
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    mm = jax.jit(jnp.dot)
    mm(a, b).block_until_ready()
    sec = timeit(lambda: mm(a, b).block_until_ready(), repeats)
    gflops = 2 * n**3 / sec / 1e9

    x = jnp.zeros((mem_mb * 2**20 // 4,), jnp.float32)
    inc = jax.jit(lambda v: v + 1.0)
    inc(x).block_until_ready()
    sec_m = timeit(lambda: inc(x).block_until_ready(), repeats)
    gbs = 2 * x.nbytes / sec_m / 1e9
    payload = {"benchmark": "machine", "matmul_n": n, "matmul_gflops": gflops, "memory_mb": mem_mb,
               "memory_gb_per_s": gbs, "machine": machine()}
    write_json("machine.json", payload, out_dir)
    print(f"matmul {n}×{n} f32: {gflops:.1f} GFLOP/s;  elementwise stream {mem_mb} MB: {gbs:.1f} GB/s")
    return payload


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    ensure_hugepages()
    run(n=512, mem_mb=32, repeats=2, out_dir=a.out) if a.quick else run(out_dir=a.out)


if __name__ == "__main__":
    main()
