"""The teacher's feedback modes (paper §III-B, §IV-C; docs/design.md §3).

==============  ==============================================  ==================================
mode            an Ask with the teacher present returns         other steps (incl. teacher absent)
==============  ==============================================  ==================================
none            (no Ask action: the Baseline)                   —
segmentation    mask [H, W]: 1 on the target's pixels           zeros
binary          1 if the target is in view, else 0              −1
noisy           the mask scaled and its boundary moved          zeros
language        sentence index/embedding (teacher's sentence)   "The target object is <name>."
==============  ==============================================  ==================================

The noise (evaluation of a segmentation-trained agent) is a pure function of a key: the mask is
scaled about its centre by independent factors in [0.6, 1.0] vertically and horizontally, then its
boundary moves by k ∈ [−5, +5] pixels at 224 px (dilation for k > 0, erosion for k < 0), k
rescaled to the actual resolution and rounded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

FEEDBACK_MODES = ("none", "segmentation", "binary", "noisy", "language")
MASK_MODES = ("segmentation", "noisy")
NOISE_SCALE = (0.6, 1.0)
NOISE_BOUNDARY_PX = 5  # at 224 px
PAPER_RESOLUTION = 224


def check_mode(mode: str) -> str:
    if mode not in FEEDBACK_MODES:
        raise ValueError(f"unknown feedback mode {mode!r}; allowed: {', '.join(FEEDBACK_MODES)}")
    return mode


def answered(asked, teacher_present):
    """The teacher answers this step's Ask (paper §III-B): the action was Ask and a teacher is
    present. The env computes it from the action; the agent from the next observation's previous
    action (the same value: an episode's first observation has no previous action)."""
    return asked & teacher_present


def mask_feedback(target_mask, asked_ok):
    """Segmentation feedback: the target's mask where the teacher answered, zeros otherwise."""
    return (target_mask & asked_ok).astype(jnp.float32)


def binary_feedback(asked_ok, in_view):
    """Binary feedback: 1 / 0 (target in view or not) where the teacher answered, −1 otherwise."""
    return jnp.where(asked_ok, in_view.astype(jnp.float32), -1.0)


def boundary_steps(resolution: int) -> int:
    """Largest |k| at this resolution (at least 1 so the noise always exists)."""
    return max(1, int(round(NOISE_BOUNDARY_PX * resolution / PAPER_RESOLUTION)))


def _dilate(m):
    """3×3 binary dilation (one pixel), zero padding."""
    p = jnp.pad(m, 1)
    h, w = m.shape
    out = m
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out = out | p[dy : dy + h, dx : dx + w]
    return out


def perturb_mask(key, mask):
    """Noisy segmentation of one bool mask [H, W] (see module docstring)."""
    h, w = mask.shape
    k1, k2 = jax.random.split(key)
    sy, sx = jax.random.uniform(k1, (2,), minval=NOISE_SCALE[0], maxval=NOISE_SCALE[1])
    kmax = boundary_steps(h)
    # k uniform in [-5, 5] at 224 px, rescaled and rounded
    k = jnp.round(jax.random.uniform(k2, (), minval=-NOISE_BOUNDARY_PX, maxval=NOISE_BOUNDARY_PX) * h / PAPER_RESOLUTION)
    k = jnp.clip(k, -kmax, kmax).astype(jnp.int32)
    ys = jnp.arange(h, dtype=jnp.float32) + 0.5
    xs = jnp.arange(w, dtype=jnp.float32) + 0.5
    cnt = jnp.maximum(mask.sum(), 1)
    cy = jnp.sum(mask * ys[:, None]) / cnt
    cx = jnp.sum(mask * xs[None, :]) / cnt
    # inverse map: output pixel samples the source at centre + (p - centre) / scale
    src_y = jnp.floor(cy + (ys - cy) / sy).astype(jnp.int32)
    src_x = jnp.floor(cx + (xs - cx) / sx).astype(jnp.int32)
    okay = (src_y[:, None] >= 0) & (src_y[:, None] < h) & (src_x[None, :] >= 0) & (src_x[None, :] < w)
    scaled = okay & mask[jnp.clip(src_y, 0, h - 1)[:, None], jnp.clip(src_x, 0, w - 1)[None, :]]
    # boundary: dilate k times (k > 0) or erode -k times (k < 0); a fixed loop with masks
    grown, shrunk = scaled, scaled
    for i in range(kmax):
        grown = jnp.where(i < k, _dilate(grown), grown)
        shrunk = jnp.where(i < -k, ~_dilate(~shrunk), shrunk)
    return jnp.where(k >= 0, grown, shrunk)
