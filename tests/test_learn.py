"""Tests of the plain-JAX learning blocks: layers, GRU, categorical, Adam, GAE/PPO, policy.

References are independent: NumPy hand computations, slow Python loops, and
``lax.conv_general_dilated`` for the patch-matmul convolution.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gtajax.learn import distributions as dist
from gtajax.learn import gru as gru_lib
from gtajax.learn import layers
from gtajax.learn.adam import (adam_init, adam_update, clip_by_global_norm, global_norm,
                               linear_schedule)
from gtajax.learn.perception import PerceptionConfig, init_perception
from gtajax.learn.policy import PolicyConfig, apply_policy, apply_policy_seq, init_policy, initial_hidden
from gtajax.learn.ppo import PPOLossConfig, gae, make_ppo_loss, ppo_loss_from_outputs
from gtajax.world.objects import NUM_CATEGORIES

RNG = np.random.default_rng(0)


# ----------------------------------------------------------------------------- layers
def test_dense_and_relu_hand_values():
    p = {"w": jnp.array([[1.0, -2.0], [0.5, 3.0]]), "b": jnp.array([0.25, -1.0])}
    x = jnp.array([[2.0, 4.0]])
    # [2*1 + 4*0.5 + 0.25, 2*-2 + 4*3 - 1] = [4.25, 7]
    np.testing.assert_allclose(layers.dense_apply(p, x), [[4.25, 7.0]])
    np.testing.assert_allclose(layers.relu(jnp.array([-1.0, 0.0, 2.5])), [0.0, 0.0, 2.5])


def test_dense_init_shapes_and_zero_bias():
    p = layers.dense_init(jax.random.PRNGKey(0), 5, 3)
    assert p["w"].shape == (5, 3) and p["b"].shape == (3,)
    assert p["w"].dtype == jnp.float32
    assert np.all(np.asarray(p["b"]) == 0)


@pytest.mark.parametrize("shape", [(6, 4), (4, 6), (5, 5)])
def test_orthogonal_gain(shape):
    gain = 1.7
    w = np.asarray(layers.orthogonal(jax.random.PRNGKey(1), shape, gain))
    small = min(shape)
    gram = w.T @ w if shape[0] >= shape[1] else w @ w.T
    np.testing.assert_allclose(gram, gain ** 2 * np.eye(small), atol=1e-5)


def test_lecun_and_he_scale():
    w = np.asarray(layers.lecun_normal(jax.random.PRNGKey(2), (400, 300)))
    h = np.asarray(layers.he_normal(jax.random.PRNGKey(3), (400, 300)))
    assert abs(w.std() - np.sqrt(1 / 400)) < 0.05 * np.sqrt(1 / 400)
    assert abs(h.std() - np.sqrt(2 / 400)) < 0.05 * np.sqrt(2 / 400)


def test_space_to_depth_order():
    x = np.arange(2 * 4 * 4 * 3).reshape(2, 4, 4, 3)
    y = np.asarray(layers.space_to_depth(jnp.asarray(x), 2))
    assert y.shape == (2, 2, 2, 12)
    # patch (i=1, j=0) of image 1, entry (dy=1, dx=1, c=2)
    assert y[1, 1, 0, (1 * 2 + 1) * 3 + 2] == x[1, 3, 1, 2]


@pytest.mark.parametrize("k,c_in,c_out,hw", [(4, 4, 16, 16), (2, 16, 32, 8), (3, 2, 5, 9)])
def test_patch_conv_equals_lax_conv(k, c_in, c_out, hw):
    key = jax.random.PRNGKey(k)
    p = layers.patch_conv_init(key, k, c_in, c_out)
    p["b"] = jnp.asarray(RNG.normal(size=c_out), jnp.float32)
    x = jnp.asarray(RNG.normal(size=(3, hw, hw, c_in)), jnp.float32)
    ours = layers.patch_conv_apply(p, x, k)
    kernel = p["w"].reshape(k, k, c_in, c_out)
    ref = jax.lax.conv_general_dilated(x, kernel, window_strides=(k, k), padding="VALID",
                                       dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                       precision=jax.lax.Precision.HIGHEST) + p["b"]
    assert ours.shape == (3, hw // k, hw // k, c_out)
    np.testing.assert_allclose(ours, ref, atol=1e-4, rtol=1e-4)


# ----------------------------------------------------------------------------- distributions
def _np_log_softmax(z):
    z = z - z.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def test_categorical_log_prob_entropy_vs_numpy():
    logits = RNG.normal(size=(5, 6)).astype(np.float32) * 2
    acts = RNG.integers(0, 6, size=5)
    lp = _np_log_softmax(logits.astype(np.float64))
    np.testing.assert_allclose(dist.log_prob(jnp.asarray(logits), jnp.asarray(acts)),
                               lp[np.arange(5), acts], atol=1e-5)
    np.testing.assert_allclose(dist.entropy(jnp.asarray(logits)),
                               -(np.exp(lp) * lp).sum(-1), atol=1e-5)


def test_categorical_masking():
    logits = RNG.normal(size=(4, 7)).astype(np.float32)
    mask = np.ones((4, 7), bool)
    mask[:, 6] = False
    mask[1, :3] = False
    lp_ref = _np_log_softmax(np.where(mask, logits, -np.inf).astype(np.float64))
    p_ref = np.exp(lp_ref)
    ent_ref = -np.where(mask, p_ref * np.where(mask, lp_ref, 0), 0).sum(-1)
    acts = np.array([0, 4, 2, 5])
    np.testing.assert_allclose(dist.log_prob(jnp.asarray(logits), jnp.asarray(acts), mask),
                               lp_ref[np.arange(4), acts], atol=1e-5)
    ent = dist.entropy(jnp.asarray(logits), mask)
    np.testing.assert_allclose(ent, ent_ref, atol=1e-5)
    # gradients through masked entropy are finite
    g = jax.grad(lambda z: dist.entropy(z, mask).sum())(jnp.asarray(logits))
    assert np.all(np.isfinite(np.asarray(g)))
    # samples never pick a masked action; mode respects the mask
    s = np.asarray(dist.sample(jax.random.PRNGKey(0), jnp.tile(jnp.asarray(logits), (500, 1)),
                               np.tile(mask, (500, 1))))
    assert np.all(np.tile(mask, (500, 1))[np.arange(2000), s])
    assert np.all(mask[np.arange(4), np.asarray(dist.mode(jnp.asarray(logits), mask))])


def test_categorical_sample_frequencies():
    logits = jnp.log(jnp.array([0.1, 0.2, 0.7]))
    s = np.asarray(dist.sample(jax.random.PRNGKey(3), jnp.tile(logits, (20000, 1))))
    freq = np.bincount(s, minlength=3) / s.size
    np.testing.assert_allclose(freq, [0.1, 0.2, 0.7], atol=0.015)
    assert s.dtype == np.int32


# ----------------------------------------------------------------------------- Adam
def _np_adam(params, grads_seq, lr, b1=0.9, b2=0.999, eps=1e-5):
    p = params.astype(np.float64).copy()
    m = np.zeros_like(p)
    v = np.zeros_like(p)
    for t, g in enumerate(grads_seq, start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mhat = m / (1 - b1 ** t)
        vhat = v / (1 - b2 ** t)
        p = p - lr * mhat / (np.sqrt(vhat) + eps)
    return p


def test_adam_two_steps_vs_numpy():
    p0 = RNG.normal(size=(3, 2)).astype(np.float32)
    g1 = RNG.normal(size=(3, 2)).astype(np.float32)
    g2 = RNG.normal(size=(3, 2)).astype(np.float32) * 0.1
    params = {"a": jnp.asarray(p0), "b": {"c": jnp.asarray(p0[0])}}
    state = adam_init(params)
    lr = 1e-2
    p1, state = adam_update({"a": jnp.asarray(g1), "b": {"c": jnp.asarray(g1[0])}}, state, params, lr)
    # step 1 with bias correction: update = lr * g/(|g| + eps) ~ lr * sign(g)
    np.testing.assert_allclose(p1["a"], _np_adam(p0, [g1], lr), atol=1e-6)
    np.testing.assert_allclose(p1["b"]["c"], _np_adam(p0[0], [g1[0]], lr), atol=1e-6)
    p2, state = adam_update({"a": jnp.asarray(g2), "b": {"c": jnp.asarray(g2[0])}}, state, p1, lr)
    np.testing.assert_allclose(p2["a"], _np_adam(p0, [g1, g2], lr), atol=1e-6)
    assert int(state["count"]) == 2


def test_linear_schedule():
    sched = linear_schedule(3e-4, 100)
    np.testing.assert_allclose(sched(0), 3e-4)
    np.testing.assert_allclose(sched(50), 1.5e-4, rtol=1e-6)
    np.testing.assert_allclose(sched(100), 0.0, atol=1e-12)
    np.testing.assert_allclose(sched(150), 0.0, atol=1e-12)
    np.testing.assert_allclose(linear_schedule(1.0, 4, end_lr=0.2)(1), 0.8, rtol=1e-6)
    with pytest.raises(ValueError):
        linear_schedule(1.0, 0)


def test_clip_by_global_norm():
    g = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([[4.0]])}  # norm 5
    np.testing.assert_allclose(global_norm(g), 5.0)
    c, n = clip_by_global_norm(g, 0.5)
    np.testing.assert_allclose(n, 5.0)
    np.testing.assert_allclose(c["a"], [0.3, 0.0], rtol=1e-6)
    np.testing.assert_allclose(c["b"], [[0.4]], rtol=1e-6)
    np.testing.assert_allclose(global_norm(c), 0.5, rtol=1e-6)
    small, _ = clip_by_global_norm({"a": jnp.array([0.1, 0.2])}, 0.5)
    np.testing.assert_allclose(small["a"], [0.1, 0.2])  # untouched below the limit


# ----------------------------------------------------------------------------- GAE / PPO
def _slow_gae(r, v, d, last_v, gamma, lam):
    t_len, b = r.shape
    adv = np.zeros((t_len, b))
    for j in range(b):
        running = 0.0
        for t in reversed(range(t_len)):
            nv = last_v[j] if t == t_len - 1 else v[t + 1, j]
            nonterm = 1.0 - d[t, j]
            delta = r[t, j] + gamma * nv * nonterm - v[t, j]
            running = delta + gamma * lam * nonterm * running
            adv[t, j] = running
    return adv, adv + v


def test_gae_vs_python_loop():
    t_len, b = 9, 4
    r = RNG.normal(size=(t_len, b))
    v = RNG.normal(size=(t_len, b))
    d = np.zeros((t_len, b))
    d[2, 0] = d[5, 0] = d[8, 1] = d[0, 2] = 1.0  # dones in the middle and at the end
    last_v = RNG.normal(size=b)
    adv, ret = gae(jnp.asarray(r, jnp.float32), jnp.asarray(v, jnp.float32), jnp.asarray(d),
                   jnp.asarray(last_v, jnp.float32), 0.99, 0.95)
    adv_ref, ret_ref = _slow_gae(r, v, d, last_v, 0.99, 0.95)
    np.testing.assert_allclose(adv, adv_ref, atol=1e-5)
    np.testing.assert_allclose(ret, ret_ref, atol=1e-5)
    # with a done at t, advantage at t does not see anything after t
    np.testing.assert_allclose(adv[2, 0], r[2, 0] - v[2, 0], atol=1e-6)


def _np_ppo(logits, values, batch, clip=0.1, vclip=0.1, vf=0.5, ent=0.01, norm_adv=True):
    lp_all = _np_log_softmax(logits.astype(np.float64))
    n = np.arange(len(values))
    logp = lp_all[n, batch["actions"]]
    entropy = -(np.exp(lp_all) * lp_all).sum(-1).mean()
    adv = batch["advantages"]
    if norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = np.exp(logp - batch["old_log_probs"])
    pg = -np.minimum(ratio * adv, np.clip(ratio, 1 - clip, 1 + clip) * adv).mean()
    vc = batch["old_values"] + np.clip(values - batch["old_values"], -vclip, vclip)
    vl = 0.5 * np.maximum((values - batch["returns"]) ** 2, (vc - batch["returns"]) ** 2).mean()
    kl = ((ratio - 1) - np.log(ratio)).mean()
    cf = (np.abs(ratio - 1) > clip).mean()
    return pg + vf * vl - ent * entropy, dict(policy_loss=pg, value_loss=vl, entropy=entropy,
                                              approx_kl=kl, clip_frac=cf)


def test_ppo_loss_vs_numpy():
    n, a = 6, 4
    logits = RNG.normal(size=(n, a)).astype(np.float32)
    values = RNG.normal(size=n).astype(np.float32)
    actions = np.array([0, 1, 2, 3, 1, 0])
    true_lp = _np_log_softmax(logits.astype(np.float64))[np.arange(n), actions]
    batch = {
        "actions": actions,
        # old log-probs off by up to +-0.3 so some ratios are clipped on both sides
        "old_log_probs": (true_lp + np.array([0.3, -0.3, 0.05, -0.02, 0.2, -0.15])).astype(np.float32),
        "old_values": (values + np.array([0.5, -0.02, 0.3, -0.4, 0.0, 0.05])).astype(np.float32),
        "advantages": RNG.normal(size=n).astype(np.float32),
        "returns": RNG.normal(size=n).astype(np.float32),
    }
    loss, aux = ppo_loss_from_outputs(jnp.asarray(logits), jnp.asarray(values),
                                      {k: jnp.asarray(v) for k, v in batch.items()},
                                      PPOLossConfig())
    ref_loss, ref_aux = _np_ppo(logits, values, batch)
    np.testing.assert_allclose(loss, ref_loss, rtol=1e-5, atol=1e-6)
    for k, v in ref_aux.items():
        np.testing.assert_allclose(aux[k], v, rtol=1e-4, atol=1e-6, err_msg=k)
    assert 0 < float(aux["clip_frac"]) < 1


def test_weighted_ppo_loss_equals_repeated_samples():
    """``valid`` weights: a sample of weight 3 counts as the same sample three times in a plain
    average."""
    n, a = 6, 4
    w = np.array([1, 3, 1, 3, 3, 1])
    logits = RNG.normal(size=(n, a)).astype(np.float32)
    values = RNG.normal(size=n).astype(np.float32)
    batch = {"actions": np.array([0, 1, 2, 3, 1, 0]),
             "old_log_probs": (_np_log_softmax(logits.astype(np.float64))[np.arange(n), [0, 1, 2, 3, 1, 0]]
                               + RNG.uniform(-0.3, 0.3, n)).astype(np.float32),
             "old_values": (values + RNG.uniform(-0.4, 0.4, n)).astype(np.float32),
             "advantages": RNG.normal(size=n).astype(np.float32),
             "returns": RNG.normal(size=n).astype(np.float32)}
    loss, aux = ppo_loss_from_outputs(jnp.asarray(logits), jnp.asarray(values),
                                      dict({k: jnp.asarray(v) for k, v in batch.items()}, valid=jnp.asarray(w, jnp.float32)),
                                      PPOLossConfig(normalize_advantages=False))
    rep = np.repeat(np.arange(n), w)
    ref_loss, ref_aux = _np_ppo(logits[rep], values[rep], {k: v[rep] for k, v in batch.items()}, norm_adv=False)
    np.testing.assert_allclose(loss, ref_loss, rtol=1e-5, atol=1e-6)
    for k, v in ref_aux.items():
        np.testing.assert_allclose(aux[k], v, rtol=1e-4, atol=1e-6, err_msg=k)
    plain, _ = ppo_loss_from_outputs(jnp.asarray(logits), jnp.asarray(values),
                                     {k: jnp.asarray(v) for k, v in batch.items()}, PPOLossConfig(normalize_advantages=False))
    assert abs(float(plain) - float(loss)) > 1e-3  # the weights matter


# ----------------------------------------------------------------------------- GRU
def _np_gru(p, x, h):
    p = {k: np.asarray(v, np.float64) for k, v in p.items()}
    hid = h.shape[-1]
    sig = lambda z: 1 / (1 + np.exp(-z))  # noqa: E731
    xi = x @ p["wi"] + p["bi"]
    hh = h @ p["wh"] + p["bh"]
    r = sig(xi[:, :hid] + hh[:, :hid])
    z = sig(xi[:, hid:2 * hid] + hh[:, hid:2 * hid])
    n = np.tanh(xi[:, 2 * hid:] + r * hh[:, 2 * hid:])
    return (1 - z) * n + z * h


@pytest.fixture(scope="module")
def tiny_gru():
    p = gru_lib.gru_init(jax.random.PRNGKey(5), 3, 4)
    p["bi"] = jnp.asarray(RNG.normal(size=12) * 0.3, jnp.float32)
    p["bh"] = jnp.asarray(RNG.normal(size=12) * 0.3, jnp.float32)
    return p


def test_gru_cell_vs_numpy(tiny_gru):
    x = RNG.normal(size=(2, 3)).astype(np.float32)
    h = RNG.normal(size=(2, 4)).astype(np.float32) * 0.5
    np.testing.assert_allclose(gru_lib.gru_apply(tiny_gru, jnp.asarray(x), jnp.asarray(h)),
                               _np_gru(tiny_gru, x, h), atol=1e-5)


def test_gru_finite_difference_gradient(tiny_gru):
    """JAX's gradient of a loss over a reset-containing scan vs central differences of an
    independent float64 NumPy implementation, along random directions."""
    xs = RNG.normal(size=(5, 2, 3))
    h0 = RNG.normal(size=(2, 4)) * 0.5
    resets = np.zeros((5, 2))
    resets[2, 1] = 1.0
    tgt = RNG.normal(size=(5, 2, 4))

    def f_jax(p):
        hs, _ = gru_lib.gru_scan(p, jnp.asarray(xs, jnp.float32), jnp.asarray(h0, jnp.float32),
                                 jnp.asarray(resets, jnp.float32))
        return jnp.sum(jnp.square(hs - jnp.asarray(tgt, jnp.float32)))

    def f_np(p):
        h, total = h0, 0.0
        for t in range(5):
            h = _np_gru(p, xs[t], h * (1 - resets[t])[:, None])
            total += np.sum((h - tgt[t]) ** 2)
        return total

    g = jax.grad(f_jax)(tiny_gru)
    p64 = {k: np.asarray(v, np.float64) for k, v in tiny_gru.items()}
    r = np.random.default_rng(11)
    for _ in range(4):
        d = {k: r.normal(size=v.shape) for k, v in p64.items()}
        eps = 1e-5
        fd = (f_np({k: p64[k] + eps * d[k] for k in p64})
              - f_np({k: p64[k] - eps * d[k] for k in p64})) / (2 * eps)
        an = sum(float(np.sum(np.asarray(g[k], np.float64) * d[k])) for k in p64)
        assert abs(fd - an) <= 1e-4 * max(1.0, abs(fd)), (fd, an)


def test_gru_custom_vjp_equals_scan_autodiff(tiny_gru):
    """The hand-written backward of the GRU scan (dW_h as one matmul after the reverse scan)
    gives JAX's own scan gradient: for the weights, the inputs, h0, through resets, with
    cotangents on both the sequence and the final state."""
    t_len, b = 6, 5
    xs = jnp.asarray(RNG.normal(size=(t_len, b, 3)), jnp.float32)
    h0 = jnp.asarray(RNG.normal(size=(b, 4)), jnp.float32)
    resets = jnp.asarray(RNG.random((t_len, b)) < 0.3, jnp.float32)
    w_seq = jnp.asarray(RNG.normal(size=(t_len, b, 4)), jnp.float32)
    w_last = jnp.asarray(RNG.normal(size=(b, 4)), jnp.float32)

    def loss(scan):
        def f(p, xs, h0):
            hs, h_last = scan(p, gru_lib.gru_input_proj(p, xs), h0, resets)
            return jnp.sum(jnp.sin(hs) * w_seq) + jnp.sum(jnp.square(h_last) * w_last)
        return f

    ours = jax.grad(loss(gru_lib.gru_scan_from_proj), argnums=(0, 1, 2))(tiny_gru, xs, h0)
    ref = jax.grad(loss(gru_lib.gru_scan_reference), argnums=(0, 1, 2))(tiny_gru, xs, h0)
    for a, r in zip(jax.tree.leaves(ours), jax.tree.leaves(ref)):
        np.testing.assert_allclose(a, r, rtol=1e-5, atol=1e-6)
    assert float(jnp.max(jnp.abs(ours[2]))) > 0  # h0 matters where no reset came first
    hs, h_last = gru_lib.gru_scan_from_proj(tiny_gru, gru_lib.gru_input_proj(tiny_gru, xs), h0, resets)
    hs_r, h_last_r = gru_lib.gru_scan_reference(tiny_gru, gru_lib.gru_input_proj(tiny_gru, xs), h0, resets)
    np.testing.assert_allclose(hs, hs_r, atol=1e-6)
    np.testing.assert_allclose(h_last, h_last_r, atol=1e-6)


def test_gru_reset_equals_fresh_start(tiny_gru):
    t_len, b = 7, 3
    xs = jnp.asarray(RNG.normal(size=(t_len, b, 3)), jnp.float32)
    h0 = jnp.asarray(RNG.normal(size=(b, 4)), jnp.float32)
    resets = np.zeros((t_len, b), np.float32)
    resets[3, 0] = 1.0
    resets[0, 1] = 1.0
    hs, h_last = gru_lib.gru_scan(tiny_gru, xs, h0, jnp.asarray(resets))
    # env 0: from step 3 equal to a fresh run from zeros over xs[3:]
    fresh, _ = gru_lib.gru_scan(tiny_gru, xs[3:, :1], jnp.zeros((1, 4)))
    np.testing.assert_allclose(hs[3:, :1], fresh, atol=1e-6)
    # ... and before step 3 it differs from a zero start (the state was carried)
    no_reset, _ = gru_lib.gru_scan(tiny_gru, xs, h0)
    np.testing.assert_allclose(hs[:3, 0], no_reset[:3, 0], atol=1e-6)
    assert not np.allclose(hs[3:, 0], no_reset[3:, 0], atol=1e-4)
    # env 1: reset at step 0 ignores h0 entirely
    fresh1, _ = gru_lib.gru_scan(tiny_gru, xs[:, 1:2], jnp.zeros((1, 4)))
    np.testing.assert_allclose(hs[:, 1:2], fresh1, atol=1e-6)
    # env 2: never reset == no-reset run
    np.testing.assert_allclose(hs[:, 2], no_reset[:, 2], atol=1e-6)
    np.testing.assert_allclose(h_last, hs[-1])
    # the single-step apply with reset matches
    step = gru_lib.gru_apply(tiny_gru, xs[3], hs[2], jnp.asarray(resets[3]))
    np.testing.assert_allclose(step, hs[3], atol=1e-6)


# ----------------------------------------------------------------------------- policy
# 8 px frames through a random stand-in for the frozen encoder (2x2 map of 5 features), merged
# to 1x1: every input the policy reads, at a size that compiles in seconds.
TINY = PolicyConfig(image_size=8, encoder_dense=16, embedding_dim=10, target_proj=5, feedback_proj=3,
                    gru_size=8, backbone=(12, 12), num_actions=7, use_mask=True, perception_merge=4,
                    target_presence=True, use_feedback_scalar=True, use_feedback_embedding=True)
TINY_PERCEPTION = PerceptionConfig(image_size=8, channels=(3, 4, 5))


def _packed(r, lead, s):
    """Random packed frames (render/packed.py): RGB565 | depth mm << 16 | target bit << 31."""
    depth_mm = r.integers(0, 8000, size=lead + (s, s), dtype=np.uint32)
    px = r.integers(0, 1 << 16, size=lead + (s, s), dtype=np.uint32) | (depth_mm << 16)
    return jnp.asarray(px | ((r.uniform(size=lead + (s, s)) > 0.7).astype(np.uint32) << 31))


def _obs(cfg, lead, seed=0):
    r = np.random.default_rng(seed)
    return {
        "pixels": _packed(r, lead, cfg.image_size),
        "mask_gate": jnp.asarray(r.uniform(size=lead) > 0.3),
        "target_index": jnp.asarray(r.integers(0, NUM_CATEGORIES, size=lead), jnp.int32),
        "target_rows": jnp.asarray(r.normal(size=(NUM_CATEGORIES, cfg.embedding_dim)), jnp.float32),
        "teacher_present": jnp.asarray(r.uniform(size=lead) > 0.5),
        "prev_action": jnp.asarray(r.integers(-1, cfg.num_actions, size=lead), jnp.int32),
        "feedback_scalar": jnp.asarray(r.integers(-1, 2, size=lead), jnp.float32),
        "feedback_embedding": jnp.asarray(r.normal(size=lead + (cfg.embedding_dim,)), jnp.float32),
    }


def _tiny_params(cfg):
    pp = init_perception(jax.random.PRNGKey(3), TINY_PERCEPTION)
    pp = jax.tree.map(lambda x: x + 0.05, pp)  # non-zero biases: every feature and presence alive
    return jax.jit(init_policy, static_argnums=1)(jax.random.PRNGKey(0), cfg, pp)


@pytest.fixture(scope="module")
def tiny_policy():
    return _tiny_params(TINY)


@pytest.fixture(scope="module")
def jit_step():
    return jax.jit(apply_policy, static_argnums=1)


@pytest.fixture(scope="module")
def jit_seq():
    return jax.jit(apply_policy_seq, static_argnums=1)


def test_policy_config_defaults_and_errors():
    cfg = PolicyConfig()
    assert cfg.image_size == 32 and cfg.gru_size == 128 and cfg.backbone == (256, 256)
    assert cfg.encoder_grid == 4 and cfg.encoder_out == 4 * 4 * 32
    assert TINY.gru_input_size == 16 + 5 + 1 + 8 + 2 + 1 + 3  # image, target, teacher, prev action, flags, feedback
    hash(cfg)
    for bad in (30, 12, 0, 32.0):
        with pytest.raises(ValueError, match=f"image_size must be a positive multiple of 8 .*got {bad}"):
            PolicyConfig(image_size=bad)
    assert PolicyConfig(image_size=np.int64(16)).encoder_grid == 2  # NumPy ints pass the same rule


def test_gru_inputs_against_numpy(tiny_policy):
    """The policy's input, written out in NumPy from the frozen encoder's features: target gate,
    any-pixel mask patches, the presence map at the target's category, the 2x2 merge, the dense
    layer, then the target projection, teacher flag, previous action and whole-view flags."""
    from gtajax.learn.perception import features
    from gtajax.learn.policy import gru_inputs

    cfg, n = TINY, 4
    obs = _obs(cfg, (n,), seed=11)
    obs["prev_action"] = jnp.asarray([-1, 0, 6, 3], jnp.int32)
    p = jax.tree.map(np.asarray, tiny_policy)
    ours = np.asarray(jax.jit(gru_inputs, static_argnums=1)(tiny_policy, cfg, obs))
    f = np.asarray(features(tiny_policy["perception"], obs["pixels"]))  # [n, 2, 2, 5]
    relu = lambda x: np.maximum(x, 0)  # noqa: E731
    target = relu(np.asarray(obs["target_rows"])[np.asarray(obs["target_index"])] @ p["target"]["w"] + p["target"]["b"])
    gate = 1 / (1 + np.exp(-(target @ p["encoder"]["gate"]["w"] + p["encoder"]["gate"]["b"])))
    bit = (np.asarray(obs["pixels"]) >> 31) == 1
    mask = np.zeros((n, 2, 2))
    pres = np.zeros((n, 2, 2))
    ow, ob = p["perception"]["objects"]["w"], p["perception"]["objects"]["b"]
    for i in range(n):
        for y in range(2):
            for x in range(2):
                mask[i, y, x] = bool(obs["mask_gate"][i]) and bit[i, 4 * y:4 * y + 4, 4 * x:4 * x + 4].any()
                t = int(obs["target_index"][i])
                pres[i, y, x] = 1 / (1 + np.exp(-(f[i, y, x] @ ow[:, t] + ob[t])))
    h = np.concatenate([f * gate[:, None, None, :], mask[..., None], pres[..., None]], axis=-1)  # [n, 2, 2, 7]
    patch = h.reshape(n, 4 * 7)  # one 2x2 patch, rows (dy, dx, c)
    merged = relu(patch @ p["encoder"]["merge"]["w"] + p["encoder"]["merge"]["b"])
    image = relu(merged @ p["encoder"]["dense"]["w"] + p["encoder"]["dense"]["b"])
    prev = np.eye(8)[[7, 0, 6, 3]]
    ref = np.concatenate([image, target, np.asarray(obs["teacher_present"], np.float32)[:, None], prev,
                          mask.max(axis=(1, 2))[:, None], pres.max(axis=(1, 2))[:, None],
                          np.asarray(obs["feedback_scalar"])[:, None],
                          relu(np.asarray(obs["feedback_embedding"]) @ p["feedback"]["w"] + p["feedback"]["b"])], axis=1)
    np.testing.assert_allclose(ours, ref, rtol=1e-4, atol=1e-5)
    assert 0 < mask.sum() < mask.size  # the mask and its gate both mattered


def test_target_table_equals_per_row_embedding():
    """obs target_index + target_rows (C names projected once, then gathered) is the same input
    as each step's own target_embedding row: same outputs, same gradients."""
    t_len, b, c = 4, 3, 5
    cfg = dataclasses.replace(TINY, target_presence=False)  # the presence map reads target_index itself
    params = _tiny_params(cfg)
    obs = {k: v for k, v in _obs(cfg, (t_len, b), seed=7).items() if k not in ("target_index", "target_rows")}
    r = np.random.default_rng(8)
    rows = jnp.asarray(r.normal(size=(c, cfg.embedding_dim)), jnp.float32)
    idx = jnp.asarray(r.integers(0, c, size=(t_len, b)), jnp.int32)
    per_row = dict(obs, target_embedding=rows[idx])
    table = dict(obs, target_index=idx, target_rows=rows)
    h0, resets = jnp.zeros((b, cfg.gru_size)), jnp.zeros((t_len, b))

    @jax.jit
    def out_and_grad(params, o):
        def f(p):
            lg, v, _ = apply_policy_seq(p, cfg, o, h0, resets)
            return jnp.sum(jnp.sin(lg)) + jnp.sum(v)
        return apply_policy_seq(params, cfg, o, h0, resets)[:2], jax.grad(f)(params)["target"]

    (lg_a, v_a), g_a = out_and_grad(params, per_row)
    (lg_b, v_b), g_b = out_and_grad(params, table)
    np.testing.assert_allclose(np.asarray(lg_b), np.asarray(lg_a), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(v_b), np.asarray(v_a), rtol=1e-5, atol=1e-6)
    for x, y in zip(jax.tree.leaves(g_b), jax.tree.leaves(g_a)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)
    assert float(jnp.abs(g_a["w"]).max()) > 0
    # and the target really matters: another index changes the logits
    other = dict(table, target_index=(idx + 1) % c)
    assert not np.allclose(np.asarray(out_and_grad(params, other)[0][0]), np.asarray(lg_b))


def test_policy_step_shapes_and_jit(tiny_policy, jit_step):
    b = 5
    obs = _obs(TINY, (b,))
    logits, value, h = jit_step(tiny_policy, TINY, obs, initial_hidden(TINY, b), jnp.zeros(b))
    assert logits.shape == (b, 7) and value.shape == (b,) and h.shape == (b, 8)
    assert logits.dtype == value.dtype == h.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(logits))) and np.all(np.isfinite(np.asarray(value)))
    # small initial policy head: near-uniform logits
    assert float(jnp.abs(logits).max()) < 0.5


def test_policy_reset_zeroes_state_and_prev_action(tiny_policy, jit_step):
    b = 4
    obs = _obs(TINY, (b,), seed=1)
    h_junk = jnp.asarray(RNG.normal(size=(b, 8)), jnp.float32)
    reset = jnp.ones(b)
    fresh_obs = dict(obs, prev_action=jnp.full((b,), -1, jnp.int32))
    out_reset = jit_step(tiny_policy, TINY, obs, h_junk, reset)
    out_fresh = jit_step(tiny_policy, TINY, fresh_obs, initial_hidden(TINY, b), jnp.zeros(b))
    for a, c in zip(out_reset, out_fresh):
        np.testing.assert_allclose(a, c, atol=1e-6)
    # prev_action == num_actions is also "none"
    none_obs = dict(obs, prev_action=jnp.full((b,), 7, jnp.int32))
    out_none = jit_step(tiny_policy, TINY, none_obs, initial_hidden(TINY, b), jnp.zeros(b))
    np.testing.assert_allclose(out_none[0], out_fresh[0], atol=1e-6)


def test_policy_seq_equals_stepwise(tiny_policy, jit_step, jit_seq):
    t_len, b = 5, 3
    obs = _obs(TINY, (t_len, b), seed=2)
    resets = np.zeros((t_len, b), np.float32)
    resets[2, 0] = resets[0, 2] = 1.0
    h0 = jnp.asarray(RNG.normal(size=(b, 8)), jnp.float32)
    logits, values, h_last = jit_seq(tiny_policy, TINY, obs, h0, jnp.asarray(resets))
    assert logits.shape == (t_len, b, 7) and values.shape == (t_len, b)
    h = h0
    for t in range(t_len):
        o = {k: (v if k == "target_rows" else v[t]) for k, v in obs.items()}  # the table is not per step
        lt, vt, h = jit_step(tiny_policy, TINY, o, h, jnp.asarray(resets[t]))
        np.testing.assert_allclose(logits[t], lt, atol=1e-5)
        np.testing.assert_allclose(values[t], vt, atol=1e-5)
    np.testing.assert_allclose(h_last, h, atol=1e-5)


def test_ppo_loss_through_policy_gradients_finite(tiny_policy):
    t_len, b = 4, 3
    obs = _obs(TINY, (t_len, b), seed=3)
    r = np.random.default_rng(4)
    batch = {
        "obs": obs,
        "resets": jnp.asarray(r.uniform(size=(t_len, b)) > 0.7, jnp.float32),
        "hidden0": initial_hidden(TINY, b),
        "actions": jnp.asarray(r.integers(0, 7, size=(t_len, b)), jnp.int32),
        "old_log_probs": jnp.full((t_len, b), -np.log(7), jnp.float32),
        "old_values": jnp.zeros((t_len, b)),
        "advantages": jnp.asarray(r.normal(size=(t_len, b)), jnp.float32),
        "returns": jnp.asarray(r.normal(size=(t_len, b)), jnp.float32),
        "action_mask": jnp.ones((t_len, b, 7), bool).at[..., 6].set(False),
    }
    batch["actions"] = jnp.minimum(batch["actions"], 5)
    loss_fn = make_ppo_loss(TINY)
    (loss, aux), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(tiny_policy, batch)
    assert np.isfinite(float(loss))
    assert set(aux) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac"}
    grads = jax.tree_util.tree_map(np.asarray, grads)
    assert all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(grads))
    # every trainable parameter receives gradient (nothing disconnected); the frozen encoder none
    for path, g in jax.tree_util.tree_flatten_with_path(grads)[0]:
        frozen = jax.tree_util.keystr(path).startswith("['perception']")
        assert (np.abs(g).sum() == 0) if frozen else (np.abs(g).sum() > 0), jax.tree_util.keystr(path)

    # one clipped Adam step keeps everything finite
    @jax.jit
    def opt_step(p, g):
        g, _ = clip_by_global_norm(g, 0.5)
        return adam_update(g, adam_init(p), p, 3e-4)[0]

    p1 = opt_step(tiny_policy, grads)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(p1))


def test_default_policy_builds():
    cfg = dataclasses.replace(PolicyConfig(), num_actions=7, use_feedback_scalar=True)
    params = jax.eval_shape(lambda k: init_policy(k, cfg), jax.random.PRNGKey(0))
    assert params["gru"]["wi"].shape == (cfg.gru_input_size, 3 * cfg.gru_size)
    assert params["encoder"]["merge"]["w"].shape == (2 * 2 * 32, 32) and "dense" not in params["encoder"]
    assert params["perception"]["conv3"]["w"].shape == (9 * 32, 32)  # the shipped 32 px encoder


def test_gated_stop_is_the_two_stage_choice():
    """``stop_gate``: Stop with p = sigmoid(k * s), otherwise the softmax over the other actions,
    scaled by 1 - p (NumPy); PPO's gradient never reaches the Stop probability."""
    from gtajax.learn.policy import gated_stop_logits

    rng = np.random.default_rng(0)
    lg = rng.normal(size=(5, 7)).astype(np.float32)
    s = rng.normal(size=(5,)).astype(np.float32) * 3
    out = np.asarray(gated_stop_logits(jnp.asarray(lg), jnp.asarray(s), 2.0))
    p_stop = 1 / (1 + np.exp(-2 * s))
    others = np.exp(np.delete(lg, 5, axis=1))
    others = others / others.sum(1, keepdims=True) * (1 - p_stop)[:, None]
    np.testing.assert_allclose(np.exp(out[:, 5]), p_stop, rtol=1e-5)
    np.testing.assert_allclose(np.delete(np.exp(out), 5, axis=1), others, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.exp(out).sum(1), 1.0, rtol=1e-5)
    # the policy's own Stop logit has no say, whatever its value
    g = jax.grad(lambda l: jnp.sum(gated_stop_logits(l, jnp.asarray(s), 2.0)))(jnp.asarray(lg))
    assert np.all(np.asarray(g)[:, 5] == 0) and np.all(np.isfinite(np.asarray(g)))


def test_stop_head_loss_against_numpy():
    """The Stop head's loss is the binary cross-entropy, written out in NumPy."""
    from gtajax.learn.ppo import stop_head_loss

    rng = np.random.default_rng(0)
    x = rng.normal(0, 3, 257).astype(np.float32)
    y = rng.random(257) < 0.07
    p = 1 / (1 + np.exp(-x.astype(np.float64)))
    ref = -np.mean(y * np.log(p) + (1 - y) * np.log(1 - p))
    np.testing.assert_allclose(float(stop_head_loss(jnp.asarray(x), jnp.asarray(y))), ref, rtol=1e-5)
