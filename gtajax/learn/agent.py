"""The agent between the env and the policy: what the rollout stores of each observation
(:func:`compact_obs`), what the policy reads of it (:func:`policy_obs`), and the one policy step
that training, evaluation, the replay tool and the benchmarks all take (:func:`act`).

What the rollout stores per step (the cheapest exact representation of the policy's input):

======================  ==============  =======================================================
key                     dtype [T, B…]   meaning
======================  ==============  =======================================================
``pixels``              uint32 [H, W]   packed RGB565 | depth mm | target bit (render/packed.py)
``target``              int32           target category (its embedding is looked up)
``teacher_present``     bool            the episode has a teacher
``prev_action``         int32           the previous action (``num_actions`` = episode start)
``feedback_index``      int32           language mode only: the feedback sentence row
``percept``             float32 [g,g,C] the frozen encoder's features of the frame, computed
                                        by the rollout's policy step; the update's epochs reuse
                                        them (the encoder is frozen, so they are exact)
======================  ==============  =======================================================

The segmentation feedback mask is *derived*, not stored, by the feedback's own functions
(:mod:`gtajax.env.feedback`): the env returns ``mask = target_bit & asked_ok`` where ``asked_ok`` = the previous action was Ask, the teacher
is present and the episode did not just reset — and at a reset ``prev_action`` is "none", so
``mask == target_bit & (prev_action == Ask) & teacher_present`` exactly (checked by the tests).
Binary feedback is likewise ``where(prev_action == Ask & teacher, any(target_bit), -1)``.
(The ``noisy`` mode is evaluation-only and not a training curriculum.)
"""
from __future__ import annotations

import jax.numpy as jnp

from gtajax.env import feedback as fb
from gtajax.env import language
from gtajax.env.core import ASK
from gtajax.learn.policy import PolicyConfig, apply_policy, percept
from gtajax.render import packed
from gtajax.world.objects import NUM_CATEGORIES

F32 = jnp.float32


def compact_obs(obs: dict, feedback: str) -> dict:
    """The env's obs -> what the rollout stores (see the module docstring)."""
    out = {"pixels": obs["pixels"], "target": obs["target"].astype(jnp.int32),
           "teacher_present": obs["teacher_present"] > 0.5,
           "prev_action": obs["prev_action"].astype(jnp.int32)}
    if feedback == "language":
        out["feedback_index"] = obs["feedback_index"].astype(jnp.int32)
    return out


def policy_obs(cobs: dict, embeddings, pcfg: PolicyConfig) -> dict:
    """Compact obs (any leading shape) -> the policy's input dict: the packed frames (and the
    feedback mask's gate: the previous action was Ask and the teacher is present), the target as
    an index into the C names' embeddings, the derived binary or language feedback."""
    px = cobs["pixels"]
    # the target name as an index into the C names' embeddings: the policy projects C rows,
    # not one 384-float row per step (policy.gru_inputs)
    obs = {"target_index": cobs["target"],
           "target_rows": embeddings[language.target_sentence_index(jnp.arange(NUM_CATEGORIES))],
           "teacher_present": cobs["teacher_present"].astype(F32),
           "prev_action": cobs["prev_action"], "pixels": px}
    asked_ok = fb.answered(cobs["prev_action"] == ASK, cobs["teacher_present"])
    if pcfg.use_mask:
        obs["mask_gate"] = asked_ok
    if pcfg.use_feedback_scalar:
        bit = packed.unpack_mask(px)  # [..., H, W]
        pix_axes = tuple(range(asked_ok.ndim, bit.ndim))
        obs["feedback_scalar"] = fb.binary_feedback(asked_ok, jnp.any(bit, axis=pix_axes))
    if pcfg.use_feedback_embedding:
        obs["feedback_embedding"] = embeddings[cobs["feedback_index"]]
    if "percept" in cobs:  # the frozen encoder's features, computed once in the rollout
        obs["percept"] = cobs["percept"]
    return obs


def act(params, pcfg: PolicyConfig, cobs: dict, embeddings, hidden, reset, noise=None):
    """One policy step on compact observations ``[B, ...]``: ``(action [B] int32, logits [B, A],
    value [B], hidden [B, H], percept)``, the last the frozen encoder's features of the frames
    (the rollout stores them for the update). The action is ``argmax(logits + noise)``: Gumbel
    noise ``[B, A]`` samples the policy's categorical (as ``jax.random.categorical`` does),
    ``None`` takes the most likely action."""
    pobs = policy_obs(cobs, embeddings, pcfg)
    pobs["percept"] = percept(params, pobs["pixels"])
    logits, value, hidden = apply_policy(params, pcfg, pobs, hidden, reset)
    action = jnp.argmax(logits if noise is None else logits + noise, axis=-1).astype(jnp.int32)
    return action, logits, value, hidden, pobs["percept"]
