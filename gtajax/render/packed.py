"""The hot-path pixel format and a fusion fence (docs/performance_notes.md, "the per-step image").

Training frames travel as one ``uint32`` per pixel::

    bits  0–15  RGB565 colour
    bits 16–30  planar depth in millimetres (0 … 32.767 m)
    bit  31     target mask (the pixel shows the episode's target; in the env's ``noisy`` feedback
                mode its observation carries the teacher's perturbed mask here, what the policy reads)

Composing a frame is a long chain of cheap element-wise selects; XLA on CPU happily fuses such a
chain into *every* consumer, so reading colour, depth and mask separately would re-run the whole
ray–box chain once per channel (docs/choices.md, "Measured reasons").
A ``lax.cond`` with a run-time predicate is a fusion boundary XLA keeps (``lax.optimization_barrier``
is not, on CPU), and a ``custom_vmap`` rule lifts it to the whole batch so it survives ``vmap``.
``fenced`` runs a whole computation as the cond's body (the frame: ``frame.packed_view``), so its
result is written once, in place; ``materialize`` fences an array already computed, at the price
of a copy (used for the small per-object scalars).
"""

from __future__ import annotations

import jax
import jax.extend.core as jax_core
import jax.numpy as jnp

DEPTH_SCALE = 1000.0  # packed depth units per metre
DEPTH_MAX_UNITS = 32767


def fenced(fn):
    """``fn`` (arrays or pytrees of them in and out) run as its own computation: the body of a
    ``lax.cond`` with a run-time predicate, so XLA neither fuses it into its consumers nor copies
    its results into a separate buffer (what :func:`materialize` costs).  Under ``vmap`` the whole
    batch goes through one cond, unbatched arguments (a frame cache) staying unbatched."""

    @jax.custom_batching.custom_vmap
    def call(*args):
        x = jax.tree.leaves(args)[0].reshape(-1)[0].astype(jnp.int32)
        keep = (x | 1) != 0  # always true, but only known at run time
        # ``fn`` traced once, to a jaxpr both branches reuse, instead of three times (``eval_shape``
        # for the zeros, then the cond's two branches): the body is the frame, the largest part of
        # the env step's trace (≈ 10 % of the PPO update's lowering)
        closed, shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
        body, tree = jax_core.jaxpr_as_fun(closed), jax.tree.structure(shapes)
        traced = lambda *a: jax.tree.unflatten(tree, body(*jax.tree.leaves(a)))  # noqa: E731
        zeros = lambda *a: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)  # noqa: E731
        return jax.lax.cond(keep, traced, zeros, *args)

    @call.def_vmap
    def _batched(axis_size, in_batched, *args):
        axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
        out = fenced(jax.vmap(fn, in_axes=axes))(*args)
        return out, jax.tree.map(lambda _: True, out)

    return call


def materialize(x):
    """Identity that forces an already computed ``x`` into its own buffer (a copy): :func:`fenced`
    of the identity."""
    return fenced(_identity)(x)


def _identity(x):
    return x


def pack_frame(rgbc, depth, target):
    """uint32 [H, W] from packed rgb888+class, depth (m) and a bool target mask."""
    x = rgbc >> 3  # rgbc read once: XLA then fuses the frame cache's gather into this pass
    r5 = x & 31
    g6 = (x >> 7) & 63
    b5 = (x >> 16) & 31
    mm = jnp.clip(jnp.round(depth * DEPTH_SCALE), 0, DEPTH_MAX_UNITS).astype(jnp.uint32)
    return r5 | (g6 << 5) | (b5 << 11) | (mm << 16) | (target.astype(jnp.uint32) << 31)


def unpack_rgb(px):
    """uint8 [..., 3]: RGB565 expanded to 8 bits per channel (bit replication)."""
    r = px & 31
    g = (px >> 5) & 63
    b = (px >> 11) & 31
    return jnp.stack([(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)], axis=-1).astype(jnp.uint8)


def unpack_f32(px):
    """``(R, G, B, depth)`` as float32 arrays shaped like ``px``: the colour expanded to 0–255 as
    :func:`unpack_rgb`, the depth in metres; what the encoders decode their input with."""
    r, g, b = px & 31, (px >> 5) & 63, (px >> 11) & 31
    return (((r << 3) | (r >> 2)).astype(jnp.float32), ((g << 2) | (g >> 4)).astype(jnp.float32),
            ((b << 3) | (b >> 2)).astype(jnp.float32),
            ((px >> 16) & DEPTH_MAX_UNITS).astype(jnp.float32) * (1.0 / DEPTH_SCALE))


def unpack_depth(px):
    return ((px >> 16) & DEPTH_MAX_UNITS).astype(jnp.float32) / DEPTH_SCALE


def unpack_mask(px):
    return (px >> 31).astype(jnp.bool_)
