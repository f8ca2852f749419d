"""The actor-critic of docs/design.md §6: patch-matmul CNN over RGB-D (+ mask) -> GRU -> shared
ReLU backbone -> policy logits and value.

Inputs (``obs``, a dict, batch-leading; the sequence version has ``[T, B]`` leading):

==================== ======================= ================================================
key                  dtype / shape           meaning
==================== ======================= ================================================
``rgb``              uint8 ``[B,H,W,3]``     colour image; scaled to ``x/255 - 0.5``
``depth``            float32 ``[B,H,W]``     metres; clipped to 0-5 m and normalised as the
                                             original code: ``(clip(d,0,5)/5 - 0.5) / 0.25``
``mask``             float/bool ``[B,H,W]``  segmentation-feedback channel (``use_mask``)
``target_embedding`` float32 ``[B,384]``     sentence embedding of the target object name
``target_index``     int32 ``[B]``           alternative to ``target_embedding``: the row of
``target_rows``      float32 ``[C,384]``     ``target_rows`` (the C target names' embeddings,
                                             one table for the whole batch) to use
``teacher_present``  float/bool ``[B]``      1 where the teacher is available
``prev_action``      int32 ``[B]``           last action; ``-1`` or ``num_actions`` = "none"
                                             (episode start). Forced to "none" where
                                             ``reset == 1``.
``feedback_scalar``  float32 ``[B]``         binary feedback -1/0/1 (``use_feedback_scalar``)
``feedback_embedding`` float32 ``[B,384]``   language feedback (``use_feedback_embedding``)
``pixels``           uint32 ``[B,H,W]``      alternative to rgb/depth/mask: packed frames
                                             (``gtajax.render.packed``), see ``encode_pixels``
``pixels_kmajor``    uint32 ``[k*k,B,h,w]``  the same frames, patch position leading (the
                                             sequence version: ``[k*k, T, B, h, w]``), see
                                             ``encode_pixels_kmajor``
``mask_gate``        bool ``[B]``            with ``pixels``: mask = target bit & gate
==================== ======================= ================================================

Deviation (docs/design.md §6): the paper used frozen ImageNet ResNet-18 encoders; no weights can
be downloaded here. ``perception`` (the trainer's default) reads a small encoder pretrained on the
training kitchens' renders and frozen (:mod:`gtajax.learn.perception`, :func:`encode_percept`);
without it, a small CNN is trained from scratch by RL (below).

The trainable CNN, XLA-friendly: every image modality is unpacked with its own ``space_to_depth``
(the uint8 RGB is transposed as bytes, then converted once) and multiplied by its own slice
of the first-layer weight; the slices are summed. That equals one convolution over the
concatenated RGB-D(-mask) image without ever concatenating float image channels. The
``/255`` and ``-0.5`` of the RGB normalisation are folded into that layer's weight and bias.
Later layers are 2x2 (or k x k) merges = ``space_to_depth`` + matmul, then flatten + dense.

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
from gtajax.learn.layers import F32, dense_apply, dense_init, patch_conv_init, relu, space_to_depth
from gtajax.render.packed import unpack_f32

SQRT2 = math.sqrt(2.0)


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Architecture of the actor-critic. Hashable, so it can be a static ``jit`` argument.

    Paper-sized model: ``PolicyConfig(gru_size=256, backbone=(256, 256))``.
    """

    image_size: int = 32
    """Height = width of the input images (pixels). Must be divisible by the product of
    ``encoder_patches``."""
    use_mask: bool = False
    """Add the segmentation-feedback mask as a 5th image channel (RGB + depth + mask)."""
    encoder_patches: tuple[int, ...] = (4, 2)
    """Patch (= stride) of each conv layer: 4x4 patches, then a 2x2 merge."""
    encoder_channels: tuple[int, ...] = (16, 32)
    """Output channels of each conv layer (same length as ``encoder_patches``)."""
    encoder_dense: int = 256
    """Width of the dense layer after flattening the last conv map (0 = no dense layer)."""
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
    perception: bool = False
    """See through the frozen pretrained encoder (:mod:`gtajax.learn.perception`) instead of
    ``encoder_*``: its 8x8 feature map, gated per channel by the target (gated attention), with
    the feedback mask as one more channel, then one trainable 2x2 merge to
    ``perception_merge`` channels, flattened (plus ``encoder_dense``)."""
    perception_path: str = ""
    """The encoder file ('' = the shipped ``learn/data/perception-<image_size>.npz``)."""
    perception_merge: int = 32
    """Output channels of the trainable 2x2 merge over the gated feature map."""
    target_presence: bool = False
    """With ``perception``: also read the frozen encoder's own answer to "is the target in this
    patch?" — its object-presence head (pretrained on the training kitchens) at the target's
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
        if len(self.encoder_patches) != len(self.encoder_channels) or not self.encoder_patches:
            raise ValueError("encoder_patches and encoder_channels must be non-empty and of "
                             f"equal length, got {self.encoder_patches} / {self.encoder_channels}")
        if self.image_size % self.total_stride:
            raise ValueError(f"image_size {self.image_size} is not divisible by the encoder's "
                             f"total stride {self.total_stride}")
        if self.target_presence and not self.perception:
            raise ValueError("target_presence needs perception (it reads the frozen encoder's head)")

    @property
    def image_channels(self) -> int:
        """RGB + depth (+ mask)."""
        return 4 + int(self.use_mask)

    @property
    def total_stride(self) -> int:
        return math.prod(self.encoder_patches)

    @property
    def encoder_grid(self) -> int:
        if self.perception:
            return self.image_size // 8
        return self.image_size // self.total_stride

    @property
    def encoder_out(self) -> int:
        if self.encoder_dense:
            return self.encoder_dense
        if self.perception:
            return self.encoder_grid ** 2 * self.perception_merge
        return self.encoder_grid ** 2 * self.encoder_channels[-1]

    @property
    def gru_input_size(self) -> int:
        n = self.encoder_out + self.target_proj + 1 + (self.num_actions + 1)
        if self.perception:  # the whole-view flags (gru_inputs)
            n += int(self.use_mask) + int(self.target_presence)
        if self.use_feedback_scalar:
            n += 1
        if self.use_feedback_embedding:
            n += self.feedback_proj
        return n


# ----------------------------------------------------------------------------- init
def init_policy(key, cfg: PolicyConfig, perception_params=None):
    """Parameter pytree (nested dicts of float32 arrays). With ``cfg.perception`` the frozen
    encoder's weights are part of it (``params["perception"]``, loaded from
    ``cfg.perception_path`` unless given), so a checkpoint carries what its policy saw through;
    the policy reads them through ``stop_gradient``, so PPO never changes them."""
    keys = iter(jax.random.split(key, 16 + len(cfg.encoder_patches) + len(cfg.backbone)))
    if cfg.perception:
        return _init_perceiving(keys, cfg, perception_params)
    enc = {}
    k0, c0 = cfg.encoder_patches[0], cfg.encoder_channels[0]
    # First layer: one conv over RGB-D(-M), stored as per-modality row blocks of the same
    # orthogonal [k*k*C, c0] matrix (rows ordered (dy, dx, c) within each block).
    w0 = patch_conv_init(next(keys), k0, cfg.image_channels, c0)["w"]
    w0 = w0.reshape(k0, k0, cfg.image_channels, c0)
    enc["conv0"] = {
        "w_rgb": w0[:, :, 0:3].reshape(k0 * k0 * 3, c0),
        "w_depth": w0[:, :, 3:4].reshape(k0 * k0, c0),
        "b": jnp.zeros((c0,), F32),
    }
    if cfg.use_mask:
        enc["conv0"]["w_mask"] = w0[:, :, 4:5].reshape(k0 * k0, c0)
    c_prev = c0
    for i, (k, c) in enumerate(zip(cfg.encoder_patches[1:], cfg.encoder_channels[1:]), start=1):
        enc[f"conv{i}"] = patch_conv_init(next(keys), k, c_prev, c)
        c_prev = c
    if cfg.encoder_dense:
        enc["dense"] = dense_init(next(keys), cfg.encoder_grid ** 2 * c_prev, cfg.encoder_dense)
    return _init_core(keys, cfg, {"encoder": enc})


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


def _init_perceiving(keys, cfg: PolicyConfig, pp) -> dict:
    if pp is None:
        pp, _, _ = perception_lib.load(cfg.perception_path or None, cfg.image_size)
    c = int(pp["conv3"]["b"].shape[0])  # the frozen feature map's channels
    enc = {"gate": dense_init(next(keys), cfg.target_proj, c, gain=1.0),
           "merge": patch_conv_init(next(keys), 2, c + int(cfg.use_mask) + int(cfg.target_presence),
                                    cfg.perception_merge)}
    if cfg.encoder_dense:
        enc["dense"] = dense_init(next(keys), cfg.encoder_grid ** 2 * cfg.perception_merge, cfg.encoder_dense)
    params = {"perception": jax.tree.map(jnp.asarray, pp), "encoder": enc}
    return _init_core(keys, cfg, params)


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
def normalise_depth(depth):
    """metres -> ``(clip(d, 0, 5)/5 - 0.5)/0.25`` (mean 0.5, std 0.25 of the original)."""
    return jnp.clip(depth.astype(F32), 0.0, 5.0) * (1.0 / (5.0 * 0.25)) - 0.5 / 0.25


def encode_image(enc, cfg: PolicyConfig, rgb, depth, mask=None):
    """``rgb [N,H,W,3] uint8``, ``depth [N,H,W]``, ``mask [N,H,W]`` -> features ``[N, F]``."""
    n = rgb.shape[0]
    k0 = cfg.encoder_patches[0]
    p0 = enc["conv0"]
    # RGB: transpose bytes, convert once; fold /255 and -0.5 into weight and bias.
    x_rgb = space_to_depth(rgb, k0).astype(F32)
    w_rgb = p0["w_rgb"] * (1.0 / 255.0)
    bias = p0["b"] - 0.5 * jnp.sum(p0["w_rgb"], axis=0)
    h = x_rgb @ w_rgb
    h = h + space_to_depth(normalise_depth(depth)[..., None], k0) @ p0["w_depth"]
    if cfg.use_mask:
        if mask is None:
            raise ValueError("PolicyConfig.use_mask is set but obs has no 'mask'")
        h = h + space_to_depth(jnp.asarray(mask, F32)[..., None], k0) @ p0["w_mask"]
    h = relu(h + bias)
    return _encoder_tail(enc, cfg, h, n)


def _encoder_tail(enc, cfg: PolicyConfig, h, n):
    """The conv layers after the first (2×2 merges …), flatten, optional dense."""
    for i, k in enumerate(cfg.encoder_patches[1:], start=1):
        p = enc[f"conv{i}"]
        h = relu(space_to_depth(h, k) @ p["w"] + p["b"])
    h = h.reshape(n, -1)
    if cfg.encoder_dense:
        h = relu(dense_apply(enc["dense"], h))
    return h


def _prev_action_onehot(cfg: PolicyConfig, prev_action, reset):
    a = jnp.asarray(prev_action, jnp.int32)
    none = (a < 0) | (a >= cfg.num_actions)
    if reset is not None:
        none = none | (jnp.asarray(reset, F32) > 0.5)
    a = jnp.where(none, cfg.num_actions, a)
    return jax.nn.one_hot(a, cfg.num_actions + 1, dtype=F32)


def encode_pixels(enc, cfg: PolicyConfig, pixels, mask_gate=None):
    """:func:`encode_image` straight from packed frames (``gtajax.render.packed``): ``pixels
    [N,H,W] uint32`` (RGB565 | depth mm | target bit) or the same in patch order ``[N,H/k,W/k,
    k*k]`` (:func:`patch_pixels`), ``mask_gate [N] bool`` (the mask channel is ``target bit &
    mask_gate``; required when ``cfg.use_mask``).

    Equal to ``encode_image(unpack_rgb(px), unpack_depth(px), unpack_mask(px) & gate)`` up to
    float summation order, but faster: one ``space_to_depth`` of the 4-byte pixels, the channels
    decoded in patch layout and fused into ONE first-layer matmul (K = k*k*channels) instead of
    a uint8 transpose, a float transpose per modality and one skinny matmul per modality.
    """
    n = pixels.shape[0]
    k0 = cfg.encoder_patches[0]
    pixels = jnp.asarray(pixels, jnp.uint32)
    if pixels.ndim == 4:  # already in patch order (see patch_pixels)
        x = pixels
    else:
        x = space_to_depth(pixels[..., None], k0)  # [N, h, w, kk]
    gate = None if mask_gate is None else jnp.asarray(mask_gate, jnp.bool_)[:, None, None, None]
    chans, w, bias = _first_layer_terms(enc["conv0"], cfg, x, gate)
    h = relu(jnp.concatenate(chans, axis=-1) @ w + bias)
    return _encoder_tail(enc, cfg, h, n)


def _first_layer_terms(p0, cfg: PolicyConfig, x, gate):
    """The first layer's operands from packed pixels ``x`` (uint32, one patch position per
    element, any layout): the decoded channels (R, G, B, depth[, mask]; each shaped like ``x``),
    their weight blocks stacked ``[channels*k*k, c0]`` (rows (channel, dy, dx)) and the bias, with
    RGB's ``/255`` and ``-0.5`` folded in. ``gate``: ``mask_gate`` broadcastable to ``x``."""
    kk = cfg.encoder_patches[0] ** 2
    c0 = p0["b"].shape[0]
    r, g, b, depth = unpack_f32(x)
    chans = [r, g, b, normalise_depth(depth)]
    w_rgb = p0["w_rgb"].reshape(kk, 3, c0) * (1.0 / 255.0)
    ws = [w_rgb[:, 0], w_rgb[:, 1], w_rgb[:, 2], p0["w_depth"]]
    if cfg.use_mask:
        if gate is None:
            raise ValueError("PolicyConfig.use_mask is set but obs has no 'mask_gate'")
        chans.append(((x >> 31) == 1).__and__(gate).astype(F32))
        ws.append(p0["w_mask"])
    bias = p0["b"] - 0.5 * jnp.sum(p0["w_rgb"], axis=0)
    return chans, jnp.concatenate(ws, axis=0), bias


def patch_pixels(pixels, k: int):
    """Packed frames ``[..., H, W]`` -> patch order ``[..., H/k, W/k, k*k]``, which
    :func:`encode_pixels` takes as is (its ``space_to_depth`` done ahead). The PPO update does
    this once per rollout so that the 4 epochs' first layers read their input contiguously."""
    lead, (h, w) = pixels.shape[:-2], pixels.shape[-2:]
    x = space_to_depth(pixels.reshape((-1, h, w, 1)), k)
    return x.reshape(lead + x.shape[1:])


def patch_pixels_kmajor(pixels, k: int):
    """Packed frames ``[..., H, W]`` -> ``[k*k, ..., H/k, W/k]``: the position inside the k x k
    patch leads (rows ``dy*k + dx``), the layout :func:`encode_pixels_kmajor` reads. The PPO
    update does this once per rollout."""
    lead, (h, w) = pixels.shape[:-2], pixels.shape[-2:]
    if h % k or w % k:
        raise ValueError(f"patch_pixels_kmajor: frame {(h, w)} not divisible by patch {k}")
    x = pixels.reshape(lead + (h // k, k, w // k, k))
    n = len(lead)
    x = jnp.transpose(x, (n + 1, n + 3) + tuple(range(n)) + (n, n + 2))
    return x.reshape((k * k,) + lead + (h // k, w // k))


def encode_pixels_kmajor(enc, cfg: PolicyConfig, xk, mask_gate=None):
    """:func:`encode_pixels` with the features channel-major: ``xk [k*k, N, h, w] uint32``
    (:func:`patch_pixels_kmajor`), ``mask_gate [N]`` -> ``[N, F]``, equal up to float rounding.

    Why: the gradient of a patch conv is ``dW = X^T dY`` with X of N*h*w rows and a few
    columns. With X stored rows-of-samples, XLA's CPU matmul transposes and packs the whole of
    X for it; stored channel-major (``[K, N*h*w]``) it is a plain matmul. On the default 32 px
    encoder this makes the encoder's forward + backward ≈ 1.5x faster (docs/choices.md).
    Every conv layer runs as ``W^T [C_out, K] @ X [K, N*h*w]``; the last map is transposed to
    ``[N, (y, x, c)]``, the flatten order of :func:`encode_pixels`."""
    kk, n = xk.shape[0], xk.shape[1]
    k0 = cfg.encoder_patches[0]
    if kk != k0 * k0:
        raise ValueError(f"encode_pixels_kmajor: {kk} patch rows, the first layer's patch is {k0}x{k0}")
    x = jnp.asarray(xk, jnp.uint32)
    gh, gw = x.shape[2], x.shape[3]
    gate = None if mask_gate is None else jnp.asarray(mask_gate, jnp.bool_)[None, :, None, None]
    chans, w, bias = _first_layer_terms(enc["conv0"], cfg, x, gate)
    xs = jnp.concatenate(chans, axis=0).reshape(len(chans) * kk, n * gh * gw)  # rows (channel, dy, dx)
    h = relu(w.T @ xs + bias[:, None])  # [c0, N*gh*gw]
    c = bias.shape[0]
    for i, k in enumerate(cfg.encoder_patches[1:], start=1):
        p = enc[f"conv{i}"]
        h = h.reshape(c, n, gh // k, k, gw // k, k).transpose(3, 5, 0, 1, 2, 4)  # rows (dy, dx, c)
        gh, gw = gh // k, gw // k
        h = relu(p["w"].T @ h.reshape(k * k * c, n * gh * gw) + p["b"][:, None])
        c = p["b"].shape[0]
    h = h.reshape(c, n, gh * gw).transpose(1, 2, 0).reshape(n, gh * gw * c)
    if cfg.encoder_dense:
        h = relu(dense_apply(enc["dense"], h))
    return h


def _encode_obs(params, cfg: PolicyConfig, obs):
    if "pixels_kmajor" in obs:
        return encode_pixels_kmajor(params["encoder"], cfg, obs["pixels_kmajor"], obs.get("mask_gate"))
    if "pixels" in obs and "rgb" not in obs:
        return encode_pixels(params["encoder"], cfg, obs["pixels"], obs.get("mask_gate"))
    return encode_image(params["encoder"], cfg, obs["rgb"], obs["depth"], obs.get("mask"))


def gru_inputs(params, cfg: PolicyConfig, obs, reset=None):
    """Everything before the GRU, for a flat batch ``[N, ...]`` -> ``[N, gru_input_size]``.

    The image comes from ``rgb``/``depth``/``mask`` or, when ``rgb`` is absent, from packed
    ``pixels`` (+ ``mask_gate``), see :func:`encode_pixels`."""
    if "target_index" in obs:  # project the few target names once, then gather (same numbers)
        table = relu(dense_apply(params["target"], obs["target_rows"].astype(F32)))
        target = jnp.take(table, jnp.asarray(obs["target_index"], jnp.int32), axis=0)
    else:
        target = relu(dense_apply(params["target"], obs["target_embedding"].astype(F32)))
    summary = []  # whole-view flags the GRU reads directly (perception path)
    if cfg.perception:
        f = obs["percept"] if "percept" in obs else percept(params, obs["pixels"])
        mp = mask_patches(obs["pixels"], obs["mask_gate"], f.shape[1]) if cfg.use_mask else None
        pr = presence_map(params, f, jnp.asarray(obs["target_index"], jnp.int32)) if cfg.target_presence else None
        image = encode_percept(params, cfg, f, target, mp, pr)
        if cfg.use_mask:
            summary.append(mp.max(axis=(1, 2))[:, None])
        if cfg.target_presence:
            summary.append(pr.max(axis=(1, 2))[:, None])
    else:
        image = _encode_obs(params, cfg, obs)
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
    kmajor = obs_seq.pop("pixels_kmajor", None)  # [k*k, T, B, h, w]: the patch axis leads
    rows = obs_seq.pop("target_rows", None)  # [C, E]: not per step
    flat = jax.tree_util.tree_map(lambda x: x.reshape((t * b,) + x.shape[2:]), obs_seq)
    if kmajor is not None:
        flat["pixels_kmajor"] = kmajor.reshape((kmajor.shape[0], t * b) + kmajor.shape[3:])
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
