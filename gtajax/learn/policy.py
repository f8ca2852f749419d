"""The actor-critic of docs/design.md §6: the frozen perception encoder's feature map, gated by the
target -> one trainable 2x2 merge -> GRU -> shared ReLU backbone -> policy logits, value and the
Stop head.

Inputs (``obs``, a dict, batch-leading; the sequence version has ``[T, B]`` leading):

==================== ======================= ================================================
key                  dtype / shape           meaning
==================== ======================= ================================================
``pixels``           uint32 ``[B,H,W]``      packed frames (``gtajax.render.packed``: RGB565,
                                             depth in mm, the target bit)
``percept``          float32 ``[B,g,g,C]``   optional: the frozen encoder's features of
                                             ``pixels`` (:func:`percept`), computed once by the
                                             rollout and reused by the update's epochs
``mask_gate``        bool ``[B]``            the feedback mask is ``target bit & mask_gate``
                                             (``use_mask``)
``target_index``     int32 ``[B]``           the target's row of ``target_rows``
``target_rows``      float32 ``[C,384]``     the C target names' embeddings (one table for the
                                             whole batch); or ``target_embedding [B,384]``
``teacher_present``  float/bool ``[B]``      1 where the teacher is available
``prev_action``      int32 ``[B]``           last action; ``-1`` or ``num_actions`` = "none"
                                             (episode start). Forced to "none" where
                                             ``reset == 1``.
``feedback_scalar``  float32 ``[B]``         binary feedback -1/0/1 (``use_feedback_scalar``)
``feedback_embedding`` float32 ``[B,384]``   language feedback (``use_feedback_embedding``)
==================== ======================= ================================================

Deviation (docs/design.md §6): the paper used frozen ImageNet ResNet-18 encoders; no weights can
be downloaded here. The policy reads a small encoder pretrained on the training kitchens' renders
and frozen (:mod:`gtajax.learn.perception`, :func:`encode_percept`). A CNN trained from scratch by
RL, the earlier encoder, memorised one peek per kitchen instead of seeing (issue 22's trials A–L,
experiments/results/trials.md) and was removed.

The reset flag (``reset[b] = 1`` at the first step of an episode) zeroes the GRU state
before the cell.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from gtajax.learn import gru as gru_lib
from gtajax.learn import perception as perception_lib
from gtajax.learn.config import image_size_problem
from gtajax.learn.layers import F32, dense_apply, dense_init, patch_conv_init, relu, space_to_depth

SQRT2 = math.sqrt(2.0)


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Architecture of the actor-critic. Hashable, so it can be a static ``jit`` argument.

    Paper-sized model: ``PolicyConfig(gru_size=256, backbone=(256, 256))``.
    """

    image_size: int = 32
    """Height = width of the input images (pixels); divisible by 8 (the frozen encoder's 4x4
    patches, then the 2x2 merge)."""
    use_mask: bool = False
    """Read the segmentation-feedback mask (one more channel of the merge, and whether it shows
    anything into the GRU)."""
    encoder_dense: int = 0
    """Width of a dense layer after flattening the merged map (0 = no dense layer)."""
    embedding_dim: int = 384
    """Size of the input text embeddings (all-MiniLM-L6-v2: 384)."""
    target_proj: int = 32
    """The target embedding is projected (dense + ReLU) to this size."""
    feedback_proj: int = 32
    """The language-feedback embedding is projected (dense + ReLU) to this size."""
    use_feedback_scalar: bool = False
    """Feed ``obs["feedback_scalar"]`` (binary mode, -1/0/1)."""
    use_feedback_embedding: bool = False
    """Feed ``obs["feedback_embedding"]`` (language mode)."""
    gru_size: int = 128
    """GRU hidden size (paper-ish: 256)."""
    backbone: tuple[int, ...] = (256, 256)
    """Widths of the shared ReLU backbone after the GRU (paper: 2 x 256)."""
    num_actions: int = 6
    """Number of actions (6 without Ask, 7 with Ask)."""
    stop_bias: float = 0.0
    """Initial bias of the Stop logit (index 5). Negative values make the untrained policy stop
    rarely, so early episodes explore instead of ending after ~7 steps (1/7 chance per step)."""
    perception_path: str = ""
    """The encoder file ('' = the shipped ``learn/data/perception-<image_size>.npz``)."""
    perception_merge: int = 32
    """Output channels of the trainable 2x2 merge over the gated feature map."""
    target_presence: bool = False
    """Also read the frozen encoder's own answer to "is the target in this patch?" — its
    object-presence head (pretrained on the training kitchens) at the target's
    category, an 8x8 map of probabilities added as one more channel of the merge, and its
    maximum (the target is somewhere in view) fed to the GRU directly. The gated features hold
    the same information, but only a 32-wide dense layer could read it out."""
    stop_head: bool = False
    """An auxiliary head on the backbone predicting whether Stop would succeed now (trained
    by a supervised loss beside PPO's, learn/trainer.py ``stop_aux_coef``)."""
    stop_gate: bool = False
    """The Stop decision belongs to the Stop head (needs ``stop_head``): the agent stops with
    probability ``sigmoid(stop_sharpness * stop_logit)`` and otherwise takes a navigation (or Ask)
    action from the policy's softmax over the other actions. No PPO gradient reaches the Stop
    probability, so the policy cannot learn to give up by stopping; the head learns by its own
    supervised loss when Stop would succeed."""
    stop_sharpness: float = 2.0
    """Scale of the Stop head's log-odds in the gated Stop probability (> 1 sharpens)."""

    def __post_init__(self):
        if (problem := image_size_problem(self.image_size)):
            raise ValueError(f"image_size {problem}")

    @property
    def encoder_grid(self) -> int:
        """Side of the merged map (the frozen encoder's 8x8 at 32 px, merged 2x2)."""
        return self.image_size // 8

    @property
    def encoder_out(self) -> int:
        if self.encoder_dense:
            return self.encoder_dense
        return self.encoder_grid ** 2 * self.perception_merge

    @property
    def gru_input_size(self) -> int:
        n = self.encoder_out + self.target_proj + 1 + (self.num_actions + 1)
        n += int(self.use_mask) + int(self.target_presence)  # the whole-view flags (gru_inputs)
        if self.use_feedback_scalar:
            n += 1
        if self.use_feedback_embedding:
            n += self.feedback_proj
        return n


# ----------------------------------------------------------------------------- init
def init_policy(key, cfg: PolicyConfig, perception_params=None):
    """Parameter pytree (nested dicts of float32 arrays). The frozen encoder's weights are part of
    it (``params["perception"]``, loaded from ``cfg.perception_path`` unless given), so a
    checkpoint carries what its policy saw through; the policy reads them through
    ``stop_gradient``, so PPO never changes them."""
    # 18 + ...: the split count of the earlier two-encoder code, so that the same key gives the
    # same initial parameters as before
    keys = iter(jax.random.split(key, 18 + len(cfg.backbone)))
    if perception_params is None:
        perception_params, _, _ = perception_lib.load(cfg.perception_path or None, cfg.image_size)
    pp = perception_params
    c = int(pp["conv3"]["b"].shape[0])  # the frozen feature map's channels
    enc = {"gate": dense_init(next(keys), cfg.target_proj, c, gain=1.0),
           "merge": patch_conv_init(next(keys), 2, c + int(cfg.use_mask) + int(cfg.target_presence),
                                    cfg.perception_merge)}
    if cfg.encoder_dense:
        enc["dense"] = dense_init(next(keys), cfg.encoder_grid ** 2 * cfg.perception_merge, cfg.encoder_dense)
    params = {"perception": jax.tree.map(jnp.asarray, pp), "encoder": enc}
    return _init_core(keys, cfg, params)


def _init_core(keys, cfg: PolicyConfig, params: dict) -> dict:
    """Target projection, GRU, backbone and heads (everything after the image encoder)."""
    params["target"] = dense_init(next(keys), cfg.embedding_dim, cfg.target_proj)
    if cfg.use_feedback_embedding:
        params["feedback"] = dense_init(next(keys), cfg.embedding_dim, cfg.feedback_proj)
    params["gru"] = gru_lib.gru_init(next(keys), cfg.gru_input_size, cfg.gru_size)
    n = cfg.gru_size
    backbone = {}
    for i, w in enumerate(cfg.backbone):
        backbone[f"layer{i}"] = dense_init(next(keys), n, w)
        n = w
    params["backbone"] = backbone
    params["pi"] = dense_init(next(keys), n, cfg.num_actions, gain=0.01)
    params["pi"]["b"] = params["pi"]["b"].at[5].set(cfg.stop_bias)  # 5 = Stop (env.core.STOP)
    params["v"] = dense_init(next(keys), n, 1, gain=1.0)
    if cfg.stop_head:
        params["stop"] = dense_init(next(keys), n, 1, gain=0.01)
        # a low prior: about 1 % of a random walk's states are ones where Stop succeeds
        params["stop"]["b"] = jnp.full((1,), -4.0, F32)
    return params


def encode_percept(params, cfg: PolicyConfig, feats, target, mask_patch=None, presence=None):
    """Frozen feature map ``feats [N, g, g, C]`` -> image features ``[N, encoder_out]``: gated
    attention (Chaplot et al. 2018) — every channel scaled by ``sigmoid`` of a projection of the
    target — then the feedback mask's patches and the target-presence map (``[N, g, g]`` each,
    when configured) as more channels, one trainable 2x2 merge and the flatten."""
    enc = params["encoder"]
    n = feats.shape[0]
    h = feats * jax.nn.sigmoid(dense_apply(enc["gate"], target))[:, None, None, :]
    extra = []
    if cfg.use_mask:
        if mask_patch is None:
            raise ValueError("PolicyConfig.use_mask is set but obs has no 'mask_gate'")
        extra.append(mask_patch[..., None])
    if cfg.target_presence:
        extra.append(presence[..., None])
    if extra:
        h = jnp.concatenate([h] + extra, axis=-1)
    h = relu(space_to_depth(h, 2) @ enc["merge"]["w"] + enc["merge"]["b"])
    h = h.reshape(n, -1)
    if cfg.encoder_dense:
        h = relu(dense_apply(enc["dense"], h))
    return h


def percept(params, pixels):
    """The frozen encoder's feature map of packed frames ``[N, H, W]`` (no gradient flows)."""
    return perception_lib.features(jax.lax.stop_gradient(params["perception"]), pixels)


def presence_map(params, feats, target_index):
    """The frozen encoder's object-presence probability of the target's category in every patch:
    ``feats [N, g, g, C]``, ``target_index [N]`` -> ``[N, g, g]`` (no gradient flows)."""
    obj = jax.lax.stop_gradient(params["perception"]["objects"])
    w = jnp.take(obj["w"], target_index, axis=1).T  # [N, C]
    b = jnp.take(obj["b"], target_index)
    return jax.nn.sigmoid(jnp.einsum("nijc,nc->nij", feats, w) + b[:, None, None])


def mask_patches(pixels, gate, grid: int):
    """Does the feedback mask cover any pixel of each ``H/grid``-sized patch: ``[N, grid, grid]``
    in {0, 1} (the target bit where ``gate``, zero elsewhere). Any, not the fraction: from afar
    the target is one pixel of a 4x4 patch, and a 1/16 input is a whisper beside the features."""
    n, hh, ww = pixels.shape
    bit = ((jnp.asarray(pixels, jnp.uint32) >> 31) == 1) & jnp.asarray(gate, jnp.bool_)[:, None, None]
    return bit.reshape(n, grid, hh // grid, grid, ww // grid).any(axis=(2, 4)).astype(F32)


def initial_hidden(cfg: PolicyConfig, batch: int):
    return gru_lib.gru_initial_state(batch, cfg.gru_size)


# ----------------------------------------------------------------------------- pieces
def _prev_action_onehot(cfg: PolicyConfig, prev_action, reset):
    a = jnp.asarray(prev_action, jnp.int32)
    none = (a < 0) | (a >= cfg.num_actions)
    if reset is not None:
        none = none | (jnp.asarray(reset, F32) > 0.5)
    a = jnp.where(none, cfg.num_actions, a)
    return jax.nn.one_hot(a, cfg.num_actions + 1, dtype=F32)


def gru_inputs(params, cfg: PolicyConfig, obs, reset=None):
    """Everything before the GRU, for a flat batch ``[N, ...]`` -> ``[N, gru_input_size]``: the
    target-gated frozen features merged (:func:`encode_percept`), the target's projection, the
    teacher flag, the previous action and the whole-view flags (the feedback mask shows
    something; the frozen encoder sees the target somewhere)."""
    if "target_index" in obs:  # project the few target names once, then gather (same numbers)
        table = relu(dense_apply(params["target"], obs["target_rows"].astype(F32)))
        target = jnp.take(table, jnp.asarray(obs["target_index"], jnp.int32), axis=0)
    else:
        target = relu(dense_apply(params["target"], obs["target_embedding"].astype(F32)))
    f = obs["percept"] if "percept" in obs else percept(params, obs["pixels"])
    mp = mask_patches(obs["pixels"], obs["mask_gate"], f.shape[1]) if cfg.use_mask else None
    pr = presence_map(params, f, jnp.asarray(obs["target_index"], jnp.int32)) if cfg.target_presence else None
    image = encode_percept(params, cfg, f, target, mp, pr)
    summary = []
    if cfg.use_mask:
        summary.append(mp.max(axis=(1, 2))[:, None])
    if cfg.target_presence:
        summary.append(pr.max(axis=(1, 2))[:, None])
    feats = [image, target,
             jnp.asarray(obs["teacher_present"], F32)[:, None],
             _prev_action_onehot(cfg, obs["prev_action"], reset)] + summary
    if cfg.use_feedback_scalar:
        feats.append(jnp.asarray(obs["feedback_scalar"], F32)[:, None])
    if cfg.use_feedback_embedding:
        feats.append(relu(dense_apply(params["feedback"], obs["feedback_embedding"].astype(F32))))
    return jnp.concatenate(feats, axis=-1)


def backbone(params, h):
    """The shared ReLU backbone after the GRU."""
    for i in range(len(params["backbone"])):
        h = relu(dense_apply(params["backbone"][f"layer{i}"], h))
    return h


def heads(params, h, stop_gate: float | bool = False):
    """Shared ReLU backbone then linear heads: ``h [..., H] -> (logits [..., A], value [...])``."""
    return _heads_from(params, backbone(params, h), stop_gate)[:2]


def _heads_from(params, z, stop_gate: float | bool):
    """Policy logits, value and (with a Stop head) the Stop-success logit from the backbone's ``z``."""
    logits, value = dense_apply(params["pi"], z), dense_apply(params["v"], z)[..., 0]
    stop = dense_apply(params["stop"], z)[..., 0] if "stop" in params else None
    if stop_gate is not False:
        logits = gated_stop_logits(logits, jax.lax.stop_gradient(stop), float(stop_gate))
    return logits, value, stop


def gated_stop_logits(logits, stop_logit, sharpness: float):
    """Logits of the two-stage choice: Stop with ``p = sigmoid(sharpness * stop_logit)``, else an
    action of ``softmax(logits without Stop)``: ``log p`` at Stop, ``log(1 - p) + log_softmax`` of
    the others elsewhere (a normalised categorical, so sampling and PPO's ratios need nothing else)."""
    s = sharpness * stop_logit
    others = logits.at[..., 5].set(-1e9)  # 5 = Stop (env.core.STOP); finite: no inf in the gradients
    out = jax.nn.log_softmax(others, axis=-1) + jax.nn.log_sigmoid(-s)[..., None]
    return out.at[..., 5].set(jax.nn.log_sigmoid(s))


# ----------------------------------------------------------------------------- apply
def apply_policy(params, cfg: PolicyConfig, obs, hidden, reset):
    """One step for a batch: returns ``(logits [B, A], value [B], new_hidden [B, H])``.

    ``reset [B]`` = 1 at an episode's first step: the hidden state is zeroed before the GRU
    and ``prev_action`` is read as "none".
    """
    x = gru_inputs(params, cfg, obs, reset)
    h = gru_lib.gru_apply(params["gru"], x, hidden, reset)
    logits, value = heads(params, h, cfg.stop_sharpness if cfg.stop_gate else False)
    return logits, value, h


def apply_policy_seq(params, cfg: PolicyConfig, obs_seq, hidden0, resets, with_stop: bool = False):
    """Sequences for the PPO update: ``obs_seq`` leaves ``[T, B, ...]``, ``hidden0 [B, H]``
    (the state before step 0), ``resets [T, B]``.

    Returns ``(logits [T, B, A], values [T, B], hidden_T [B, H])``, identical to calling
    :func:`apply_policy` T times; ``with_stop`` appends the auxiliary Stop-success logits
    ``[T, B]`` (``cfg.stop_head``). The encoder, the GRU input projection and the heads run
    on all T*B rows at once; only the recurrent matmul is scanned.
    """
    t, b = resets.shape
    obs_seq = dict(obs_seq)
    rows = obs_seq.pop("target_rows", None)  # [C, E]: not per step
    flat = jax.tree_util.tree_map(lambda x: x.reshape((t * b,) + x.shape[2:]), obs_seq)
    if rows is not None:
        flat["target_rows"] = rows
    x = gru_inputs(params, cfg, flat, resets.reshape(t * b))
    xp = gru_lib.gru_input_proj(params["gru"], x).reshape(t, b, -1)
    hs, h_last = gru_lib.gru_scan_from_proj(params["gru"], xp, hidden0, resets)
    logits, values, stop = _heads_from(params, backbone(params, hs), cfg.stop_sharpness if cfg.stop_gate else False)
    if with_stop:
        return logits, values, h_last, stop
    return logits, values, h_last


def num_params(params) -> int:
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(params))
