"""``python -m experiments.ask_masked <gtajax.evaluate keys>`` — a diagnostic of issue 22 (Semi-75's
F3): ``gtajax.evaluate`` with the Ask action taken out of the policy wherever the teacher is absent.

Without the teacher an Ask returns nothing (docs/design.md §3), yet a Semi-75 agent still asks in
about 6 % of its teacher-absent steps. This measures what those wasted steps cost: the same run,
episodes and seeds, with the Ask's probability given to the other actions. The Stop probability of
the gated Stop is kept, and the navigation actions keep their ratios (:func:`ask_masked`)::

    python -m experiments.ask_masked run=<folder> episodes=100 splits=both_seen teacher=absent out=<report.json>
    python -m experiments.ask_masked flag=present run=<folder> episodes=100 splits=both_seen teacher=absent out=<report.json>

``flag=present`` also tells the policy that the teacher is there where it is not (its
``teacher_present`` input set to 1, the Ask still taken out where the teacher is absent, so no
Ask is ever answered and the feedback mask stays shut): the agent's teacher-present mode, made
to search without the teacher's answers.  ``flag=as_seen`` (the default) leaves the input as the
env gives it.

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


FLAGS = ("as_seen", "present")


def masked_act(policy_act, flag: str = "as_seen"):
    """``agent.act`` with its action re-drawn from :func:`ask_masked` logits, the Ask taken out
    where the teacher is truly absent; with ``flag="present"`` the policy reads
    ``teacher_present = 1`` everywhere.  The mask's gate (the previous action was Ask and the
    teacher is present) then never opens where the teacher is absent: no Ask is taken there."""
    if flag not in FLAGS:
        raise ValueError(f"flag={flag!r}; allowed: {', '.join(FLAGS)}")

    def act(params, pcfg, cobs, embeddings, hidden, reset, noise=None):
        present = cobs["teacher_present"]
        seen = dict(cobs, teacher_present=jnp.ones_like(present)) if flag == "present" else cobs
        _, logits, value, hidden, percept = policy_act(params, pcfg, seen, embeddings, hidden, reset, noise)
        logits = ask_masked(logits, present)
        action = jnp.argmax(logits if noise is None else logits + noise, axis=-1).astype(jnp.int32)
        return action, logits, value, hidden, percept

    return act


def main(argv=None) -> int:
    from gtajax.cli import fail
    from gtajax.evaluate.__main__ import main as evaluate
    from gtajax.learn import agent

    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in argv):  # this diagnostic's own keys, then the evaluator's
        print(__doc__.rstrip() + "\n\nflag            as_seen | present   (default as_seen)\n\n"
              "Every other key is gtajax.evaluate's:\n")
        return evaluate(["--help"])
    flags = [a.split("=", 1)[1] for a in argv if a.startswith("flag=")]
    try:  # this process only: the evaluator traces agent.act when it compiles
        agent.act = masked_act(agent.act, flags[-1] if flags else "as_seen")
    except ValueError as e:  # a flag outside FLAGS: one line
        fail(str(e))
    return evaluate([a for a in argv if not a.startswith("flag=")])


if __name__ == "__main__":
    sys.exit(main())
