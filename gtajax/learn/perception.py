"""The frozen perception encoder: gtajax's stand-in for the paper's frozen ImageNet ResNet-18s.

The paper (§III-B) encoded RGB and depth with ResNet-18s pretrained on ImageNet and kept frozen
during RL. No pretrained weights can be downloaded here, and a small CNN trained from scratch by
RL on 32 px frames never learned to recognise the target (the Baseline memorised one peek per
kitchen, docs/design.md §6). The analogue is an encoder pretrained *on the training kitchens' own
renders* to predict what the renderer knows — every 4x4 patch's semantic-class histogram (the
static classes and the seven objects), its mean depth and which objects it shows — and then frozen
(``python -m gtajax.pretrain`` makes it; the package ships ``data/perception-32.npz``).

Architecture (patch-matmul, as the policy's own encoder; 32 px in, an 8x8 map out)::

    packed pixels -> R, G, B, depth  [32, 32, 4]
    2x2 patch conv            -> [16, 16, c1]
    2x2 merge                 -> [ 8,  8, c2]
    3x3 conv (zero padded)    -> [ 8,  8, c3]    = the features the policy reads (frozen)
    per-patch linear heads    -> class logits [8, 8, NUM_CLASSES], depth [8, 8],
                                 object presence logits [8, 8, 7]

The receptive field of a feature is 12x12 pixels: enough to tell a flat yellow sponge from a
round yellow apple, which colour alone cannot (the palettes overlap, world/objects.py).
Parameters are a plain dict of float32 arrays, saved as ``.npz`` (no pickles).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.atomic import atomic_write
from gtajax.learn.layers import F32, dense_init, relu, space_to_depth
from gtajax.learn.pytree import flatten_tree
from gtajax.render.packed import unpack_f32
from gtajax.world.objects import NUM_CATEGORIES, NUM_CLASSES

DATA_DIR = os.path.join(os.path.dirname(__file__), "data")
FORMAT = "gtajax-perception-v1"


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    """Shape of the frozen encoder (hashable)."""

    image_size: int = 32
    channels: tuple[int, int, int] = (16, 32, 32)
    """Output channels of the 2x2 patch conv, the 2x2 merge and the 3x3 conv."""
    num_classes: int = NUM_CLASSES

    @property
    def grid(self) -> int:
        return self.image_size // 4

    @property
    def features(self) -> int:
        return self.channels[-1]


def default_path(image_size: int) -> str:
    return os.path.join(DATA_DIR, f"perception-{image_size}.npz")


def init_perception(key, cfg: PerceptionConfig) -> dict:
    c1, c2, c3 = cfg.channels
    k = jax.random.split(key, 5)
    return {"conv1": dense_init(k[0], 2 * 2 * 4, c1), "conv2": dense_init(k[1], 2 * 2 * c1, c2),
            "conv3": dense_init(k[2], 9 * c2, c3),
            "cls": dense_init(k[3], c3, cfg.num_classes, gain=1.0), "depth": dense_init(k[4], c3, 1, gain=1.0),
            "objects": dense_init(jax.random.fold_in(key, 5), c3, NUM_CATEGORIES, gain=1.0)}


def decode(pixels):
    """Packed frames ``[N, H, W] uint32`` -> ``[N, H, W, 4]`` float: RGB in [-0.5, 0.5], depth
    normalised as the policy's (``(clip(d, 0, 5)/5 - 0.5)/0.25``)."""
    *rgb, d = unpack_f32(jnp.asarray(pixels, jnp.uint32))
    rgb = [c * (1.0 / 255.0) - 0.5 for c in rgb]
    d = jnp.clip(d, 0.0, 5.0) * (1.0 / (5.0 * 0.25)) - 2.0
    return jnp.stack(rgb + [d], axis=-1)


def _conv3x3(p, h):
    """Zero-padded 3x3 convolution; ``p["w"]`` is ``[9*C, C']`` in (dy, dx, c) order.

    XLA's convolution rather than one matmul over the 9 shifted copies concatenated, which the
    CPU backend runs several times slower (same weights, same sums; docs/choices.md, "Measured
    reasons")."""
    w = p["w"].reshape(3, 3, h.shape[-1], -1)
    y = jax.lax.conv_general_dilated(h, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    return y + p["b"]


def features(pp: dict, pixels):
    """Packed frames ``[N, H, W]`` -> the frozen feature map ``[N, H/4, W/4, c3]``."""
    x = decode(pixels)
    h = relu(space_to_depth(x, 2) @ pp["conv1"]["w"] + pp["conv1"]["b"])
    h = relu(space_to_depth(h, 2) @ pp["conv2"]["w"] + pp["conv2"]["b"])
    return relu(_conv3x3(pp["conv3"], h))


def heads(pp: dict, feats):
    """Feature map -> (class logits ``[..., NUM_CLASSES]``, normalised depth ``[...]``, object
    presence logits ``[..., NUM_CATEGORIES]``: does the patch show any pixel of that category)."""
    return (feats @ pp["cls"]["w"] + pp["cls"]["b"], (feats @ pp["depth"]["w"] + pp["depth"]["b"])[..., 0],
            feats @ pp["objects"]["w"] + pp["objects"]["b"])


def patch_targets(classes, pixels, num_classes: int = NUM_CLASSES):
    """What the encoder is trained to predict, per 4x4 patch: the class histogram ``[N, h, w, C]``
    (fractions summing to 1) and the mean normalised depth ``[N, h, w]``."""
    n, hh, ww = classes.shape
    onehot = jax.nn.one_hot(classes.astype(jnp.int32), num_classes, dtype=F32)
    hist = onehot.reshape(n, hh // 4, 4, ww // 4, 4, num_classes).mean(axis=(2, 4))
    d = decode(pixels)[..., 3].reshape(n, hh // 4, 4, ww // 4, 4).mean(axis=(2, 4))
    return hist, d


# ----------------------------------------------------------------------------- files
def params_digest(pp: dict) -> str:
    """A short content hash of the weights (recorded in a run's config and checkpoint)."""
    h = hashlib.sha256()
    flat = flatten_tree(pp)
    for name in sorted(flat):
        a = np.ascontiguousarray(flat[name], np.float32)
        h.update(name.encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def save(path: str, pp: dict, cfg: PerceptionConfig, meta: dict) -> None:
    """Weights + config + ``meta`` (how they were made, their accuracy) in one ``.npz``, atomically."""
    arrays = {k: np.asarray(v) for k, v in flatten_tree(pp).items()}
    info = dict(meta, format=FORMAT, config=dataclasses.asdict(cfg), digest=params_digest(pp))
    arrays["__meta__"] = np.frombuffer(json.dumps(info, sort_keys=True).encode(), np.uint8)
    atomic_write(path, lambda f: np.savez(f, **arrays))


def load(path: str | None = None, image_size: int = 32) -> tuple[dict, PerceptionConfig, dict]:
    """``(params, config, meta)`` of a saved encoder; ``ValueError`` with one line when missing or
    not an encoder file."""
    path = path or default_path(image_size)
    if not os.path.isfile(path):
        raise ValueError(f"no pretrained perception encoder at {path} (for {image_size} px); make one with "
                         f"python -m gtajax.pretrain resolution={image_size} out={path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["__meta__"]).decode())
            arrays = {k: np.asarray(z[k], np.float32) for k in z.files if k != "__meta__"}
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user-facing error
        raise ValueError(f"{path} is not a perception encoder file ({type(e).__name__})") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path} is not a perception encoder file (format {meta.get('format')!r})")
    c = meta["config"]
    cfg = PerceptionConfig(image_size=int(c["image_size"]), channels=tuple(c["channels"]),
                           num_classes=int(c["num_classes"]))
    if cfg.image_size != image_size:
        raise ValueError(f"{path} is an encoder for {cfg.image_size} px, not {image_size} px")
    pp: dict = {}
    for name, a in arrays.items():
        layer, k = name.split("/")
        pp.setdefault(layer, {})[k] = jnp.asarray(a)
    return pp, cfg, meta
