"""Composing the per-episode objects into a frame: exact ray–box tests, separable (docs/design.md §2).

Objects are axis-aligned boxes.  Yaw is a multiple of 90°, so in the camera-aligned world basis
(``gtajax.render.camera``) a box stays axis-aligned and a pixel's ray has its lateral component
set by the column alone and its forward and vertical components by the row alone.  The slab
test of a box then splits into a per-column interval and a per-row interval,

    near = max(col_near[c], row_near[r]),   far = min(col_far[c], row_far[r]),

each one two products with the (constant) inverse ray components and a min/max — an exact
intersection, no sampling.  The depth test against the frame's current depth composes objects
in any order.  Small objects also leave their area coverage in the colour (anti-aliasing), so a
target a pixel wide still changes the image even where no pixel centre hits it, and
:func:`subpixel_label` gives such an object the pixel holding its projected centre, so the
teacher's mask can show it (a per-pixel splat after the loop, via dynamic slices, was tried and
was slower: docs/choices.md, "Measured reasons").

Three stages: :func:`object_scalars` reduces each box to a few numbers (its camera-aligned extent,
projected rectangle, face colours, whether it can be in view), fenced into one small buffer;
``_lines`` turns them into per-column and per-row values (slab intervals, face colours, coverage),
fenced too; :func:`compose_scalars` is the per-pixel pass that only combines a column's and a row's
values.  Without the fences XLA fuses the scalar and line maths (corner projections, shading,
products with the inverse ray components) into the per-pixel loop and redoes it for every pixel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render.packed import fenced, materialize
from gtajax.render.shading import FACE_SHADE, pack, shade_rgb

AA_MAX_PIXELS = 2.5  # objects narrower than this (in pixels) blend their coverage into the colour
NEAR_CLAMP = 0.05  # metres: a corner nearer the camera plane than this is projected as if this far


def _inverse(d):
    """1/d for ray components; a (never seen) exact zero becomes ±1e12, an effectively parallel ray."""
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    return (1.0 / d).astype(np.float32)


class RayTables:
    """Per-resolution constants: column and row ray components and their inverses."""

    def __init__(self, resolution: int):
        self.resolution = resolution
        u, v = camera.pixel_coords(resolution)
        fwd, up = camera.row_components(resolution)
        # NumPy constants (safe to cache across traces; they fold into the compiled code)
        self.u = u  # [W]
        self.fwd = fwd  # [4, H]
        self.up = up  # [4, H]
        self.inv_u, self.inv_fwd, self.inv_up = _inverse(u), _inverse(fwd), _inverse(up)
        self.pitch = np.radians(camera.PITCH_DEG).astype(np.float32)
        # cos and sin of each pitch as tables: computed per box they were XLA's costliest scalar
        # maths, repeated in every fusion that reads a corner (XLA's own values, tests/test_render.py)
        self.cos_pitch, self.sin_pitch = np.cos(self.pitch), np.sin(self.pitch)
        self.tan = float(np.tan(np.radians(camera.FOV_DEG) / 2))


# rows of object_scalars' buffer (float32; the colour rows hold packed uint32 bits)
(LAT_LO, LAT_HI, F_LO, F_HI, Y_LO, Y_HI, U0, U1, V0, V1, Z_MIN, SMALL,
 COL_POS, COL_NEG, VERT_POS, VERT_NEG, FWD_POS, FWD_NEG) = range(18)
NUM_SCALARS = 18
_HIDDEN_Y = 1e30  # a hidden box is moved far above the camera: its vertical slab is empty for every ray


def object_scalars(tables: RayTables, cam, yaw, pitch, lo, hi, rgb, cls, visible=None):
    """float32 [NUM_SCALARS, O], fenced: per box, its camera-aligned extent (lateral, forward,
    vertical lo/hi, metres), the bounding rectangle of its projected corners (pixels), its nearest
    corner's depth, SMALL (1.0: in front and narrower than AA_MAX_PIXELS both ways, so it
    anti-aliases), and its six face colours (packed uint32 bits: the lateral faces seen by rays
    with u > 0 / u < 0, top / bottom, the two forward faces).  A hidden box gets an empty
    vertical slab, so the pixel pass needs no visibility test.
    """
    box = _camera_box(tables, cam, yaw, lo, hi)
    u0, u1, v0, v1, z_min, small = _projected_rect(tables, *box, jnp.asarray(tables.cos_pitch)[pitch],
                                                   jnp.asarray(tables.sin_pitch)[pitch])
    y_lo, y_hi = box[4], box[5]
    # a box holding the camera (closed: its surface too) shows nothing from inside; hiding it
    # lets the pixel pass drop its near > 0 test (see _lines_body)
    shown = ~((box[0] <= 0) & (box[1] >= 0) & (box[2] <= 0) & (box[3] >= 0) & (y_lo <= 0) & (y_hi >= 0))
    if visible is not None:
        shown = shown & visible
    small = small & shown
    y_lo, y_hi = jnp.where(shown, y_lo, _HIDDEN_Y), jnp.where(shown, y_hi, _HIDDEN_Y)
    ax_r = jnp.asarray(camera.RIGHT_AXIS)[yaw]
    pos_r = (jnp.asarray(camera.RIGHT_SIGN)[yaw] > 0).astype(jnp.int32)
    ax_f = jnp.asarray(camera.FORWARD_AXIS)[yaw]
    pos_f = (jnp.asarray(camera.FORWARD_SIGN)[yaw] > 0).astype(jnp.int32)
    shade = jnp.asarray(FACE_SHADE)
    # a face is lit by FACE_SHADE[axis, world sign of the ray]; rays with u > 0 go along +right
    colours = [pack(*[shade_rgb(rgb[..., k], shade[a, sgn]) for k in range(3)], cls)
               for a, sgn in ((ax_r, pos_r), (ax_r, 1 - pos_r), (1, 1), (1, 0), (ax_f, pos_f), (ax_f, 1 - pos_f))]
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    u32 = lambda x: jax.lax.bitcast_convert_type(f(x), jnp.uint32)  # noqa: E731
    rows = [u32(x) for x in (*box[:4], y_lo, y_hi, u0, u1, v0, v1, z_min, small)] + colours
    return jax.lax.bitcast_convert_type(materialize(_stack([jnp.broadcast_to(r, z_min.shape) for r in rows])),
                                        jnp.float32)


def _stack(xs):
    """``jnp.stack(xs)`` written as a concatenate: under ``vmap`` jnp.stack builds [k, batch, …]
    and transposes it, which the fence then turns into a real (slow) transpose copy."""
    return jnp.concatenate([x[None] for x in xs])


def compose_scalars(tables: RayTables, rgbc, depth, pitch, sc, antialias: bool = True, tile=None):
    """The per-pixel pass: the boxes of ``sc`` (:func:`object_scalars`, [NUM_SCALARS, O]) onto a
    frame, in column order.

    Everything that depends on the column alone or the row alone (each box's column and row slab
    intervals, the face colour each would give, the anti-aliasing coverage) is computed once per
    line into fenced [O, n] buffers (:func:`_lines`); a pixel then only combines its
    column's and its row's values: 14 operations per box and pixel.  Two of them are saved by
    the lines and scalars: the column's near parameter is clamped at 0 (a box behind the camera
    then has ``near > far``) and a box holding the camera is hidden, so no ``near > 0`` test; the
    pixel's owner is not tracked, since each box has its own class (:func:`owner_of`).

    Anti-aliasing keeps, per pixel, the strongest small-box coverage and that box's nearest
    depth, and blends it at the end only where nothing nearer covers the pixel centre.

    ``tile = (t, rows)``: ``rgbc`` and ``depth`` are the frame's rows ``t·rows … t·rows + rows − 1``
    only (``rows`` a Python int dividing the resolution, ``t`` an int, traced or not), with the
    same pixels as those rows of the whole frame.

    Returns (rgbc, depth)."""
    ln = _lines(tables, pitch, sc, tile)
    # anti-aliasing: the strongest small-object coverage per pixel, blended once at the end
    aa_w = jnp.zeros(rgbc.shape, jnp.float32)
    aa_z = jnp.full(rgbc.shape, jnp.inf, jnp.float32)
    aa_px = rgbc
    for o in range(sc.shape[1]):
        c = lambda k: ln[k][o][None, :]  # noqa: E731  (a column line, broadcast down the rows)
        r = lambda k: ln[k][o][:, None]  # noqa: E731
        cn, rn = c(_CN), r(_RN)
        near = jnp.maximum(cn, rn)
        hit = (near <= jnp.minimum(c(_CF), r(_RF))) & (near < depth)
        # face shading: the lateral face when the column slab is entered last, else the row's face
        px = jnp.where(cn > rn, ln[_CPX][o][None, :], ln[_RPX][o][:, None])
        if antialias:
            w = r(_RCOV) * c(_CCOV)
            better = w > aa_w
            aa_w = jnp.maximum(w, aa_w)
            aa_px = jnp.where(better, px, aa_px)
            aa_z = jnp.where(better, sc[Z_MIN, o], aa_z)
        rgbc = jnp.where(hit, px, rgbc)
        depth = jnp.where(hit, near, depth)
    if antialias:
        rgbc = _blend(rgbc, aa_px, jnp.where(aa_z < depth, aa_w, 0.0))
    return rgbc, depth


def owner_of(rgbc, cls):
    """int32 [H, W]: the index of the box each pixel centre shows (−1: none), read from the
    pixel's class, ``cls`` [O] being distinct object classes (never a static class)."""
    pc = (rgbc >> 24).astype(jnp.int32)
    owner = jnp.full(pc.shape, -1, jnp.int32)
    for o in range(cls.shape[0]):
        owner = jnp.where(pc == cls[o], o, owner)
    return owner


# rows of _lines' buffer: column lines (slab interval, lateral-face colour, coverage), row lines
(_CN, _CF, _CPX, _CCOV, _RN, _RF, _RPX, _RCOV) = range(8)


def _lines(tables: RayTables, pitch, sc, tile=None):
    """8 arrays (float32, the two colour lines uint32), one fenced computation: per box and
    image column ([O, n]), the column slab's near/far ray parameter, the lateral face's colour and
    the horizontal anti-aliasing coverage; per row ([O, n], or [O, rows] of a ``tile``), the
    forward∩vertical slab's near/far, the colour of the face it enters by, and the vertical
    coverage (zero unless the box is SMALL)."""
    if tile is None:
        return fenced(functools.partial(_lines_body, tables, None))(pitch, sc)
    t, rows = tile
    return fenced(functools.partial(_lines_body, tables, rows))(pitch, sc, t)


def _row_table(table, pitch, t, rows):
    """A per-(pitch, row) table's row line [1, n] at ``pitch``, or a tile's [1, rows] (the same
    values: a reshape, then one row)."""
    table = jnp.asarray(table)
    if rows is None:
        return table[pitch][None, :]
    return table.reshape(table.shape[0], -1, rows)[pitch, t][None, :]


def _row_indices(n: int, t, rows):
    """The image rows of a tile (all n without one), int32 [rows]."""
    return jnp.arange(n, dtype=jnp.int32) if rows is None else t * rows + jnp.arange(rows, dtype=jnp.int32)


def _lines_body(tables, rows, pitch, sc, t=None):
    n = tables.resolution
    bits = jax.lax.bitcast_convert_type(sc, jnp.uint32)
    s = lambda k: sc[k][:, None]  # noqa: E731  [O, 1]
    b = lambda k: bits[k][:, None]  # noqa: E731
    iu = jnp.asarray(tables.inv_u)[None, :]
    ifw = _row_table(tables.inv_fwd, pitch, t, rows)
    iup = _row_table(tables.inv_up, pitch, t, rows)
    u_pos = jnp.asarray(tables.u > 0)[None, :]
    up_pos = _row_table(tables.up > 0, pitch, t, rows)
    fw_pos = _row_table(tables.fwd > 0, pitch, t, rows)
    idx = jnp.arange(n, dtype=jnp.float32)[None, :]
    ridx = _row_indices(n, t, rows).astype(jnp.float32)[None, :]
    cn, cf = _interval(s(LAT_LO) * iu, s(LAT_HI) * iu)
    fn, ff = _interval(s(F_LO) * ifw, s(F_HI) * ifw)
    vn, vf = _interval(s(Y_LO) * iup, s(Y_HI) * iup)
    c_px = jnp.where(u_pos, b(COL_POS), b(COL_NEG))
    r_px = jnp.where(vn >= fn, jnp.where(up_pos, b(VERT_POS), b(VERT_NEG)), jnp.where(fw_pos, b(FWD_POS), b(FWD_NEG)))
    c_cov = jnp.clip(jnp.minimum(s(U1), idx + 1) - jnp.maximum(s(U0), idx), 0.0, 1.0)
    r_cov = jnp.clip(jnp.minimum(s(V1), ridx + 1) - jnp.maximum(s(V0), ridx), 0.0, 1.0) * s(SMALL)
    # cn ≥ 0: with the camera never inside a shown box (object_scalars), near ≤ 0 only for a box
    # behind the camera, whose far < 0 then fails near ≤ far — the pixel pass needs no near > 0 test
    cols = [jnp.maximum(cn, 0.0), cf, c_px, c_cov]
    lines = [jnp.maximum(fn, vn), jnp.minimum(ff, vf), r_px, r_cov]
    row_shape = (sc.shape[1], ridx.shape[1])
    return tuple(jnp.broadcast_to(x, cn.shape) for x in cols) + tuple(jnp.broadcast_to(x, row_shape) for x in lines)


def _interval(t1, t2):
    return jnp.minimum(t1, t2), jnp.maximum(t1, t2)


def compose(
    tables: RayTables,
    rgbc,
    depth,
    cam,
    yaw,
    pitch,
    lo,
    hi,
    rgb,
    cls,
    visible=None,
    antialias: bool = True,
):
    """Add object boxes to one frame.

    Args:
      rgbc: uint32 [H, W] packed colour+class of the static scene; depth: float32 [H, W].
      cam: float32 [3] camera position (local metres); yaw, pitch: int32 indices.
      lo, hi: float32 [O, 3] object boxes; rgb: int32/uint8 [O, 3]; cls: int32 [O], distinct
        object classes (the owner is read back from them).
      visible: optional bool [O]; hidden objects are skipped.
    Returns:
      (rgbc, depth, hit_any [O], owner [H, W]) — the composed frame; per object, whether any
      pixel centre shows it in the final image (after all depth tests); per pixel, the index of
      the object its centre shows (−1: none).
    """
    sc = object_scalars(tables, cam, yaw, pitch, lo, hi, rgb, cls, visible)
    rgbc, depth = compose_scalars(tables, rgbc, depth, pitch, sc, antialias=antialias)
    owner = owner_of(rgbc, jnp.asarray(cls))  # unused outputs cost nothing under jit
    hit_any = jnp.any(owner[None, :, :] == jnp.arange(lo.shape[0])[:, None, None], axis=(1, 2))
    return rgbc, depth, hit_any, owner


def _camera_box(tables, cam, yaw, lo, hi):
    """World boxes [..., 3] in camera-aligned coordinates: (lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi) [...]."""
    ax_r = jnp.asarray(camera.RIGHT_AXIS)[yaw]
    sg_r = jnp.asarray(camera.RIGHT_SIGN, jnp.float32)[yaw]
    ax_f = jnp.asarray(camera.FORWARD_AXIS)[yaw]
    sg_f = jnp.asarray(camera.FORWARD_SIGN, jnp.float32)[yaw]
    rel_lo, rel_hi = lo - cam, hi - cam
    a, b = sg_r * rel_lo[..., ax_r], sg_r * rel_hi[..., ax_r]
    c, d = sg_f * rel_lo[..., ax_f], sg_f * rel_hi[..., ax_f]
    return jnp.minimum(a, b), jnp.maximum(a, b), jnp.minimum(c, d), jnp.maximum(c, d), rel_lo[..., 1], rel_hi[..., 1]


def subpixel_label(tables: RayTables, depth, cam, yaw, pitch, lo, hi):
    """bool [H, W]: the pixel holding the projected centre of box ``lo``, ``hi`` [3] when it is
    narrower than AA_MAX_PIXELS, and nothing nearer than the box's nearest corner covers that pixel
    (``depth`` is the final frame's).  Pixel-centre hits can miss such a box entirely (an apple 3 m
    away is half a pixel at 32 px); with this pixel added, its object mask is never empty while it
    is in view.  The box goes through :func:`object_scalars` for its fence; a few ops per pixel."""
    zero = jnp.zeros((1,), jnp.int32)
    s = object_scalars(tables, cam, yaw, pitch, lo[None], hi[None], jnp.zeros((1, 3), jnp.int32), zero)[:, 0]
    return subpixel_pixel(tables, depth, s)


def subpixel_pixel(tables: RayTables, depth, s, tile=None):
    """:func:`subpixel_label` from the box's scalars ``s`` [NUM_SCALARS] (its projected rectangle,
    nearest depth and SMALL flag; its colours do not matter); with ``tile = (t, rows)`` the
    tile's rows of it (``depth`` those rows, as :func:`compose_scalars`)."""
    n = tables.resolution
    r = jnp.where(s[SMALL] > 0, jnp.floor((s[V0] + s[V1]) / 2).astype(jnp.int32), -1)
    c = jnp.floor((s[U0] + s[U1]) / 2).astype(jnp.int32)
    idx = jnp.arange(n, dtype=jnp.int32)
    ridx = idx if tile is None else _row_indices(n, *tile)
    return (ridx == r)[:, None] & (idx == c)[None, :] & (s[Z_MIN] < depth)


def _projected_rect(tables, lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi, ct, st):
    """Bounding rectangle (pixels) of a box's 8 projected corners, its nearest corner depth, and
    whether it is in front of the camera and narrower than AA_MAX_PIXELS both ways (elementwise
    over boxes)."""
    n = tables.resolution
    scale = n / (2 * tables.tan)
    us, vs, zs = [], [], []
    for lat in (lat_lo, lat_hi):
        for f in (f_lo, f_hi):
            for y in (y_lo, y_hi):
                z = ct * f - st * y  # optical-axis depth
                yc = st * f + ct * y
                zz = jnp.maximum(z, NEAR_CLAMP)
                us.append(lat / zz * scale + n / 2)
                vs.append(n / 2 - yc / zz * scale)
                zs.append(z)
    mn = lambda xs: functools.reduce(jnp.minimum, xs)  # noqa: E731  (elementwise chains, not reductions)
    mx = lambda xs: functools.reduce(jnp.maximum, xs)  # noqa: E731
    u0, u1, v0, v1, z_min = mn(us), mx(us), mn(vs), mx(vs), mn(zs)
    small = (z_min > NEAR_CLAMP) & ((u1 - u0) < AA_MAX_PIXELS) & ((v1 - v0) < AA_MAX_PIXELS)
    return u0, u1, v0, v1, z_min, small


def _blend(rgbc, px, w):
    """rgbc + w·(px − rgbc) per colour channel (w quantised to 1/256, rounded to nearest), class
    kept.  Integer arithmetic on two channels at once (red and blue share a word: 8-bit values
    times at most 256 stay inside their 16-bit lanes), half the operations of a per-channel blend."""
    w8 = jnp.floor(w * 256.0 + 0.5).astype(jnp.uint32)  # 0 … 256
    v8 = jnp.uint32(256) - w8
    rb_mask, g_mask = jnp.uint32(0x00FF00FF), jnp.uint32(0x0000FF00)
    rb = (((rgbc & rb_mask) * v8 + (px & rb_mask) * w8 + jnp.uint32(0x00800080)) >> 8) & rb_mask
    g = (((rgbc & g_mask) * v8 + (px & g_mask) * w8 + jnp.uint32(0x00008000)) >> 8) & g_mask
    return (rgbc & jnp.uint32(0xFF000000)) | rb | g
