"""A batch of frames whose pixel pass skips the objects that cannot show (docs/design.md §2).

The pixel pass costs 14 operations per box and pixel (:func:`gtajax.render.objects.compose_scalars`)
for each of the seven objects, but from a random pose about 1.5 of them can be in the frame on
average (32 px, random poses and placements in kitchen_01, 05 and 10: 40 % of frames show none,
1 % all seven).  A per-frame test cannot skip work under ``vmap``: every frame of the batch runs
the same seven passes.  So the batch is scheduled as a whole:

1. every frame's object scalars and which of its objects :func:`can_show` (a conservative test on
   the box's projected corners);
2. each frame's showable objects moved first, in their order (:func:`showable_first`) — the pass
   composes in order and a tie (equal depth, equal anti-aliasing coverage) keeps the earlier box,
   so the order is what keeps the pixels bit-identical;
3. the frames in ascending order of that count (a stable counting sort, :func:`ascending`), in
   chunks; each chunk's pass composes as many objects as its last frame, the largest count in
   the chunk, can show (a ``lax.switch`` over the compiled SIZES, rounding up), and its frames
   are scattered back to their places in the batch.

Objects past a frame's count in its chunk cannot show, so they change no pixel: the frames are the
per-frame path's, bit for bit (``tests/test_culling.py``).  :func:`flat_batched` keeps this
working under nested ``vmap`` by flattening the batch axes into one.
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp

from gtajax.render.objects import F_HI, F_LO, U0, U1, V0, V1, Y_HI, Y_LO, _HIDDEN_Y

BEHIND = 0.01  # metres: a box wholly this far behind the camera plane is behind every ray
MAX_CHUNK = 128  # frames per chunk of the sorted batch
CHUNKS = 16  # chunks a batch is cut into, at least (smaller chunks for small batches)
# the object counts a chunk's pass is compiled for; a chunk takes the smallest one ≥ its largest
# count (each size is one more compiled pass: 0–4 and 7 compiled the env step 0.3 s slower than
# these, all eight 1 s slower, at the same speed within 2 % at 256 and 4096 envs)
SIZES = (0, 1, 2, 4, 7)


def can_show(tables, pitch, sc):
    """bool [O]: whether each box of ``sc`` (:func:`gtajax.render.objects.object_scalars`,
    [NUM_SCALARS, O]) may change a pixel of the frame.  False only where it provably cannot:

    - a hidden box;
    - a box wholly behind the camera plane: a ray's parameter is its planar depth, so a ray meets
      nothing behind the camera;
    - a box whose projected corners' bounding rectangle misses the image.  Both a pixel-centre
      hit and the anti-aliasing coverage need the rectangle to reach the pixel.  The corners are
      projected with their depth clamped at 0.05 m, and the test still holds for a box across
      that plane: all corners left of the image, say, means lateral + depth < 0 at every corner
      (for a clamped corner, lateral < −0.05 ≤ −depth), and that linear function is then negative
      all over the box, which puts it outside the frustum's left plane.
    """
    n = tables.resolution
    th = jnp.asarray(tables.pitch)[pitch]
    ct, st = jnp.cos(th), jnp.sin(th)
    z_max = functools.reduce(jnp.maximum, [ct * sc[f] - st * sc[y] for f in (F_LO, F_HI) for y in (Y_LO, Y_HI)])
    rect = (sc[U1] >= 0) & (sc[U0] <= n) & (sc[V1] >= 0) & (sc[V0] <= n)
    return (sc[Y_LO] < _HIDDEN_Y / 2) & (z_max >= -BEHIND) & rect


def showable_first(show, sc):
    """(sc with every frame's showable boxes first, both groups in their order; count [B]):
    ``show`` bool [B, O], ``sc`` [B, R, O].  Selects, not a sort: O is small."""
    o = show.shape[1]
    before = jnp.cumsum(show, axis=1)  # showable boxes up to and including each
    count = before[:, -1]
    k = jnp.arange(o)[None, :]
    place = jnp.where(show, before - 1, count[:, None] + k - before)  # [B, O]: each box's new column
    cols = []
    for j in range(o):
        col = sc[:, :, 0]
        for i in range(1, o):
            col = jnp.where((place[:, i] == j)[:, None], sc[:, :, i], col)
        cols.append(col)
    return jnp.stack(cols, axis=2), count


def ascending(count, num_values: int):
    """(place [B], order [B]): a stable counting sort of ``count`` (ints in 0 … num_values − 1);
    ``order[place[b]] == b``, and ``count[order]`` ascends."""
    b = count.shape[0]
    onehot = count[:, None] == jnp.arange(num_values)[None, :]
    earlier = jnp.cumsum(onehot, axis=0) - onehot  # frames before b with b's count
    totals = onehot.sum(0)
    start = jnp.cumsum(totals) - totals
    place = jnp.sum(jnp.where(onehot, earlier + start[None, :], 0), axis=1).astype(jnp.int32)
    order = jnp.zeros(b, jnp.int32).at[place].set(jnp.arange(b, dtype=jnp.int32), unique_indices=True)
    return place, order


def chunk_size(batch: int) -> int:
    """Frames per chunk: a power of two, about batch / CHUNKS, at most MAX_CHUNK."""
    c = 1
    while c * 2 <= min(MAX_CHUNK, batch // CHUNKS):
        c *= 2
    return c


def culled_frames(pixels, show, sc, per_frame, shared, out_like):
    """The batch's frames, each composed over its showable objects only.

    Args:
      pixels: ``pixels(shared, per_frame_chunk, sc_chunk)`` → a pytree of [C, …] arrays: the
        pass over a chunk, composing the boxes of ``sc_chunk`` [C, R, k] in column order.
      show: bool [B, O] (:func:`can_show`); sc: [B, R, O] the boxes' scalars.
      per_frame: pytree of [B, …] arrays the pass reads per frame; shared: its other arguments.
      out_like: pytree of ShapeDtypeStructs of one frame's outputs.
    """
    b, o = show.shape
    sc, count = showable_first(show, sc)
    order, branch, sizes = schedule(count, o)
    chunks = branch.shape[0]
    c = order.shape[0] // chunks
    branches = [functools.partial(_chunk, pixels, k) for k in sizes]

    def one_chunk(j, out):
        ids = jax.lax.dynamic_slice_in_dim(order, j * c, c)
        take = lambda x: jnp.take(x, ids, axis=0, mode="clip")  # noqa: E731
        frames = jax.lax.switch(branch[j], branches, shared, jax.tree.map(take, per_frame), take(sc))
        return jax.tree.map(lambda a, f: a.at[ids].set(f, mode="drop", unique_indices=True), out, frames)

    out = jax.tree.map(lambda s: jnp.zeros((b,) + s.shape, s.dtype), out_like)
    return jax.lax.fori_loop(0, chunks, one_chunk, out)


def schedule(count, num_objects: int):
    """(order [chunks · C], branch [chunks], sizes): the frames in ascending count, padded to whole
    chunks (padding frames, index ≥ B, count 0: they sort among the frames that show nothing;
    their reads are clipped, their writes dropped), and the index into ``sizes`` of the pass each
    chunk runs, the smallest size that holds its largest count."""
    b = count.shape[0]
    c = chunk_size(b)
    chunks = -(-b // c)
    count = jnp.concatenate([count, jnp.zeros(chunks * c - b, count.dtype)])
    _, order = ascending(count, num_objects + 1)
    largest = count[order].reshape(chunks, c)[:, -1]
    sizes = _ONLY_SIZES or tuple(k for k in SIZES if k < num_objects) + (num_objects,)
    fit = [next((i for i, k in enumerate(sizes) if k >= m), len(sizes) - 1) for m in range(num_objects + 1)]
    return order, jnp.asarray(fit, jnp.int32)[largest], sizes


def composed(count, num_objects: int):
    """float32 [B]: how many objects each frame's pass composes under :func:`schedule` (its
    chunk's size): the pass's work, which XLA's cost analysis, counting a ``switch`` at its
    largest branch, cannot see (``benchmarks/bench_env.py``'s limits)."""
    b = count.shape[0]
    order, branch, sizes = schedule(count, num_objects)
    per_slot = jnp.repeat(jnp.asarray(sizes, jnp.float32)[branch], chunk_size(b))
    return jnp.zeros(order.shape[0], jnp.float32).at[order].set(per_slot)[:b]


_ONLY_SIZES = None  # only_sizes(): the compiled sizes verbatim


@contextlib.contextmanager
def only_sizes(sizes: tuple[int, ...]):
    """Compile every chunk's pass with exactly ``sizes`` (e.g. ``(0,)``: no object at all) for
    what is traced inside the block.  For cost accounting only: a frame with more showable objects than
    the largest size is drawn without the rest."""
    global _ONLY_SIZES
    saved, _ONLY_SIZES = _ONLY_SIZES, tuple(sizes)
    try:
        yield
    finally:
        _ONLY_SIZES = saved


_PER_FRAME = False  # per_frame(): the batch rule traces the per-frame path instead


def enabled() -> bool:
    """Whether a batch of frames traced now is culled (:func:`per_frame` turns it off)."""
    return not _PER_FRAME


@contextlib.contextmanager
def per_frame():
    """Trace batches of frames as the per-frame path, vmapped, inside the block: the same pixels,
    every frame composing all seven objects.  For cost accounting: XLA's "bytes accessed" count a
    gather's whole operand, the frame cache, once per chunk of the culled pass.  Only what is
    traced inside the block: a function jitted and traced before keeps its trace."""
    global _PER_FRAME
    saved, _PER_FRAME = _PER_FRAME, True
    try:
        yield
    finally:
        _PER_FRAME = saved


def _chunk(pixels, k, shared, per_frame, sc):
    # not fenced: the scatter writes the pass's pixels straight into the batch's frames (a fenced
    # pass, then a scatter of its buffer, was 9 % slower on 2 devices, 3 % on 1)
    return pixels(shared, per_frame, sc[:, :, :k])


def flat_batched(fn):
    """``fn(shared, per_frame)`` (every ``per_frame`` leaf [B, …], the outputs [B, …]) as a
    function that stays one batch under ``vmap``: the vmapped axis is folded into B (an
    unbatched ``per_frame`` leaf is broadcast first).  With a batched ``shared`` argument the
    batches run one after the other (``lax.map``)."""

    @jax.custom_batching.custom_vmap
    def call(shared, per_frame):
        return fn(shared, per_frame)

    @call.def_vmap
    def _rule(axis_size, in_batched, shared, per_frame):
        shared_b, frame_b = in_batched
        per_frame = broadcast_unbatched(per_frame, frame_b, axis_size)
        if any(jax.tree.leaves(shared_b)):  # one batch after the other (vmap would batch the loop's switch)
            out = jax.lax.map(lambda a: fn(*a), (broadcast_unbatched(shared, shared_b, axis_size), per_frame))
        else:
            lead = jax.tree.leaves(per_frame)[0].shape[1]  # the inner batch, B
            flat = jax.tree.map(lambda x: x.reshape((axis_size * lead,) + x.shape[2:]), per_frame)
            out = jax.tree.map(lambda y: y.reshape((axis_size, lead) + y.shape[1:]), call(shared, flat))
        return out, jax.tree.map(lambda _: True, out)

    return call


def broadcast_unbatched(tree, batched, size: int):
    """``tree`` with every leaf a ``custom_vmap`` rule got unbatched (``batched`` False)
    broadcast to the batch of ``size``, as the batched leaves are."""
    return jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (size,) + jnp.shape(x)), tree, batched)
