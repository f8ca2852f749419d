"""Pretrain the frozen perception encoder on the training kitchens' own renders:
``python -m gtajax.pretrain [key=value ...]``.

The paper's agent saw the world through ImageNet ResNet-18s trained elsewhere and frozen
(§III-B). gtajax's analogue (docs/design.md §6): random walks through the **training kitchens
only** (the both-seen split's 10 kitchens, a fresh random placement of all seven objects every
episode) render packed RGB-D frames and their semantic classes; the encoder of
:mod:`gtajax.learn.perception` learns to predict every 4x4 patch's class histogram and mean depth
and which object categories it shows (cross-entropy, squared error and a per-category binary
cross-entropy; object patches weighted up because they are rare), with Adam.
Validation frames come from other random walks (another seed) in the same kitchens; the report
also scores the five test kitchens, which the encoder never saw.

    python -m gtajax.pretrain resolution=16
    python -m gtajax.pretrain kitchens=kitchen_06 resolution=16 frames=512 steps=50 out=/tmp/p16.npz

Writes the weights, the config, the command, the commit and the validation figures in one ``.npz``
(no pickles) and prints the figures: per-patch class accuracy (the majority class of the patch),
object-patch recall (patches at least a quarter covered by one object: does the presence head
name that object) and precision (of the presence head's calls, the share whose object is in the
patch), and the depth error.
"""
from __future__ import annotations

import dataclasses
import sys
import time

from gtajax.cli import UserError, git_commit, option, run_cli, start_line

if __name__ == "__main__" and not {"-h", "--help"} & set(sys.argv[1:]):
    start_line("gtajax.pretrain", "loading JAX, then random walks in the training kitchens")  # before JAX
import jax  # noqa: E402 - after the start line
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from gtajax.env.core import EnvConfig, ObjectNavEnv
from gtajax.env.splits import split_kitchens
from gtajax.learn import perception as P
from gtajax.learn.adam import adam_init, adam_update, linear_schedule
from gtajax.learn.config import image_size_problem
from gtajax.run.provenance import command_line
from gtajax.world.objects import NUM_CATEGORIES, OBJECT_CLASS_BASE


@dataclasses.dataclass
class PretrainArgs:
    """The keys of ``python -m gtajax.pretrain`` (``--help`` prints them)."""

    out: str = option("", "where to write the .npz ('' = gtajax/learn/data/perception-<resolution>.npz)")
    resolution: int = option(32, "image side in pixels (a multiple of 8)")
    kitchens: list[str] = option([], "kitchens of the random walks (empty = the training kitchens; then the report "
                                 "also scores the test kitchens)")
    envs: int = option(512, "parallel random walks")
    frames: int = option(131072, "training frames (a multiple of envs)")
    val_frames: int = option(16384, "validation frames")
    walk_steps: int = option(100, "episode length of a random walk")
    steps: int = option(4000, "Adam steps")
    batch: int = option(256, "frames per Adam step")
    lr: float = option(0.003, "Adam learning rate, decayed linearly to 0")
    object_weight: float = option(10.0, "loss weight of patches that show an object")
    seed: int = option(0, "PRNG seed (walks, initialisation, batches; validation walks use seed+1000)")


# random-walk action probabilities: MoveAhead, RotateLeft, RotateRight, LookUp, LookDown (no Stop)
WALK_PROBS = np.array([0.4, 0.2, 0.2, 0.1, 0.1], np.float32)


def random_walks(env, params, envs: int, steps: int, key, record):
    """``steps`` steps of ``envs`` random walks (``WALK_PROBS``, never Stop; the env auto-resets at
    its ``max_steps``): ``record(obs, info)`` of every step, stacked ``[steps, envs, ...]``."""
    logits = jnp.log(jnp.asarray(WALK_PROBS))

    @jax.jit
    def walk(key):
        k0, k1 = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, envs), params)

        def step(state, k):
            ka, ke = jax.random.split(k)
            a = jax.random.categorical(ka, logits, shape=(envs,)).astype(jnp.int32)
            obs, state, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ke, envs), state, a, params)
            return state, record(obs, info)

        return jax.lax.scan(step, state, jax.random.split(k1, steps))[1]

    return walk(key)


def collect(kitchens: tuple, resolution: int, envs: int, frames: int, walk_steps: int, seed: int):
    """Random walks in ``kitchens``: ``(pixels [N, H, W] uint32, classes [N, H, W] uint8)``."""
    env = ObjectNavEnv(EnvConfig(split="both_seen", feedback="none", teacher=0.0, resolution=resolution,
                                 max_steps=walk_steps, kitchens=tuple(kitchens), info_classes=True))
    px, cls = random_walks(env, env.default_params(), envs, max(1, frames // envs), jax.random.PRNGKey(seed),
                           lambda obs, info: (obs["pixels"], info["classes"]))
    px, cls = px.reshape((-1,) + px.shape[2:]), cls.reshape((-1,) + cls.shape[2:])
    return np.asarray(px), np.asarray(cls)


def _loss(pp, px, cls, object_weight):
    hist, d = P.patch_targets(cls, px)
    logits, dpred, ologits = P.heads(pp, P.features(pp, px))
    ce = -jnp.sum(hist * jax.nn.log_softmax(logits), axis=-1)
    present = (hist[..., OBJECT_CLASS_BASE:OBJECT_CLASS_BASE + NUM_CATEGORIES] > 0).astype(jnp.float32)
    w = jnp.where(jnp.any(present > 0, axis=-1), object_weight, 1.0)
    # presence: binary cross-entropy per category, positives weighted up (they are rare)
    bce = -(object_weight * present * jax.nn.log_sigmoid(ologits) + (1 - present) * jax.nn.log_sigmoid(-ologits))
    return (jnp.sum(w * ce) / jnp.sum(w) + jnp.mean(jnp.square(dpred - d))
            + jnp.mean(jnp.sum(bce, axis=-1)))


def evaluate(pp, px, cls, chunk: int = 2048) -> dict:
    """Validation figures (see the module docstring) over frames ``px``/``cls``."""

    @jax.jit
    def counts(px, cls):
        hist, d = P.patch_targets(cls, px)
        logits, dpred, ologits = P.heads(pp, P.features(pp, px))
        pred = jnp.argmax(logits, -1)
        major = jnp.argmax(hist, -1)
        objs = hist[..., OBJECT_CLASS_BASE:OBJECT_CLASS_BASE + NUM_CATEGORIES]
        obj_major = jnp.argmax(objs, -1)
        covered = jnp.max(objs, -1) >= 0.25
        said = ologits > 0  # the presence head says: this category is in the patch
        hit = jnp.take_along_axis(said, obj_major[..., None], -1)[..., 0]
        return jnp.stack([
            jnp.sum(pred == major), jnp.float32(pred.size),
            jnp.sum(covered & hit), jnp.sum(covered),
            jnp.sum(said & (objs > 0)), jnp.sum(said),
            jnp.sum(jnp.abs(dpred - d)) * 1.25,  # normalised units -> metres (std 0.25 of 5 m)
        ]).astype(jnp.float32)

    tot = np.zeros(7, np.float64)
    for i in range(0, len(px) - chunk + 1, chunk):
        tot += np.asarray(counts(px[i:i + chunk], cls[i:i + chunk]), np.float64)
    return {"patch_accuracy": tot[0] / tot[1], "object_recall": tot[2] / max(tot[3], 1),
            "object_precision": tot[4] / max(tot[5], 1), "depth_mae_m": tot[6] / tot[1],
            "object_patches": int(tot[3]), "patches": int(tot[1])}


def train_encoder(px, cls, cfg: P.PerceptionConfig, steps: int, batch: int, lr: float,
                  object_weight: float, seed: int, log=print):
    pp = P.init_perception(jax.random.PRNGKey(seed), cfg)
    opt = adam_init(pp)
    sched = linear_schedule(lr, steps)
    grad = jax.value_and_grad(_loss)
    n = len(px)
    chunk = 50  # Adam steps per compiled call (one scan; the host loop only slices and logs)

    @jax.jit
    def run(pp, opt, xs, cs):
        def one(carry, xc):
            pp, opt = carry
            loss, g = grad(pp, xc[0], xc[1], object_weight)
            pp, opt = adam_update(g, opt, pp, sched(opt["count"]))
            return (pp, opt), loss
        (pp, opt), losses = jax.lax.scan(one, (pp, opt), (xs, cs))
        return pp, opt, jnp.mean(losses)

    rng = np.random.default_rng(seed)
    # frames that show an object (at least 4 pixels) are drawn 4x as often: random walks see
    # objects rarely, and recognising them is what the encoder is for
    shows = ((cls >= OBJECT_CLASS_BASE) & (cls < OBJECT_CLASS_BASE + NUM_CATEGORIES)).sum(axis=(1, 2)) >= 4
    prob = np.where(shows, 4.0, 1.0)
    prob /= prob.sum()
    t0 = time.time()
    for s in range(0, steps, chunk):
        k = min(chunk, steps - s)
        idx = rng.choice(n, size=(k, batch), p=prob)
        pp, opt, loss = run(pp, opt, jnp.asarray(px[idx]), jnp.asarray(cls[idx]))
        if (s // chunk) % 10 == 0 or s + k >= steps:
            log(f"  step {s + k}/{steps}  loss {float(loss):.4f}  ({time.time() - t0:.0f} s)")
    return pp


def _run(a: dict, command: str) -> int:
    res = int(a["resolution"])
    if (problem := image_size_problem(res)):  # an encoder no policy could load
        raise UserError(f"resolution={res} {problem}")
    for k in ("envs", "frames", "val_frames", "walk_steps", "steps", "batch"):
        if int(a[k]) <= 0:
            raise UserError(f"{k} must be a positive integer, got {a[k]}")
    kitchens = tuple(x for x in a["kitchens"] if x) or tuple(split_kitchens("both_seen"))
    out = str(a["out"]) or P.default_path(res)
    t0 = time.time()
    print(f"pretrain: random walks in {len(kitchens)} training kitchens at {res} px ...", flush=True)
    px, cls = collect(kitchens, res, int(a["envs"]), int(a["frames"]), int(a["walk_steps"]), int(a["seed"]))
    vpx, vcls = collect(kitchens, res, int(a["envs"]), int(a["val_frames"]), int(a["walk_steps"]),
                        int(a["seed"]) + 1000)
    print(f"  {len(px)} training / {len(vpx)} validation frames ({time.time() - t0:.0f} s)", flush=True)
    cfg = P.PerceptionConfig(image_size=res)
    pp = train_encoder(px, cls, cfg, int(a["steps"]), int(a["batch"]), float(a["lr"]),
                       float(a["object_weight"]), int(a["seed"]))
    val = evaluate(pp, vpx, vcls, chunk=min(2048, len(vpx)))
    report = {"validation": val}
    if not a["kitchens"]:  # the five test kitchens: never seen in pretraining
        tpx, tcls = collect(tuple(split_kitchens("unseen_scenes")), res, int(a["envs"]), int(a["val_frames"]),
                            int(a["walk_steps"]), int(a["seed"]) + 2000)
        report["test_kitchens"] = evaluate(pp, tpx, tcls, chunk=min(2048, len(tpx)))
    for name, r in report.items():
        print(f"  {name}: patch accuracy {r['patch_accuracy']:.3f}, object recall {r['object_recall']:.3f}, "
              f"object precision {r['object_precision']:.3f}, depth MAE {r['depth_mae_m']:.3f} m "
              f"({r['object_patches']} object patches)")
    meta = {"command": command, "commit": git_commit(),
            "kitchens": list(kitchens), "args": _recorded(a), **report,
            "seconds": round(time.time() - t0, 1)}
    P.save(out, pp, cfg, meta)
    print(f"wrote {out} (digest {P.params_digest(pp)}, {time.time() - t0:.0f} s)")
    return 0


def _recorded(a: dict) -> dict:
    """The keys as the encoder file records them (lists as their a,b text, as before the key table)."""
    return {k: ",".join(v) if isinstance(v, list) else v for k, v in a.items() if k != "out"}


def main(argv=None) -> int:
    # the command as it was given (shell-quoted), by the shell or by a caller's ``argv``
    command = command_line("gtajax.pretrain", sys.argv[1:] if argv is None else argv)
    return run_cli(__doc__, PretrainArgs, argv, lambda a: _run(a, command), errors=(ValueError,))


if __name__ == "__main__":
    sys.exit(main())
