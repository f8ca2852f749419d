"""benchmarks/xla_cost.py: FLOPs of compiled programs with loop bodies × trip counts.

Pins what XLA's own cost analysis does with loops (a ``while`` body counted once, whatever its
trip count — the reason for the correction) and checks the correction on tiny programs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from benchmarks.xla_cost import cost_dict, program_cost

X = jnp.ones((32, 64), jnp.float32)
W = jnp.ones((64, 64), jnp.float32)
MATMUL = 2 * 32 * 64 * 64  # FLOPs of one X @ W


def scan_of(n):
    def f(x, w):
        return jax.lax.scan(lambda c, _: (jnp.tanh(c @ w), None), x, None, length=n)[0]

    return f


def nested(x, w):
    def outer(c, _):
        c = jax.lax.scan(lambda c2, _: (jnp.tanh(c2 @ w), None), c, None, length=5)[0]
        return c @ w, None

    return jax.lax.scan(outer, x, None, length=3)[0]


def data_dependent(x, w):
    return jax.lax.while_loop(lambda c: c[0, 0] < 1e9, lambda c: c @ w + 1.0, x)


def test_xla_counts_a_loop_body_once():
    raw = cost_dict(jax.jit(scan_of(10)).lower(X, W).compile().cost_analysis())
    assert raw["flops"] == pytest.approx(MATMUL, rel=0.01)  # not 10 ×: the correction is needed


@pytest.mark.parametrize("fn, matmuls, loops", [(scan_of(10), 10, 1), (nested, 3 * 5 + 3, 2)])
def test_program_cost_multiplies_by_trip_counts(fn, matmuls, loops):
    c = program_cost(jax.jit(fn, donate_argnums=0).lower(X, W).compile())  # donation: aliasing in the header
    assert c["loop_aware"], c.get("loop_aware_error")
    assert c["flops"] == pytest.approx(matmuls * MATMUL, rel=0.01)
    assert c["loops"] == loops and c["unknown_trip_counts"] == 0
    assert c["bytes accessed"] > c["xla_bytes accessed"] > 0


def test_unknown_trip_count_is_counted_once_and_reported():
    c = program_cost(jax.jit(data_dependent).lower(X, W).compile())
    assert c["loop_aware"] and c["unknown_trip_counts"] == 1
    assert c["flops"] == pytest.approx(c["xla_flops"])


def test_cost_dict_accepts_dict_list_and_none():
    assert cost_dict({"flops": 2.0})["flops"] == 2.0 and cost_dict({"flops": 2.0})["bytes accessed"] == 0.0
    assert cost_dict([{"flops": 1.0, "bytes accessed": 3.0}, {"flops": 2.0}]) == \
        {"flops": 3.0, "bytes accessed": 3.0, "transcendentals": 0.0}
    assert cost_dict(None)["flops"] == 0.0


def test_the_elementwise_ceiling_counts_its_flops_as_xla_does():
    """bench_machine's element-wise GFLOP/s divides OPS_PER_LINK operations per element and link
    by the time: the count XLA's cost analysis gives the kernel (loop-aware), so the env's FLOPs
    (counted by XLA) and this ceiling are in the same units."""
    from benchmarks import bench_machine as bm

    v = jnp.linspace(0.0, 1.0, 1024, dtype=jnp.float32)
    got = program_cost(jax.jit(bm.elementwise_chain).lower(v).compile())
    assert got["loop_aware"]
    chain = bm.OPS_PER_LINK * bm.CHAIN * bm.ELEMENTWISE_LOOPS * v.size
    assert chain <= got["flops"] <= chain + 3 * bm.ELEMENTWISE_LOOPS  # + the fori_loop's counter and test
