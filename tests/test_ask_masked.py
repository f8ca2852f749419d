"""experiments.ask_masked: the Ask taken out of the gated Stop's categorical where the teacher is absent."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from experiments.ask_masked import ask_masked
from gtajax.env.core import ASK, STOP
from gtajax.learn.policy import gated_stop_logits


def test_ask_masked_keeps_stop_and_the_navigation_ratios():
    r = np.random.default_rng(0)
    raw = jnp.asarray(r.normal(size=(6, 7)) * 2, jnp.float32)
    logits = gated_stop_logits(raw, jnp.asarray(r.normal(size=6), jnp.float32), 2.0)  # a normalised categorical
    present = np.array([True, False, True, False, False, True])
    p = np.exp(np.asarray(logits, np.float64))
    q = np.exp(np.asarray(ask_masked(logits, jnp.asarray(present)), np.float64))
    np.testing.assert_array_equal(q[present], p[present])  # with the teacher: untouched
    a = ~present
    nav = [i for i in range(7) if i not in (ASK, STOP)]
    # NumPy reference: Stop as before, Ask's probability shared by the rest in proportion
    ref = p[a].copy()
    ref[:, nav] = p[a][:, nav] / p[a][:, nav].sum(1, keepdims=True) * (1 - p[a][:, STOP])[:, None]
    ref[:, ASK] = 0.0
    assert (p[a][:, ASK] > 1e-3).all()  # there was something to take away
    np.testing.assert_allclose(q[a], ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(q.sum(1), 1.0, rtol=1e-5)
