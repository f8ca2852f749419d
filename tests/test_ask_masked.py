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


def test_masked_act_never_asks_without_the_teacher_and_flag_present_shows_it_there():
    """``masked_act`` around a stand-in policy whose best action is always Ask: where the teacher
    is absent no Ask is drawn (so no Ask is answered there, and with ``flag=present`` the feedback
    mask's gate cannot open); ``flag=present`` hands the policy ``teacher_present = 1`` everywhere,
    ``as_seen`` the env's own; a flag outside the two is refused, in one line from the command."""
    import jax
    import pytest

    from experiments.ask_masked import main, masked_act

    seen = {}

    def policy_act(params, pcfg, cobs, embeddings, hidden, reset, noise=None):
        seen["teacher_present"] = np.asarray(cobs["teacher_present"])
        b = cobs["teacher_present"].shape[0]
        logits = jnp.zeros((b, 7)).at[:, ASK].set(5.0)
        return None, jax.nn.log_softmax(logits), jnp.zeros(b), hidden, None

    present = jnp.asarray([True, False, True, False])
    noise = jax.random.gumbel(jax.random.PRNGKey(0), (4, 7))
    for flag in ("as_seen", "present"):
        action, *_ = masked_act(policy_act, flag)(None, None, {"teacher_present": present}, None, None, None, noise)
        action = np.asarray(action)
        assert (action[~np.asarray(present)] != ASK).all() and (action[np.asarray(present)] == ASK).all()
        assert (seen["teacher_present"] == (True if flag == "present" else np.asarray(present))).all()
    with pytest.raises(ValueError, match="flag='maybe'"):
        masked_act(policy_act, "maybe")
    with pytest.raises(SystemExit) as e:
        main(["flag=maybe", "run=/nonexistent"])
    assert e.value.code == 2


def test_ask_masked_help_names_its_flag_and_the_evaluators_keys(capsys):
    from experiments.ask_masked import main
    from gtajax.learn import agent

    act = agent.act
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "flag=present" in out and "as_seen | present" in out and "python -m gtajax.evaluate" in out
    assert agent.act is act  # help patches nothing
