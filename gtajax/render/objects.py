"""Composing the per-episode objects into a frame: exact ray–box tests, separable (DESIGN.md §2).

Objects are axis-aligned boxes.  Yaw is a multiple of 90°, so in the camera-aligned world basis
(``gtajax.render.camera``) a box stays axis-aligned and a pixel's ray has its lateral component
set by the column alone and its forward and vertical components by the row alone.  The slab
test of a box then splits into a per-column interval and a per-row interval,

    near = max(col_near[c], row_near[r]),   far = min(col_far[c], row_far[r]),

so each object costs a handful of operations per pixel on top of O(H + W) work — an exact
intersection, no sampling.  The depth test against the frame's current depth composes objects
in any order.  Small objects also leave their area coverage in the colour (anti-aliasing), so a
target a pixel wide still changes the image even where no pixel centre hits it, and
:func:`subpixel_label` gives such an object the pixel holding its projected centre, so the
teacher's mask can show it (a per-pixel splat after the loop, via dynamic slices, was tried: the
batched scatter made the frame 2.5× slower).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from gtajax.render import camera
from gtajax.render.shading import FACE_SHADE, pack, shade_rgb

AA_MAX_PIXELS = 2.5  # objects narrower than this (in pixels) blend their coverage into the colour


class RayTables:
    """Per-resolution constants: column and row ray components, and pixel edges for coverage."""

    def __init__(self, resolution: int):
        self.resolution = resolution
        u, v = camera.pixel_coords(resolution)
        fwd, up = camera.row_components(resolution)
        # NumPy constants (safe to cache across traces; they fold into the compiled code)
        self.u = u  # [W]
        self.fwd = fwd  # [4, H]
        self.up = up  # [4, H]
        self.pitch = np.radians(camera.PITCH_DEG).astype(np.float32)
        self.tan = float(np.tan(np.radians(camera.FOV_DEG) / 2))


def _slab(lo, hi, d):
    """Interval of t where ``lo <= t·d <= hi`` (lo/hi relative to the origin)."""
    safe = jnp.where(d == 0, 1.0, d)
    t1 = lo / safe
    t2 = hi / safe
    inside = (lo <= 0) & (hi >= 0)
    near = jnp.where(d == 0, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
    far = jnp.where(d == 0, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
    return near, far


def _coverage(a, b, n):
    """Fraction of each of ``n`` unit pixel intervals [i, i+1) covered by [a, b]."""
    i = jnp.arange(n, dtype=jnp.float32)
    return jnp.clip(jnp.minimum(b, i + 1) - jnp.maximum(a, i), 0.0, 1.0)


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
      lo, hi: float32 [O, 3] object boxes; rgb: int32/uint8 [O, 3]; cls: int32 [O].
      visible: optional bool [O]; hidden objects are skipped.
    Returns:
      (rgbc, depth, hit_any [O], owner [H, W]) — the composed frame; per object, whether any
      pixel centre shows it in the final image (after all depth tests); per pixel, the index of
      the object its centre shows (−1: none).
    """
    n = tables.resolution
    ax_r = jnp.asarray(camera.RIGHT_AXIS)[yaw]
    sg_r = jnp.asarray(camera.RIGHT_SIGN, jnp.float32)[yaw]
    ax_f = jnp.asarray(camera.FORWARD_AXIS)[yaw]
    sg_f = jnp.asarray(camera.FORWARD_SIGN, jnp.float32)[yaw]
    u = jnp.asarray(tables.u)
    fw = jnp.asarray(tables.fwd)[pitch]
    up = jnp.asarray(tables.up)[pitch]
    th = jnp.asarray(tables.pitch)[pitch]
    ct, st = jnp.cos(th), jnp.sin(th)
    num = lo.shape[0]
    owner = jnp.full((n, n), -1, jnp.int32)
    # anti-aliasing: the strongest small-object coverage per pixel, blended once at the end
    aa_w = jnp.zeros((n, n), jnp.float32)
    aa_px = rgbc
    for o in range(num):
        lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi = _camera_box(tables, cam, yaw, lo[o], hi[o])
        cn, cf = _slab(lat_lo, lat_hi, u)  # [W]
        fn, ff = _slab(f_lo, f_hi, fw)  # [H]
        vn, vf = _slab(y_lo, y_hi, up)  # [H]
        rn = jnp.maximum(fn, vn)
        rf = jnp.minimum(ff, vf)
        # face shading: lateral face (column term), else vertical or forward face (row term)
        col_shade = jnp.asarray(FACE_SHADE)[ax_r, (u * sg_r > 0).astype(jnp.int32)]
        row_vert = vn >= fn
        row_shade = jnp.where(
            row_vert,
            jnp.asarray(FACE_SHADE)[1, (up > 0).astype(jnp.int32)],
            jnp.asarray(FACE_SHADE)[ax_f, (fw * sg_f > 0).astype(jnp.int32)],
        )
        col_px = pack(*[shade_rgb(rgb[o, c], col_shade) for c in range(3)], jnp.broadcast_to(cls[o], (n,)))
        row_px = pack(*[shade_rgb(rgb[o, c], row_shade) for c in range(3)], jnp.broadcast_to(cls[o], (n,)))
        near = jnp.maximum(cn[None, :], rn[:, None])
        far = jnp.minimum(cf[None, :], rf[:, None])
        hit = (near <= far) & (near > 0) & (near < depth)
        if visible is not None:
            hit = hit & visible[o]
        px = jnp.where(cn[None, :] > rn[:, None], col_px[None, :], row_px[:, None])
        if antialias:
            cov_r, cov_c, z_min = _small_coverage(tables, lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi, ct, st)
            if visible is not None:
                cov_r = jnp.where(visible[o], cov_r, 0.0)
            w = jnp.where(z_min < depth, cov_r[:, None] * cov_c[None, :], 0.0)
            better = w > aa_w
            aa_w = jnp.where(hit, 0.0, jnp.where(better, w, aa_w))
            aa_px = jnp.where(better, px, aa_px)
        rgbc = jnp.where(hit, px, rgbc)
        depth = jnp.where(hit, near, depth)
        owner = jnp.where(hit, o, owner)
    if antialias:
        rgbc = _blend(rgbc, aa_px, aa_w)
    hit_any = jnp.any(owner[None, :, :] == jnp.arange(num)[:, None, None], axis=(1, 2))
    return rgbc, depth, hit_any, owner


def _camera_box(tables, cam, yaw, lo, hi):
    """A world box in camera-aligned coordinates: (lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi)."""
    ax_r = jnp.asarray(camera.RIGHT_AXIS)[yaw]
    sg_r = jnp.asarray(camera.RIGHT_SIGN, jnp.float32)[yaw]
    ax_f = jnp.asarray(camera.FORWARD_AXIS)[yaw]
    sg_f = jnp.asarray(camera.FORWARD_SIGN, jnp.float32)[yaw]
    rel_lo, rel_hi = lo - cam, hi - cam
    a, b = sg_r * rel_lo[ax_r], sg_r * rel_hi[ax_r]
    c, d = sg_f * rel_lo[ax_f], sg_f * rel_hi[ax_f]
    return jnp.minimum(a, b), jnp.maximum(a, b), jnp.minimum(c, d), jnp.maximum(c, d), rel_lo[1], rel_hi[1]


def subpixel_label(tables: RayTables, depth, cam, yaw, pitch, lo, hi):
    """bool [H, W]: the pixel holding the projected centre of a box narrower than AA_MAX_PIXELS,
    when nothing nearer than the box's nearest corner covers that pixel (``depth`` is the final
    frame's).  Pixel-centre hits can miss such a box entirely (an apple 3 m away is half a pixel
    at 32 px); with this pixel added, its object mask is never empty while it is in view.
    O(H + W) plus two ops per pixel, for one box (the env labels its target only)."""
    n = tables.resolution
    th = jnp.asarray(tables.pitch)[pitch]
    box = _camera_box(tables, cam, yaw, lo, hi)
    u0, u1, v0, v1, z_min, small = _projected_rect(tables, *box, jnp.cos(th), jnp.sin(th))
    r = jnp.floor((v0 + v1) / 2).astype(jnp.int32)
    c = jnp.floor((u0 + u1) / 2).astype(jnp.int32)
    idx = jnp.arange(n, dtype=jnp.int32)
    at = ((idx == r) & small)[:, None] & (idx == c)[None, :]
    return at & (z_min < depth)


def _projected_rect(tables, lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi, ct, st):
    """Bounding rectangle (pixels) of a box's 8 projected corners, its nearest corner depth, and
    whether it is in front of the camera and narrower than AA_MAX_PIXELS both ways."""
    n = tables.resolution
    scale = n / (2 * tables.tan)
    us, vs, zs = [], [], []
    for lat in (lat_lo, lat_hi):
        for f in (f_lo, f_hi):
            for y in (y_lo, y_hi):
                z = ct * f - st * y  # optical-axis depth
                yc = st * f + ct * y
                zz = jnp.maximum(z, 0.05)
                us.append(lat / zz * scale + n / 2)
                vs.append(n / 2 - yc / zz * scale)
                zs.append(z)
    mn = lambda xs: functools.reduce(jnp.minimum, xs)  # noqa: E731  (scalar chains, not reductions)
    mx = lambda xs: functools.reduce(jnp.maximum, xs)  # noqa: E731
    u0, u1, v0, v1, z_min = mn(us), mx(us), mn(vs), mx(vs), mn(zs)
    small = (z_min > 0.05) & ((u1 - u0) < AA_MAX_PIXELS) & ((v1 - v0) < AA_MAX_PIXELS)
    return u0, u1, v0, v1, z_min, small


def _small_coverage(tables, lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi, ct, st):
    """Separable pixel coverage (rows [H], columns [W]) of a box narrower than AA_MAX_PIXELS.

    The box's 8 corners (camera-aligned coordinates) are projected; the coverage of their
    bounding rectangle is zero unless the box is in front of the camera and small.  Returns also
    the nearest corner depth for the depth test.
    """
    n = tables.resolution
    u0, u1, v0, v1, z_min, small = _projected_rect(tables, lat_lo, lat_hi, f_lo, f_hi, y_lo, y_hi, ct, st)
    cov_r = jnp.where(small, _coverage(v0, v1, n), 0.0)
    return cov_r, _coverage(u0, u1, n), z_min


def _blend(rgbc, px, w):
    """rgbc + w·(px − rgbc) per colour channel, class kept."""
    out = rgbc & jnp.uint32(0xFF000000)
    for s in (0, 8, 16):
        a = ((rgbc >> s) & 255).astype(jnp.float32)
        b = ((px >> s) & 255).astype(jnp.float32)
        out = out | (jnp.floor(a + w * (b - a) + 0.5).astype(jnp.uint32) << s)
    return out
