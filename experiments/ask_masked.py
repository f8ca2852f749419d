"""``python -m experiments.ask_masked <gtajax.evaluate keys>`` — a diagnostic of issue 22 (Semi-75's
F3): ``gtajax.evaluate`` with the Ask action taken out of the policy wherever the teacher is absent.

Without the teacher an Ask returns nothing (docs/design.md §3), yet a Semi-75 agent still asks in
about 6 % of its teacher-absent steps. This measures what those wasted steps cost: the same run,
episodes and seeds, with the Ask's probability given to the other actions. The Stop probability of
the gated Stop is kept, and the navigation actions keep their ratios (:func:`ask_masked`)::

    python -m experiments.ask_masked run=<folder> episodes=100 splits=both_seen teacher=absent out=<report.json>

It is not an evaluation of the paper's protocol (the agent is changed), so its report is not
archived beside the tables'.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp

from gtajax.env.core import ASK, STOP


def ask_masked(logits, teacher_present):
    """Log-probabilities ``[B, A]`` with the Ask removed where ``teacher_present [B]`` is false:
    Stop keeps its probability, the other actions share the Ask's in proportion (the gated Stop's
    two-stage choice with Ask left out of its second stage)."""
    nonstop = logits.at[:, STOP].set(-jnp.inf)
    rest = nonstop.at[:, ASK].set(-jnp.inf)
    fixed = logits - jax.nn.logsumexp(rest, -1, keepdims=True) + jax.nn.logsumexp(nonstop, -1, keepdims=True)
    fixed = fixed.at[:, STOP].set(logits[:, STOP]).at[:, ASK].set(-jnp.inf)
    return jnp.where(jnp.asarray(teacher_present, bool)[:, None], logits, fixed)


def main(argv=None) -> int:
    from gtajax.evaluate.__main__ import main as evaluate
    from gtajax.learn import agent

    policy_act = agent.act

    def act(params, pcfg, cobs, embeddings, hidden, reset, noise=None):  # agent.act, its action re-drawn
        _, logits, value, hidden, percept = policy_act(params, pcfg, cobs, embeddings, hidden, reset, noise)
        logits = ask_masked(logits, cobs["teacher_present"])
        action = jnp.argmax(logits if noise is None else logits + noise, axis=-1).astype(jnp.int32)
        return action, logits, value, hidden, percept

    agent.act = act  # this process only: the evaluator traces agent.act when it compiles
    return evaluate(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
