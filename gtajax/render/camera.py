"""The agent's camera and its discrete poses (docs/design.md §1–2).

Pinhole, square image, 90° field of view, ``CAMERA_HEIGHT`` above the floor.  A pose is a
navigable cell, a yaw index ``0..3`` (yaw = 90°·index; 0 looks along +z, 90° along +x) and a
pitch index ``0..3`` (pitch = −30° + 30°·index, positive looks down; index 1 is level).

Rays are written in the camera-aligned basis ``(right, up, forward)`` of the level camera:
for yaw ``ψ`` the forward axis is ``(sin ψ, 0, cos ψ)`` and right is ``(cos ψ, 0, −sin ψ)``
(AI2-THOR's left-handed convention: facing +z, right is +x).  With pitch ``θ`` the ray through
the pixel at image coordinates ``(u, v)`` (``u`` right, ``v`` up, both in ``[−1, 1]·tan(fov/2)``
at pixel centres) is

    d = u · right + (cos θ + v sin θ) · forward + (v cos θ − sin θ) · up,

which has unit component along the optical axis, so the ray parameter ``t`` of a hit *is* its
planar depth (the depth image holds planar depth in metres, as AI2-THOR's).  Because yaw is a
multiple of 90°, ``right`` and ``forward`` are ± world axes: the lateral ray component depends on
the pixel column only and the vertical/forward ones on the row only, which makes ray–box tests
separable (``gtajax.render.objects``).
"""

from __future__ import annotations

import numpy as np

FOV_DEG = 90.0
NUM_YAWS = 4
NUM_PITCHES = 4
PITCH_DEG = np.array([-30.0, 0.0, 30.0, 60.0])  # index -> degrees (positive looks down)
START_PITCH = 1  # level
POSES_PER_CELL = NUM_YAWS * NUM_PITCHES

# yaw index -> (forward, right) as ± world axes: (axis, sign)
FORWARD_AXIS = np.array([2, 0, 2, 0])
FORWARD_SIGN = np.array([1.0, 1.0, -1.0, -1.0])
RIGHT_AXIS = np.array([0, 2, 0, 2])
RIGHT_SIGN = np.array([1.0, -1.0, -1.0, 1.0])


def check_resolution(resolution) -> int:
    if isinstance(resolution, bool) or not isinstance(resolution, (int, np.integer)) or resolution <= 0:
        raise ValueError(f"resolution must be a positive integer (pixels per side), got {resolution!r}")
    return int(resolution)


def pixel_coords(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(u [W], v [H]): image-plane coordinates of pixel centres; rows top to bottom."""
    h = np.tan(np.radians(FOV_DEG) / 2)
    c = (np.arange(resolution) + 0.5) / resolution * 2 - 1
    return (c * h).astype(np.float32), (-c * h).astype(np.float32)


def row_components(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(forward [P, H], vertical [P, H]) ray components per pitch index and image row."""
    _, v = pixel_coords(resolution)
    th = np.radians(PITCH_DEG)[:, None]
    fwd = np.cos(th) + v[None, :] * np.sin(th)
    up = v[None, :] * np.cos(th) - np.sin(th)
    return fwd.astype(np.float32), up.astype(np.float32)


def ray_directions(resolution: int) -> np.ndarray:
    """float32 [NUM_YAWS, NUM_PITCHES, H·W, 3]: world ray directions (row-major pixels)."""
    u, _ = pixel_coords(resolution)
    fwd, up = row_components(resolution)
    n = resolution
    out = np.zeros((NUM_YAWS, NUM_PITCHES, n, n, 3), np.float32)
    for y in range(NUM_YAWS):
        for p in range(NUM_PITCHES):
            d = np.zeros((n, n, 3), np.float32)
            d[:, :, RIGHT_AXIS[y]] += RIGHT_SIGN[y] * u[None, :]
            d[:, :, FORWARD_AXIS[y]] += FORWARD_SIGN[y] * fwd[p][:, None]
            d[:, :, 1] += up[p][:, None]
            out[y, p] = d
    return out.reshape(NUM_YAWS, NUM_PITCHES, n * n, 3)


def camera_basis(yaw: int, pitch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World (right, up, forward) unit vectors of the camera at a yaw/pitch index."""
    f = np.zeros(3)
    f[FORWARD_AXIS[yaw]] = FORWARD_SIGN[yaw]
    r = np.zeros(3)
    r[RIGHT_AXIS[yaw]] = RIGHT_SIGN[yaw]
    upw = np.array([0.0, 1.0, 0.0])
    th = np.radians(PITCH_DEG[pitch])
    fwd = np.cos(th) * f - np.sin(th) * upw
    up = np.sin(th) * f + np.cos(th) * upw
    return r, up, fwd
