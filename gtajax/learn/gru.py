"""A GRU cell and a time scan with per-step resets, in plain JAX.

Gate equations (PyTorch's ``nn.GRU`` convention, gates ordered r, z, n)::

    r  = sigmoid(x W_ir + b_ir + h W_hr + b_hr)
    z  = sigmoid(x W_iz + b_iz + h W_hz + b_hz)
    n  = tanh   (x W_in + b_in + r * (h W_hn + b_hn))
    h' = (1 - z) * n + z * h

The weights are fused: ``wi [n_in, 3H]``, ``wh [H, 3H]``, ``bi, bh [3H]``.

Reset convention: ``reset[t] = 1`` marks the first step of an episode (it is the ``done``
flag of the previous step). The hidden state is multiplied by ``1 - reset`` *before* the
cell, so a step with ``reset = 1`` starts from exactly the zero state, as a fresh run would.

For sequences the input projection ``x W_i + b_i`` is done for all T*B rows at once (one
big matmul); only ``h W_h`` stays inside the ``lax.scan``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from gtajax.learn.layers import F32, lecun_normal, orthogonal


def gru_init(key, n_in: int, hidden: int):
    """Input weights LeCun-normal, recurrent weights orthogonal per gate, zero biases."""
    k_i, k_r, k_z, k_n = jax.random.split(key, 4)
    wh = jnp.concatenate([orthogonal(k, (hidden, hidden)) for k in (k_r, k_z, k_n)], axis=1)
    return {
        "wi": lecun_normal(k_i, (n_in, 3 * hidden)),
        "bi": jnp.zeros((3 * hidden,), F32),
        "wh": wh,
        "bh": jnp.zeros((3 * hidden,), F32),
    }


def gru_initial_state(batch: int, hidden: int):
    return jnp.zeros((batch, hidden), F32)


def gru_input_proj(p, x):
    """``x W_i + b_i``: ``[..., n_in] -> [..., 3H]`` (hoisted out of the time loop)."""
    return x @ p["wi"] + p["bi"]


def _gates(wh, bh, xp, h):
    """One GRU step, with the gates: ``(h', r, z, n, hn)`` where ``hn = h W_hn + b_hn``."""
    hid = h.shape[-1]
    hp = h @ wh + bh
    xr, xz, xn = xp[..., :hid], xp[..., hid:2 * hid], xp[..., 2 * hid:]
    hr, hz, hn = hp[..., :hid], hp[..., hid:2 * hid], hp[..., 2 * hid:]
    r = jax.nn.sigmoid(xr + hr)
    z = jax.nn.sigmoid(xz + hz)
    n = jnp.tanh(xn + r * hn)
    return (1.0 - z) * n + z * h, r, z, n, hn


def gru_cell_from_proj(p, xp, h):
    """One GRU step given the projected input ``xp = x W_i + b_i``. Returns ``h'``."""
    return _gates(p["wh"], p["bh"], xp, h)[0]


def _mask_hidden(h, reset):
    if reset is None:
        return h
    keep = 1.0 - jnp.asarray(reset, F32)
    return h * keep[..., None]


def gru_apply(p, x, h, reset=None):
    """One step: ``x [B, n_in]``, ``h [B, H]``, ``reset [B]`` (1 = episode start) -> ``h'``.

    ``h`` is zeroed where ``reset == 1`` before the cell.
    """
    return gru_cell_from_proj(p, gru_input_proj(p, x), _mask_hidden(h, reset))


def gru_scan_reference(p, xps, h0, resets=None):
    """:func:`gru_scan_from_proj` as a plain ``lax.scan`` of :func:`gru_cell_from_proj`,
    differentiated by JAX's own scan transpose (the reference the custom VJP is tested against)."""
    if resets is None:
        resets = jnp.zeros(xps.shape[:2], F32)

    def step(h, inp):
        xp, rs = inp
        h = gru_cell_from_proj(p, xp, _mask_hidden(h, rs))
        return h, h

    h_last, hs = jax.lax.scan(step, h0, (xps, jnp.asarray(resets, F32)))
    return hs, h_last


def gru_scan_from_proj(p, xps, h0, resets=None):
    """Scan over time with pre-projected inputs ``xps [T, B, 3H]``.

    Returns ``(hs [T, B, H], h_T)`` where ``hs[t]`` is the state after step t. Same values as
    :func:`gru_scan_reference`; its gradient is the hand-written backward below.
    """
    if resets is None:
        resets = jnp.zeros(xps.shape[:2], F32)
    return _gru_scan(p["wh"], p["bh"], xps, h0, jnp.asarray(resets, F32))


# The backward of a scan as JAX derives it carries the weight gradient dW_h [H, 3H] through
# every step (a tiny rank-B update per step, latency-bound at the B = 16 rows of a device's
# minibatch). Here the reverse scan carries only dh; dW_h = sum_t h_{t-1}^T dg_t is ONE
# [H, T*B] x [T*B, 3H] matmul after it, and the forward keeps the gates so nothing is recomputed.
@jax.custom_vjp
def _gru_scan(wh, bh, xps, h0, resets):
    return _gru_scan_fwd(wh, bh, xps, h0, resets)[0]


def _gru_scan_fwd(wh, bh, xps, h0, resets):
    def step(h, inp):
        xp, rs = inp
        hm = _mask_hidden(h, rs)
        h, r, z, n, hn = _gates(wh, bh, xp, hm)
        return h, (h, hm, r, z, n, hn)

    h_last, (hs, hm, r, z, n, hn) = jax.lax.scan(step, h0, (xps, resets))
    return (hs, h_last), (wh, hm, r, z, n, hn, resets)


def _gru_scan_bwd(res, cts):
    wh, hm, r, z, n, hn, resets = res
    d_hs, d_last = cts
    whT = wh.T

    def step(dh, inp):
        g_out, hm_t, r_t, z_t, n_t, hn_t, rs = inp
        g = dh + g_out
        dn = g * (1.0 - z_t) * (1.0 - n_t * n_t)
        dz = g * (hm_t - n_t) * z_t * (1.0 - z_t)
        dr = dn * hn_t * r_t * (1.0 - r_t)
        dhp = jnp.concatenate([dr, dz, dn * r_t], axis=-1)
        dhm = g * z_t + dhp @ whT
        return dhm * (1.0 - rs)[:, None], (jnp.concatenate([dr, dz, dn], axis=-1), dhp)

    dh0, (dxps, dhps) = jax.lax.scan(step, d_last, (d_hs, hm, r, z, n, hn, resets), reverse=True)
    t, b, h3 = dhps.shape
    dwh = hm.reshape(t * b, -1).T @ dhps.reshape(t * b, h3)
    dbh = jnp.sum(dhps, axis=(0, 1))
    return dwh, dbh, dxps, dh0, jnp.zeros_like(resets)


_gru_scan.defvjp(_gru_scan_fwd, _gru_scan_bwd)


def gru_scan(p, xs, h0, resets=None):
    """GRU over a sequence: ``xs [T, B, n_in]``, ``h0 [B, H]``, ``resets [T, B]``.

    Returns ``(hs [T, B, H], h_T)``. ``resets[t] = 1`` zeroes the state before step t.
    """
    return gru_scan_from_proj(p, gru_input_proj(p, xs), h0, resets)
