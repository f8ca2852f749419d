"""Flat shading of voxel and object faces, and the packed pixel format.

A pixel's colour and class travel packed in one ``uint32`` (``r | g << 8 | b << 16 | class <<
24``): composing a frame then moves one word per pixel instead of four channels, which is what
keeps XLA from re-running the object chain once per channel (see docs/performance_notes.md).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# Light direction for a simple Lambert term: faces get 0.55 … 1.0 of their colour.
LIGHT = np.array([0.35, 1.0, 0.55]) / np.linalg.norm([0.35, 1.0, 0.55])
AMBIENT = 0.55

# shade[axis, s]: face crossed along ``axis`` by a ray with direction sign s (0: negative, 1: positive);
# the face normal points against the ray.
FACE_SHADE = np.array(
    [[AMBIENT + (1 - AMBIENT) * max(0.0, LIGHT[a] * (1.0 if s == 0 else -1.0)) for s in (0, 1)] for a in range(3)],
    np.float32,
)


def pack(r, g, b, cls):
    """uint32 packing of uint8-ranged channels (jnp or np arrays)."""
    xp = jnp if any(isinstance(x, jnp.ndarray) for x in (r, g, b, cls)) else np
    u = lambda x: xp.asarray(x).astype(xp.uint32)  # noqa: E731
    return u(r) | (u(g) << 8) | (u(b) << 16) | (u(cls) << 24)


def unpack_rgb(packed):
    """uint8 [..., 3] from packed pixels."""
    xp = jnp if isinstance(packed, jnp.ndarray) else np
    p = xp.asarray(packed)
    return xp.stack([p & 255, (p >> 8) & 255, (p >> 16) & 255], axis=-1).astype(xp.uint8)


def unpack_class(packed):
    xp = jnp if isinstance(packed, jnp.ndarray) else np
    return (xp.asarray(packed) >> 24).astype(xp.int32)


def shade_rgb(rgb, factor):
    """Round-to-nearest shaded colour, uint8-ranged int32."""
    xp = jnp if isinstance(rgb, jnp.ndarray) or isinstance(factor, jnp.ndarray) else np
    return xp.clip(xp.floor(xp.asarray(rgb, xp.float32) * factor + 0.5), 0, 255).astype(xp.int32)
