"""This machine's ceilings, measured in the same run as the other benchmarks (issue 8, part 4).

- matmul GFLOP/s: ``jnp.dot`` of two ``n × n`` float32 matrices (2n³ flops), jitted;
- memory GB/s: a jitted elementwise ``x + 1`` over a large float32 array (reads and writes
  every byte once: 2 · nbytes per call);
- elementwise GFLOP/s: the ceiling of code like the env step's (compares, multiply-adds and
  selects XLA fuses into one loop, no matmul): a chain of :data:`CHAIN` links
  ``where(v > 0.5, v·a + b, v·c − d)`` (6 operations per element, as XLA's cost analysis counts
  them) over a float32 array that stays in cache (:data:`ELEMENTWISE_COUNT` elements per device),
  run :data:`ELEMENTWISE_LOOPS` times in a ``fori_loop``.  The matmul rate is a ceiling no
  element-wise program reaches (here about 4× this one), so the env's FLOPs are held against this.

With several (e.g. fake CPU) devices, :func:`measure` can split the work over them (the rows of
the first matrix and the streamed array sharded over a 1-D mesh), so the ceiling is that of
the whole machine as a multi-device program sees it; ``bench_train`` does this in its own
process.

    python -m benchmarks.bench_machine [quick=true] [out=FOLDER]
"""

from __future__ import annotations

import dataclasses
import sys

from benchmarks.common import ensure_hugepages, machine, timeit, write_json
from gtajax.cli import option, run_cli


CHAIN = 32  # links of the element-wise chain, one fusion
ELEMENTWISE_COUNT = 1 << 16  # float32 elements per device: 256 KB, in cache
ELEMENTWISE_LOOPS = 64
OPS_PER_LINK = 6  # compare, 2 multiplies, 2 adds, select


def elementwise_chain(v):
    """The element-wise ceiling's kernel: :data:`ELEMENTWISE_LOOPS` × :data:`CHAIN` links."""
    import jax
    import jax.numpy as jnp

    def links(_, u):
        for _ in range(CHAIN):
            u = jnp.where(u > 0.5, u * 0.999 + 0.001, u * 1.001 - 0.0005)
        return u

    return jax.lax.fori_loop(0, ELEMENTWISE_LOOPS, links, v)


def measure(n: int = 2048, mem_mb: int = 512, repeats: int = 5, devices=None) -> dict:
    """``{matmul_n, matmul_gflops, memory_mb, memory_gb_per_s, elementwise_gflops,
    ceiling_devices}``; writes nothing.

    ``devices``: a list of devices to split the work over (None: the default device only)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    devices = list(devices) if devices else []
    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

        mesh = Mesh(np.array(devices), ("d",))
        rows, rep = NamedSharding(mesh, P("d")), NamedSharding(mesh, P())
        n = -(-n // len(devices)) * len(devices)
    else:
        rows = rep = None

    def put(x, s):
        return jax.device_put(x, s) if s is not None else x

    a = put(jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32), rows)
    b = put(jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32), rep)
    mm = jax.jit(jnp.dot)
    mm(a, b).block_until_ready()
    sec = timeit(lambda: mm(a, b).block_until_ready(), repeats)
    gflops = 2 * n**3 / sec / 1e9

    count = mem_mb * 2**20 // 4
    count -= count % max(len(devices), 1)
    x = put(jnp.zeros((count,), jnp.float32), rows)
    inc = jax.jit(lambda v: v + 1.0)
    inc(x).block_until_ready()
    sec_m = timeit(lambda: inc(x).block_until_ready(), repeats)
    gbs = 2 * x.nbytes / sec_m / 1e9

    e = put(jnp.linspace(0.0, 1.0, ELEMENTWISE_COUNT * max(len(devices), 1), dtype=jnp.float32), rows)
    chain = jax.jit(elementwise_chain)
    chain(e).block_until_ready()
    sec_e = timeit(lambda: chain(e).block_until_ready(), repeats)
    ew = OPS_PER_LINK * CHAIN * ELEMENTWISE_LOOPS * e.size / sec_e / 1e9
    return {"matmul_n": n, "matmul_gflops": gflops, "memory_mb": mem_mb, "memory_gb_per_s": gbs,
            "elementwise_gflops": ew, "ceiling_devices": max(len(devices), 1)}


def run(n: int = 2048, mem_mb: int = 512, repeats: int = 5, out_dir=None) -> dict:
    m = measure(n, mem_mb, repeats)
    payload = {"benchmark": "machine", "matmul_n": m["matmul_n"], "matmul_gflops": m["matmul_gflops"],
               "memory_mb": mem_mb, "memory_gb_per_s": m["memory_gb_per_s"],
               "elementwise_gflops": m["elementwise_gflops"], "machine": machine()}
    write_json("machine.json", payload, out_dir)
    print(f"matmul {n}×{n} f32: {m['matmul_gflops']:.1f} GFLOP/s;  elementwise stream {mem_mb} MB: "
          f"{m['memory_gb_per_s']:.1f} GB/s;  elementwise chain in cache: {m['elementwise_gflops']:.1f} GFLOP/s")
    return payload


@dataclasses.dataclass
class Options:
    """The benchmark's keys (``key=value``; see ``--help``)."""

    quick: bool = option(False, "small sizes (a 512 matmul, a 32 MB stream): a smoke run")
    out: str = option("", "results folder (default benchmarks/results)")


def main(argv=None) -> int:
    return run_cli(__doc__, Options, argv, lambda a: _run(Options(**a)))


def _run(a: Options) -> None:
    ensure_hugepages()
    run(n=512, mem_mb=32, repeats=2, out_dir=a.out or None) if a.quick else run(out_dir=a.out or None)


if __name__ == "__main__":
    sys.exit(main())
