"""An independent, slow, obviously-correct NumPy reference renderer for the tests.

Written from the *documented conventions* only (the docstrings of ``gtajax/render/camera.py``,
``gtajax/world/voxelize.py``, ``gtajax/world/placement.py`` and ``gtajax/render/visibility.py``),
never from the JAX code: everything is float64, loops are plain, nothing is skipped.

1. A voxel raycaster: per-ray Amanatides–Woo DDA (vectorised over rays, one voxel per step),
   giving planar depth (the ray parameter of the hit voxel's entry point — camera rays have a
   unit component along the optical axis), the hit voxel, the axis of the face entered and the
   material → semantic class.
2. Object boxes from a placement (centred on the slot in x/z, bottom on the slot's surface y,
   sizes ``gtajax.world.objects.SIZES``) and a standard slab ray–box test with a depth test.
3. Slot visibility: point ``SLOT_LIFT`` above the slot, inside the frustum, and the segment from
   the camera to it free of occupied voxels (DDA).

"Away from edges" — the precise definition used to exclude pixels whose answer is decided by
float rounding: a ray is **ambiguous** when one of the 8 rays with the origin displaced by
``(±δ, ±δ, ±δ)`` (``δ = EDGE_EPS`` voxel, same direction) hits a *different voxel* (static), a
different object or none (objects), or reaches a different visibility verdict (slots).  Any
voxel edge or box edge that passes within ``δ`` of the ray (perpendicular distance in the plane
across the edge) flips at least one of these displaced rays, so every non-ambiguous ray is at
least ``δ`` from every edge that matters.  Depth ties (an object face within ``DEPTH_TIE`` m of
the static surface or of another object) are ambiguous too.
"""

from __future__ import annotations

import itertools

import numpy as np

from gtajax.world import objects as objects_lib

VOXEL = 0.05
CELL = 0.25
CAMERA_HEIGHT = 1.575
FOV_DEG = 90.0
PITCHES_DEG = (-30.0, 0.0, 30.0, 60.0)
SLOT_LIFT = 0.04
EDGE_EPS = 2e-3  # voxels: displacement of the perturbed rays (see module docstring)
DEPTH_TIE = 1e-4  # metres

_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # [8, 3]


# ----------------------------------------------------------------------------- camera
def camera_position(cell_ij) -> np.ndarray:
    """Local metres of the camera above navigation cell (i, j) (spec.py: centre (i+0.5)·0.25)."""
    i, j = cell_ij
    return np.array([(i + 0.5) * CELL, CAMERA_HEIGHT, (j + 0.5) * CELL], np.float64)


def camera_axes(yaw: int, pitch: int):
    """World (right, up, forward) of the camera; yaw ψ = 90°·index (0: +z, 90°: +x), pitch θ
    = −30° + 30°·index, positive looks down; the level forward is (sin ψ, 0, cos ψ), right is
    (cos ψ, 0, −sin ψ)."""
    psi = np.radians(90.0 * yaw)
    th = np.radians(PITCHES_DEG[pitch])
    f0 = np.array([np.sin(psi), 0.0, np.cos(psi)])
    r = np.array([np.cos(psi), 0.0, -np.sin(psi)])
    upw = np.array([0.0, 1.0, 0.0])
    fwd = np.cos(th) * f0 - np.sin(th) * upw  # pitched optical axis
    up = np.sin(th) * f0 + np.cos(th) * upw
    return np.round(r, 12), np.round(up, 12), np.round(fwd, 12)


def camera_rays(resolution: int, yaw: int, pitch: int) -> np.ndarray:
    """float64 [H·W, 3] (row-major, rows top to bottom): d = u·right + (cosθ + v sinθ)·fwd0 +
    (v cosθ − sinθ)·up, u right and v up at pixel centres in [−1, 1]·tan(fov/2)."""
    n = resolution
    h = np.tan(np.radians(FOV_DEG) / 2)
    c = ((np.arange(n) + 0.5) / n * 2 - 1) * h
    u = c[None, :].repeat(n, 0)  # column → u
    v = -c[:, None].repeat(n, 1)  # row → v (top row looks up)
    psi = np.radians(90.0 * yaw)
    th = np.radians(PITCHES_DEG[pitch])
    f0 = np.round(np.array([np.sin(psi), 0.0, np.cos(psi)]), 12)
    r = np.round(np.array([np.cos(psi), 0.0, -np.sin(psi)]), 12)
    upw = np.array([0.0, 1.0, 0.0])
    d = (u[..., None] * r + (np.cos(th) + v * np.sin(th))[..., None] * f0
         + (v * np.cos(th) - np.sin(th))[..., None] * upw)
    return d.reshape(-1, 3)


# ----------------------------------------------------------------------------- voxel DDA
def dda(grid: np.ndarray, o: np.ndarray, d: np.ndarray, t_stop: float = np.inf):
    """Amanatides–Woo traversal of ``grid`` (nonzero = occupied) for rays ``o + t·d``.

    ``o``, ``d`` float64 [R, 3] in voxel units: voxel (i, j, k) is the cube [i, i+1)×[j, j+1)×
    [k, k+1).  Stops at the first occupied voxel, on leaving the grid, or once the entry ``t``
    exceeds ``t_stop``.  Returns (t [R] entry parameter of the hit voxel or inf, voxel [R, 3]
    (−1 where no hit), axis [R] of the face entered (−1 where the ray starts inside it)).
    """
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    r = len(o)
    dims = np.array(grid.shape)
    idx = np.floor(o).astype(np.int64)
    step = np.sign(d).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(d != 0, 1.0 / np.abs(d), np.inf)
        boundary = np.where(d > 0, idx + 1, idx).astype(np.float64)
        tmax = np.where(d != 0, (boundary - o) / d, np.inf)
    t_entry = np.zeros(r)
    axis = np.full(r, -1, np.int64)
    t_hit = np.full(r, np.inf)
    vox = np.full((r, 3), -1, np.int64)
    ax_hit = np.full(r, -1, np.int64)
    active = np.ones(r, bool)
    rows = np.arange(r)
    for _ in range(int(dims.sum()) + 8):
        if not active.any():
            break
        inside = np.all((idx >= 0) & (idx < dims), axis=1)
        active &= inside & (t_entry <= t_stop)
        c = np.clip(idx, 0, dims - 1)
        occ = grid[c[:, 0], c[:, 1], c[:, 2]] != 0
        hit = active & occ
        t_hit[hit] = t_entry[hit]
        vox[hit] = idx[hit]
        ax_hit[hit] = axis[hit]
        active &= ~hit
        a = np.argmin(tmax, axis=1)
        sel = rows[active]
        aa = a[active]
        t_entry[sel] = tmax[sel, aa]
        axis[sel] = aa
        idx[sel, aa] += step[sel, aa]
        tmax[sel, aa] += inv[sel, aa]
    assert not active.any(), "DDA did not terminate"
    return t_hit, vox, ax_hit


def _to_voxel(kitchen, p):
    vox = kitchen.voxels
    return (np.asarray(p, np.float64) - np.asarray(vox.origin, np.float64)) / vox.voxel


# ----------------------------------------------------------------------------- static frame
def render_static(kitchen, cam, yaw: int, pitch: int, resolution: int, eps: float = EDGE_EPS) -> dict:
    """The static scene from a pose: depth, material, class, voxel, face axis, ambiguity [H, W]."""
    vox = kitchen.voxels
    n = resolution
    d = camera_rays(n, yaw, pitch)
    o = np.broadcast_to(_to_voxel(kitchen, cam), d.shape)
    dv = d / vox.voxel
    t, vidx, ax = dda(vox.grid, o, dv)
    # perturbed rays: origin displaced by (±eps, ±eps, ±eps) voxels
    amb = np.zeros(len(d), bool)
    face_amb = np.zeros(len(d), bool)
    for off in _CORNERS * eps:
        _, v2, a2 = dda(vox.grid, o + off, dv)
        amb |= np.any(v2 != vidx, axis=1)
        face_amb |= a2 != ax  # same voxel entered through another face (a box edge): shading tie
    hit = np.isfinite(t)
    mat = np.where(hit, vox.grid[np.clip(vidx[:, 0], 0, None), np.clip(vidx[:, 1], 0, None),
                                 np.clip(vidx[:, 2], 0, None)], 0)
    cls = np.where(mat > 0, np.asarray(vox.class_id)[mat], -1)
    hitp = np.asarray(cam, np.float64) + np.where(hit, t, 0.0)[:, None] * d
    sh = lambda a: a.reshape(n, n)  # noqa: E731
    return {
        "depth": sh(t), "material": sh(mat), "classes": sh(cls), "axis": sh(ax),
        "voxel": vidx.reshape(n, n, 3), "ambiguous": sh(amb | ~hit), "face_ambiguous": sh(amb | face_amb | ~hit),
        "dirs": d.reshape(n, n, 3),
        "hit_point": hitp.reshape(n, n, 3),
    }


def expected_static_rgb(kitchen, ref: dict, face_shade: np.ndarray, checker: float = 0.5,
                        darken: float = 0.9, floor_class: int = 0):
    """Flat-shaded colour of each static pixel from the documented rule: material colour ×
    face_shade[axis entered, direction sign along it > 0], floor darkened on odd checker tiles.
    Returns (rgb int [H, W, 3], unsure bool [H, W] — pixels on a checker border or
    whose face is ambiguous: a displaced ray enters the same voxel through another face)."""
    vox = kitchen.voxels
    ax = ref["axis"]
    d = ref["dirs"]
    axc = np.clip(ax, 0, 2)
    sign = (np.take_along_axis(d, axc[..., None], axis=-1)[..., 0] > 0).astype(int)
    shade = face_shade[axc, sign].astype(np.float64)
    hp = ref["hit_point"]
    tile = np.floor(hp[..., 0] / checker) + np.floor(hp[..., 2] / checker)
    is_floor = ref["classes"] == floor_class
    shade = np.where(is_floor & (tile % 2 == 1), shade * darken, shade)
    frac = np.minimum(np.abs(hp[..., [0, 2]] / checker - np.round(hp[..., [0, 2]] / checker)), 1.0)
    unsure = is_floor & np.any(frac * checker < 1e-4, axis=-1)
    base = np.asarray(vox.rgb, np.float64)[ref["material"]]
    rgb = np.clip(np.floor(base * shade[..., None] + 0.5), 0, 255).astype(int)
    return rgb, unsure | (ax < 0) | ref["face_ambiguous"]


# ----------------------------------------------------------------------------- objects
def object_boxes(slot_points: np.ndarray, slot_index) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) float64 [7, 3]: category c's box centred on its slot in x and z, bottom on the
    slot's surface y, extents ``SIZES[c]``."""
    p = np.asarray(slot_points, np.float64)[np.asarray(slot_index)]
    size = np.asarray(objects_lib.SIZES, np.float64)
    lo = np.stack([p[:, 0] - size[:, 0] / 2, p[:, 1], p[:, 2] - size[:, 2] / 2], 1)
    hi = np.stack([p[:, 0] + size[:, 0] / 2, p[:, 1] + size[:, 1], p[:, 2] + size[:, 2] / 2], 1)
    return lo, hi


def ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Slab test: entry t [R] of rays o + t·d into box [lo, hi] (inf on a miss or t ≤ 0)."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    par = d == 0  # parallel to a slab: inside it or never
    inside = (o >= lo) & (o <= hi)
    near_a = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    far_a = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    near = near_a.max(axis=-1)
    far = far_a.min(axis=-1)
    return np.where((near <= far) & (near > 0), near, np.inf)


def render_frame(kitchen, cam, yaw: int, pitch: int, resolution: int, lo=None, hi=None,
                 eps: float = EDGE_EPS) -> dict:
    """Static scene plus object boxes (class ``OBJECT_CLASS_IDS[o]``) by depth test."""
    ref = render_static(kitchen, cam, yaw, pitch, resolution, eps)
    if lo is None:
        ref["owner"] = np.full((resolution, resolution), -1)
        return ref
    n = resolution
    d = ref["dirs"].reshape(-1, 3)
    cam = np.asarray(cam, np.float64)
    o = np.broadcast_to(cam, d.shape)

    def nearest(origin):
        ts = np.stack([ray_box(origin, d, lo[k], hi[k]) for k in range(len(lo))], 1)  # [R, O]
        return ts

    ts = nearest(o)
    amb = ref["ambiguous"].reshape(-1).copy()
    static = ref["depth"].reshape(-1)
    best = ts.min(axis=1)
    owner = np.where(best < static, ts.argmin(axis=1), -1)
    for off in _CORNERS * eps * VOXEL:
        t2 = nearest(o + off)
        b2 = t2.min(axis=1)
        amb |= np.where(b2 < static, t2.argmin(axis=1), -1) != owner
    # depth ties: an object face within DEPTH_TIE of the static surface or of another object
    srt = np.sort(ts, axis=1)
    amb |= np.abs(best - static) < DEPTH_TIE
    amb |= np.isfinite(srt[:, 1]) & (srt[:, 1] - np.where(np.isfinite(srt[:, 0]), srt[:, 0], 0.0) < DEPTH_TIE)
    cls = ref["classes"].reshape(-1).copy()
    depth = static.copy()
    obj_cls = np.asarray(objects_lib.OBJECT_CLASS_IDS)
    m = owner >= 0
    cls[m] = obj_cls[owner[m]]
    depth[m] = best[m]
    ref = dict(ref)
    ref.update(classes=cls.reshape(n, n), depth=depth.reshape(n, n), owner=owner.reshape(n, n),
               ambiguous=amb.reshape(n, n))
    return ref


# ----------------------------------------------------------------------------- slots
def _frustum(rel: np.ndarray, yaw: int, pitch: int, tol: float = 1e-6):
    """(inside, borderline) for points rel = point − camera [..., 3]."""
    r, up, f = camera_axes(yaw, pitch)
    tan = np.tan(np.radians(FOV_DEG) / 2)
    zf = rel @ f
    x = np.abs(rel @ r)
    y = np.abs(rel @ up)
    inside = (zf > 1e-6) & (x <= tan * zf) & (y <= tan * zf)
    border = (np.abs(x - tan * zf) < tol) | (np.abs(y - tan * zf) < tol) | (np.abs(zf) < tol)
    return inside, border


def segment_free(kitchen, cams: np.ndarray, points: np.ndarray, eps: float = EDGE_EPS):
    """(free [C, S], ambiguous [C, S]): no occupied voxel is entered on the way cam → point."""
    c, s = len(cams), len(points)
    oc = _to_voxel(kitchen, cams)[:, None, :].repeat(s, 1).reshape(-1, 3)
    dp = (_to_voxel(kitchen, points)[None, :, :] - _to_voxel(kitchen, cams)[:, None, :]).reshape(-1, 3)
    grid = kitchen.voxels.grid
    t, _, _ = dda(grid, oc, dp, t_stop=1.0)
    free = ~(t < 1.0)
    amb = np.zeros_like(free)
    for off in _CORNERS * eps:
        t2, _, _ = dda(grid, oc + off, dp, t_stop=1.0)
        amb |= ~(t2 < 1.0) != free
    return free.reshape(c, s), amb.reshape(c, s)


def slot_visibility(kitchen, cams: np.ndarray, slot_points: np.ndarray, eps: float = EDGE_EPS):
    """(visible [C, 16, S], ambiguous [C, 16, S]) for poses yaw·4 + pitch of each camera."""
    pts = np.asarray(slot_points, np.float64) + np.array([0.0, SLOT_LIFT, 0.0])
    cams = np.asarray(cams, np.float64)
    free, amb_o = segment_free(kitchen, cams, pts, eps)
    rel = pts[None, :, :] - cams[:, None, :]
    vis = np.zeros((len(cams), 16, len(pts)), bool)
    amb = np.zeros_like(vis)
    for yaw in range(4):
        for pitch in range(4):
            inside, border = _frustum(rel, yaw, pitch)
            vis[:, yaw * 4 + pitch] = inside & free
            amb[:, yaw * 4 + pitch] = border | (inside & amb_o)
    return vis, amb
