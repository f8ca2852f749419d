"""A batch of frames whose pixel pass skips the objects that cannot show (docs/design.md §2).

The pixel pass costs 14 operations per box and pixel (:func:`gtajax.render.objects.compose_scalars`)
for each of the seven objects, but from a random pose about 1.5 of them can be in the frame on
average (32 px, random poses and placements in kitchen_01, 05 and 10: 40 % of frames show none,
1 % all seven), and an object in the frame covers a few of its rows.  A per-frame test cannot
skip work under ``vmap``: every frame of the batch runs the same seven passes.  So the batch is
scheduled as a whole, in tiles of TILE_ROWS image rows:

1. every frame's object scalars, which of its objects :func:`can_show` (a conservative test on
   the box's projected corners), and in which of its tiles (:func:`tile_show`);
2. each tile's showable objects first, in their order (:func:`showable_order`) — the pass
   composes in order and a tie (equal depth, equal anti-aliasing coverage) keeps the earlier box,
   so the order is what keeps the pixels bit-identical;
3. the whole batch's static frames, which are the pixels of every tile that shows no object;
4. the tiles in ascending order of that count (a stable counting sort, :func:`ascending`), in
   chunks, those that show nothing skipped; each chunk's pass composes as many objects as its
   last tile, the largest count in the chunk, can show (a ``lax.switch`` over the compiled
   SIZES, rounding up), and its tiles are scattered over their places in the static frames.

Objects past a tile's count in its chunk cannot show in it, so they change none of its pixels:
the frames are the per-frame path's, bit for bit (``tests/test_culling.py``).
:func:`flat_batched` keeps this working under nested ``vmap`` by flattening the batch axes into one.
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render.objects import F_HI, F_LO, NEAR_CLAMP, U0, U1, V0, V1, Y_HI, Y_LO, Z_MIN, _HIDDEN_Y

BEHIND = 0.01  # metres: a box wholly this far behind the camera plane is behind every ray
MAX_CHUNK = 128  # frames' worth of tiles per chunk of the sorted batch
CHUNKS = 16  # chunks a batch is cut into, at least (smaller chunks for small batches)
TILE_ROWS = 8  # image rows per tile (resolutions are multiples of 8; any other is one tile)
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
    ct, st = jnp.asarray(tables.cos_pitch)[pitch], jnp.asarray(tables.sin_pitch)[pitch]
    z_max = functools.reduce(jnp.maximum, [ct * sc[f] - st * sc[y] for f in (F_LO, F_HI) for y in (Y_LO, Y_HI)])
    rect = (sc[U1] >= 0) & (sc[U0] <= n) & (sc[V1] >= 0) & (sc[V0] <= n)
    return (sc[Y_LO] < _HIDDEN_Y / 2) & (z_max >= -BEHIND) & rect


def tile_rows(resolution: int) -> int:
    """Image rows per tile at ``resolution``: TILE_ROWS where it divides it, else the whole frame."""
    return TILE_ROWS if resolution % TILE_ROWS == 0 else resolution


def tile_show(tables, rows: int, sc, show):
    """bool [T, O]: whether each box of ``sc`` ([NUM_SCALARS, O]) that ``show``s ([O],
    :func:`can_show`) may change a pixel of each tile of ``rows`` image rows.  False only where it
    provably cannot: a box whose corners are all at least NEAR_CLAMP in front of the camera plane
    is projected without clamping, so its image lies within its corners' bounding rectangle
    [V0, V1]; a pixel-centre hit in row r needs V0 ≤ r + ½ ≤ V1 and the anti-aliasing coverage of
    row r needs V0 < r + 1 and V1 > r, so a tile of rows r0 … r0 + rows − 1 needs V1 ≥ r0 and
    V0 ≤ r0 + rows (the half-pixel margins absorb rounding between the rays and the projection).
    A box with a nearer corner is kept in every tile: clamped corners bound only the image's outer
    edges (:func:`can_show`)."""
    r0 = (jnp.arange(tables.resolution // rows) * rows).astype(jnp.float32)[:, None]
    near = sc[Z_MIN] < NEAR_CLAMP
    overlap = (sc[V1][None, :] >= r0) & (sc[V0][None, :] <= r0 + rows)
    return show[None, :] & (overlap | near[None, :])


def showable_order(show):
    """(columns int32 [B, O], count [B]): for ``show`` bool [B, O], each row's showable columns
    first, then the others, both groups in their order (a stable argsort of ``~show``); how many
    show.  Read from a table of every pattern of ``show`` (2^O rows, O is small)."""
    o = show.shape[1]
    code = jnp.sum(show.astype(jnp.int32) << jnp.arange(o, dtype=jnp.int32)[None, :], axis=1)
    columns, counts = _order_table(o)
    return jnp.asarray(columns)[code], jnp.asarray(counts)[code]


@functools.lru_cache(maxsize=None)
def _order_table(o: int):
    """NumPy (columns [2^O, O], count [2^O]): :func:`showable_order` of every ``show`` pattern,
    bit i of the row index = box i shows."""
    show = (np.arange(2 ** o)[:, None] >> np.arange(o)[None, :]) & 1
    return np.argsort(1 - show, axis=1, kind="stable").astype(np.int32), show.sum(1).astype(np.int32)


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


def chunk_size(batch: int, tiles: int = 1) -> int:
    """Units per chunk of a batch of ``batch`` units, ``tiles`` per frame: a power of two of
    frames, about batch / tiles / CHUNKS and at most MAX_CHUNK, times ``tiles``."""
    c = 1
    while c * 2 <= min(MAX_CHUNK, batch // tiles // CHUNKS):
        c *= 2
    return c * tiles


def culled_frames(pass_of, count, num_objects: int, shared, base, tiles: int = 1):
    """The batch's units (tiles, or whole frames), each composed over its showable objects only.

    Args:
      pass_of: ``pass_of(k, shared, ids)`` → a pytree of [C, …] arrays: the pass over the units
        ``ids`` [C] (an id ≥ B is padding: clip its reads), composing each unit's first ``k``
        (≥ 1) showable objects in their order (:func:`showable_order`).
      count: int [B], each unit's showable objects; num_objects: the most there can be.
      shared: the pass's other arguments.
      base: pytree of [B, …]: every unit's outputs were it to show nothing.  The units that show
        nothing keep it; the loop runs only the chunks with objects (they sort last, so it starts
        after the others), which overwrite theirs.  A pass that writes the whole batch at once
        costs less than gathering, passing and scattering most of it chunk by chunk
        (docs/performance_notes.md).
      tiles: units per frame (the chunks hold whole frames' worth of them).
    """
    order, branch, sizes = schedule(count, num_objects, tiles)
    chunks = branch.shape[0]
    c = order.shape[0] // chunks
    first = int(sizes[0] == 0)  # a chunk whose pass composes nothing keeps the base
    branches = [functools.partial(pass_of, k) for k in sizes[first:]]
    if not branches:
        return base

    def one_chunk(j, out):
        ids = jax.lax.dynamic_slice_in_dim(order, j * c, c)
        # not fenced: the scatter writes the pass's pixels straight into the batch's frames (a
        # fenced pass, then a scatter of its buffer, was 9 % slower on 2 devices, 3 % on 1)
        units = jax.lax.switch(branch[j] - first, branches, shared, ids)
        return jax.tree.map(lambda a, f: a.at[ids].set(f, mode="drop", unique_indices=True), out, units)

    return jax.lax.fori_loop(jnp.sum(branch == 0) if first else 0, chunks, one_chunk, base)


def schedule(count, num_objects: int, tiles: int = 1):
    """(order [chunks · C], branch [chunks], sizes): the units in ascending count, padded to whole
    chunks (padding units, index ≥ B, count 0: they sort among the units that show nothing;
    their reads are clipped, their writes dropped), and the index into ``sizes`` of the pass each
    chunk runs, the smallest size that holds its largest count."""
    b = count.shape[0]
    c = chunk_size(b, tiles)
    chunks = -(-b // c)
    count = jnp.concatenate([count, jnp.zeros(chunks * c - b, count.dtype)])
    _, order = ascending(count, num_objects + 1)
    largest = count[order].reshape(chunks, c)[:, -1]
    sizes = _ONLY_SIZES or tuple(k for k in SIZES if k < num_objects) + (num_objects,)
    fit = [next((i for i, k in enumerate(sizes) if k >= m), len(sizes) - 1) for m in range(num_objects + 1)]
    return order, jnp.asarray(fit, jnp.int32)[largest], sizes


def composed(count, num_objects: int, tiles: int = 1):
    """float32 [B]: how many objects each unit's pass composes under :func:`schedule` (its
    chunk's size): the pass's work, which XLA's cost analysis, counting a ``switch`` at its
    largest branch, cannot see (``benchmarks/bench_env.py``'s limits)."""
    b = count.shape[0]
    order, branch, sizes = schedule(count, num_objects, tiles)
    per_slot = jnp.repeat(jnp.asarray(sizes, jnp.float32)[branch], chunk_size(b, tiles))
    return jnp.zeros(order.shape[0], jnp.float32).at[order].set(per_slot)[:b]


_ONLY_SIZES = None  # only_sizes(): the compiled sizes verbatim


@contextlib.contextmanager
def only_sizes(sizes: tuple[int, ...]):
    """Compile every chunk's pass with exactly ``sizes`` (e.g. ``(0,)``: no object at all), and the
    per-frame path with the largest of them, for what is traced inside the block.  For cost
    accounting only: a frame with more showable objects than the largest size is drawn without
    the rest."""
    global _ONLY_SIZES
    saved, _ONLY_SIZES = _ONLY_SIZES, tuple(sizes)
    try:
        yield
    finally:
        _ONLY_SIZES = saved


def most_composed(num_objects: int) -> int:
    """How many of a frame's ``num_objects`` the per-frame path composes: all, but inside
    :func:`only_sizes`."""
    return min(num_objects, max(_ONLY_SIZES)) if _ONLY_SIZES else num_objects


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
