"""Plain-JAX layers: initialisers, dense, patch-matmul convolution.

Parameters are dicts of float32 arrays; every ``*_apply`` is a pure function.

The convolution is "patch-matmul": a k x k convolution with stride k over
non-overlapping patches is ``space_to_depth`` (a reshape + transpose) followed by one
matmul, which XLA's CPU backend differentiates far faster than ``lax.conv_general_dilated``
(docs/choices.md, "Measured reasons"; the frozen encoder's overlapping 3x3 conv, which is never
differentiated in training, is the exception). The flattened patch order is (dy, dx, channel),
the same as an HWIO kernel reshaped to ``[k*k*C_in, C_out]``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

F32 = jnp.float32


# ----------------------------------------------------------------------------- initialisers
def orthogonal(key, shape, gain: float = 1.0, dtype=F32):
    """Orthogonal init (Saxe et al.) for a 2-D ``[fan_in, fan_out]`` matrix, times ``gain``.

    As in PPO implementations (CleanRL, PureJaxRL): gain sqrt(2) for ReLU layers,
    0.01 for the policy head, 1.0 for the value head.
    """
    if len(shape) != 2:
        raise ValueError(f"orthogonal init needs a 2-D shape, got {shape}")
    n_rows, n_cols = shape
    big, small = max(n_rows, n_cols), min(n_rows, n_cols)
    a = jax.random.normal(key, (big, small), F32)
    q, r = jnp.linalg.qr(a)
    # Sign fix makes the distribution uniform over orthogonal matrices.
    q = q * jnp.sign(jnp.diagonal(r))[None, :]
    if n_rows < n_cols:
        q = q.T
    return (gain * q).astype(dtype)


def lecun_normal(key, shape, dtype=F32):
    """Truncation-free LeCun normal: N(0, 1/fan_in), fan_in = prod(shape[:-1])."""
    fan_in = math.prod(shape[:-1])
    return (jax.random.normal(key, shape, F32) / math.sqrt(fan_in)).astype(dtype)


def he_normal(key, shape, dtype=F32):
    """He (Kaiming) normal: N(0, 2/fan_in), fan_in = prod(shape[:-1])."""
    fan_in = math.prod(shape[:-1])
    return (jax.random.normal(key, shape, F32) * math.sqrt(2.0 / fan_in)).astype(dtype)


INITS = {"orthogonal": orthogonal, "lecun": lecun_normal, "he": he_normal}


def _init_matrix(key, shape, init: str, gain: float):
    if init == "orthogonal":
        return orthogonal(key, shape, gain)
    if init not in INITS:
        raise ValueError(f"unknown init {init!r}; allowed: {sorted(INITS)}")
    return INITS[init](key, shape) * gain


# ----------------------------------------------------------------------------- activations
def relu(x):
    return jnp.maximum(x, 0.0)


# ----------------------------------------------------------------------------- dense
def dense_init(key, n_in: int, n_out: int, gain: float = math.sqrt(2.0), init: str = "orthogonal"):
    """``{"w": [n_in, n_out], "b": [n_out]}``; zero bias."""
    return {"w": _init_matrix(key, (n_in, n_out), init, gain), "b": jnp.zeros((n_out,), F32)}


def dense_apply(p, x):
    """``x @ w + b`` over the last axis of ``x``."""
    return x @ p["w"] + p["b"]


# ----------------------------------------------------------------------------- patch-matmul conv
def space_to_depth(x, k: int):
    """``[B, H, W, C] -> [B, H/k, W/k, k*k*C]`` with the patch flattened as (dy, dx, c).

    Works for any dtype: reshape uint8 images *before* converting them to float so the
    transpose moves 1-byte elements and XLA fuses the convert into it.
    """
    b, h, w, c = x.shape
    if h % k or w % k:
        raise ValueError(f"space_to_depth: spatial size {(h, w)} not divisible by patch {k}")
    x = x.reshape(b, h // k, k, w // k, k, c)
    x = x.transpose(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h // k, w // k, k * k * c)


def patch_conv_init(key, k: int, c_in: int, c_out: int, gain: float = math.sqrt(2.0),
                    init: str = "orthogonal"):
    """Params of a k x k / stride-k convolution: ``{"w": [k*k*c_in, c_out], "b": [c_out]}``.

    ``w.reshape(k, k, c_in, c_out)`` is the equivalent HWIO kernel.
    """
    return dense_init(key, k * k * c_in, c_out, gain, init)


def patch_conv_apply(p, x, k: int):
    """k x k convolution with stride k, VALID padding: ``[B,H,W,C] -> [B,H/k,W/k,C_out]``."""
    return space_to_depth(x, k) @ p["w"] + p["b"]
