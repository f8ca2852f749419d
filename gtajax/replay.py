"""``python -m gtajax.replay`` — record episodes (or training curves) into a rerun ``.rrd`` file.

Episodes::

    python -m gtajax.replay policy=scripted kitchen=kitchen_01 object=Apple episodes=3 out=replay.rrd
    python -m gtajax.replay run=runs/<name> kitchen=kitchen_11 object=Cup out=replay.rrd
    rerun replay.rrd                                   # view it (or spawn=true where a viewer exists)

Training curves (every numeric field of ``<run>/metrics.jsonl`` on an ``env_steps`` timeline)::

    python -m gtajax.replay metrics=runs/<name> out=curves.rrd

Keys: ``run`` (a run folder; its checkpoint's policy acts), ``policy`` (``scripted`` — the
default —, ``random`` or ``wander``; only without ``run``), ``kitchen`` (a built-in name or a
kitchen file; default: the split's first kitchen), ``object`` (category, default Apple),
``split``, ``feedback``, ``teacher`` (η), ``resolution`` (default 64), ``episodes`` (3), ``seed``,
``max_steps`` (500), ``out``, ``spawn`` (open the viewer on the file where one exists),
``metrics`` (a run folder or a ``metrics.jsonl``: curves mode).

Policies: ``random`` draws every action uniformly (episodes end at the first random Stop, after
about 7 steps); ``wander`` draws uniformly among all actions but Stop, so an episode runs to
``max_steps`` (the worst case of the file size); ``scripted`` is an oracle that knows the
target's slot: it walks a shortest action sequence (breadth-first over the poses cell × yaw ×
pitch, so turns and looks count) to a pose within 1.0 m of the target's centre from which the
target's slot is in view (``scene.visible``), Asks once where the method has Ask, then Stops;
if the rendered frame does not show the target at that pose it drops the pose and replans.

What is recorded (one subtree per episode, on the ``step`` timeline; step 0 is the reset's
observation, step ``t`` the one after the ``t``-th action)::

    /                               AnnotationContext naming every class (ALL_CLASSES), static
    kitchen/voxels                  surface voxels (an empty 6-neighbour; no ceiling) as Boxes3D,
                                    runs of one material merged, coloured by material, static
    kitchen/navigable               the navigable cell centres, static
    summary                         TextDocument: a table of all episodes, static
    episode_<i>/objects             the placed objects' boxes (labels), static
    episode_<i>/objects/target      the target's box, enlarged and highlighted, static
    episode_<i>/success_cells       cells from which the scripted oracle may succeed, static
    episode_<i>/camera              Transform3D per step (Pinhole static: it never changes)
    episode_<i>/camera/rgb          EncodedImage (JPEG) per step
    episode_<i>/camera/depth        DepthImage (float16 metres, meter=1.0) per step
    episode_<i>/camera/classes      SegmentationImage per step
    episode_<i>/feedback/mask       segmentation/noisy: SegmentationImage (1 = target, shown by
                                    the teacher), per step; zeros without an answered Ask
    episode_<i>/feedback/value      binary: Scalars (−1 / 0 / 1) per step
    episode_<i>/feedback/sentence   language: TextLog per step
    episode_<i>/trajectory          LineStrips3D of the cells visited, at step 0 and at every
                                    step that moved the agent (the viewer holds the latest)
    episode_<i>/phi                 Points3D of the slots P_s (positions static); colours per
                                    step from Φ through ``phi_colours`` (dark blue 0 → yellow 1)
    episode_<i>/lambda              Scalars λ per step (λ₀ at step 0)
    episode_<i>/dlambda             Scalars Δλ per action
    episode_<i>/actions             TextLog per action: ``<t> <Action>``; Asks add their kinds
                                    (``[consecutive, vapid, insignificant]``) at level WARN
    episode_<i>/summary             TextDocument at the final step (success, SPL, Asks …)

Because the env auto-resets, the step that ends an episode returns the *next* episode's frame
and Φ; the final step's frame is therefore re-rendered (``gtajax.render.frame.render``) from the
pose the last action reached, its Φ recomputed with ``gtajax.uncertainty.update`` from the same
inputs the env uses, and its feedback derived from that frame (noisy masks: the clean mask).
Episodes use keys ``episode_key(seed, i)`` (a fresh reset each), so a replay is reproducible.

Size: RGB is JPEG (quality 85), depth float16, static things logged once, the kitchen's
surface voxels merged into about 1,300 boxes.  Measured on kitchen_01 with the ``wander``
policy: a 500-step episode is 0.62 MB at 32 px and 1.06 MB at 64 px; the stated bound
``size_bound(steps, resolution)`` gives 1.26 MB and 2.80 MB (the tests hold it at 32 px).
Chunks are cut by size only (see ``_open_recording``), so the size does not depend on the load.
"""

from __future__ import annotations

import contextlib
import datetime
import functools
import json
import math
import os
import shutil
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import numpy as np

from gtajax import progress
from gtajax.atomic import atomic_path, temp_name

DEFAULTS: dict[str, object] = {
    "run": "",
    "policy": "",
    "kitchen": "",
    "object": "Apple",
    "split": "both_seen",
    "feedback": "segmentation",
    "teacher": 1.0,
    "resolution": 64,
    "episodes": 3,
    "seed": 0,
    "max_steps": 500,
    "out": "",
    "spawn": False,
    "metrics": "",
}
POLICIES = ("scripted", "random", "wander")
JPEG_QUALITY = 85
FLOOR_Y = 0.03  # trajectory / cell markers just above the floor


def size_bound(steps: int, resolution: int) -> int:
    """Stated upper bound (bytes) of the ``.rrd`` of ONE episode of ``steps`` steps at
    ``resolution`` px: ``250 KB`` (kitchen, objects, statics) plus per step ``1 KB`` and
    ``1 B`` per pixel (JPEG RGB, float16 depth, classes and feedback mask, LZ4-compressed by
    rerun).  500 steps: 1.26 MB at 32 px, 2.80 MB at 64 px; measured on kitchen_01 with the
    ``wander`` policy: 0.62 MB and 1.06 MB (``docs/replay.md``)."""
    return int(250_000 + steps * (1_000 + resolution * resolution))


# =============================================================================================
# Policies (host side: one environment, Python ints)
# =============================================================================================


class PolicyInput(NamedTuple):
    t: int  # steps taken so far in this episode
    rng: np.random.Generator  # host randomness of the replay
    key: Any  # a jax PRNG key for this step (for a trained policy)
    obs: dict  # host observation, unbatched (numpy)
    obs_batch: dict | None  # device observation, batch of one, with the embeddings (policies with
    #                         ``wants_obs_batch = True`` only; None otherwise)
    state: Any  # host EnvState, unbatched (numpy): the oracle reads it


class RandomPolicy:
    """Uniform random actions (``include_stop=False``: the ``wander`` policy, never Stops)."""

    def __init__(self, num_actions: int, include_stop: bool = True):
        from gtajax.env.core import STOP

        self.actions = [a for a in range(num_actions) if include_stop or a != STOP]

    def begin(self, state):
        pass

    def act(self, x: PolicyInput) -> int:
        return int(x.rng.choice(self.actions))


class ScriptedPolicy:
    """The oracle of the module docstring: shortest action sequence to a pose that sees the target.

    Works on one kitchen's ``Scene`` (the env's only kitchen: global cell = local cell).
    """

    def __init__(self, scene, num_actions: int):
        from gtajax.env.core import ASK

        self.scene = scene
        self.has_ask = num_actions > ASK
        self.moves = np.asarray(scene.kitchen.moves)
        self.plan: list[int] = []
        self.bad: set[tuple[int, int, int]] = set()
        self.goals: set[tuple[int, int, int]] = set()
        self.asked = False

    def begin(self, state):
        from gtajax.render.visibility import SUCCESS_DISTANCE

        target = int(state.target)
        slot = int(state.placement.slot[target])
        centre = placed_objects(self.scene, state.placement)[2][target]
        near = _near(self.scene.cams, centre, SUCCESS_DISTANCE)  # the env's success distance test
        vis = self.scene.visible[:, slot].reshape(len(self.scene.cams), 4, 4)
        self.goals = {(int(c), int(y), int(p)) for c, y, p in zip(*np.nonzero(vis & near[:, None, None]))}
        self.bad = set()
        self.plan = []
        self.asked = False

    def _bfs(self, start):
        from gtajax.env.core import LOOK_DOWN, LOOK_UP, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT

        goals = self.goals - self.bad
        if not goals:
            return None
        prev = {start: None}
        q = deque([start])
        while q:
            s = q.popleft()
            if s in goals:
                path = []
                while prev[s] is not None:
                    s, a = prev[s]
                    path.append(a)
                return path[::-1]
            c, y, p = s
            for a, n in (
                (MOVE_AHEAD, (int(self.moves[c, y]), y, p)),
                (ROTATE_LEFT, (c, (y + 3) % 4, p)),
                (ROTATE_RIGHT, (c, (y + 1) % 4, p)),
                (LOOK_UP, (c, y, max(p - 1, 0))),
                (LOOK_DOWN, (c, y, min(p + 1, 3))),
            ):
                if n not in prev:
                    prev[n] = (s, a)
                    q.append(n)
        return None

    def act(self, x: PolicyInput) -> int:
        from gtajax.env.core import ASK, ROTATE_RIGHT, STOP

        s = x.state
        pose = (int(s.cell), int(s.yaw), int(s.pitch))
        if not self.plan:
            if pose in self.goals and pose not in self.bad:
                if bool(s.target_visible):
                    if self.has_ask and not self.asked:
                        self.asked = True
                        return ASK
                    return STOP
                self.bad.add(pose)  # the slot point is in view but no target pixel is: replan
            plan = self._bfs(pose)
            if plan is None:  # nothing left to try
                return ROTATE_RIGHT if not bool(s.target_visible) else STOP
            self.plan = plan
        return self.plan.pop(0)


class RunPolicy:
    """Adapter from the trainer's loaded policy to the replay's ``begin``/``act`` protocol.

    ``loaded`` is whatever ``gtajax.evaluate.load_run_policy(run_dir)`` returns; the
    contract assumed here (to be confirmed when the trainer lands): an object with
    ``initial_carry()`` and ``act(key, obs_batch, carry) -> (action, carry)``, where
    ``obs_batch`` is the env's observation for a batch of one with ``target_embedding`` (and
    ``feedback_embedding``) added by ``env.with_embeddings``; optionally ``env_overrides``, a
    dict of ``EnvConfig`` fields the agent was trained with (``feedback``, ``resolution`` …).
    """

    wants_obs_batch = True

    def __init__(self, loaded):
        self.loaded = loaded
        self.env_overrides = dict(getattr(loaded, "env_overrides", {}) or {})
        self.carry = None

    def begin(self, state):
        self.carry = self.loaded.initial_carry()

    def act(self, x: PolicyInput) -> int:
        action, self.carry = self.loaded.act(x.key, x.obs_batch, self.carry)
        return int(np.asarray(action).reshape(-1)[0])


def load_policy(run_dir) -> RunPolicy:
    """The policy of a run folder's checkpoint, through ``gtajax.evaluate.load_run_policy``.

    Kept apart on purpose: the trainer is written elsewhere; this is the one place to wire it.
    Raises ``UserError`` (one line) when the folder is missing, or when it has no checkpoint this
    gtajax can load (no file named like ``*ckpt*`` / ``*checkpoint*`` — the trainer writes
    ``checkpoint.npz`` —, the trainer's loader is absent, or it refuses the file).
    """
    from gtajax.cli import UserError

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserError(f"run folder {run_dir} does not exist")
    names = (p.name.lower() for pat in ("*", "*/*") for p in run_dir.glob(pat) if p.is_file())  # no deep walk
    if not any("ckpt" in n or "checkpoint" in n for n in names):
        raise UserError(f"run folder {run_dir} has no checkpoint")
    try:
        from gtajax.evaluate import load_run_policy
    except Exception as e:  # noqa: BLE001 - ImportError, or a trainer module that fails to import
        raise UserError(f"run folder {run_dir} has no checkpoint this gtajax can load "
                        f"(the run loader is unavailable: {e})") from None
    try:
        loaded = load_run_policy(run_dir)
    except Exception as e:  # noqa: BLE001 - a corrupt or foreign checkpoint can fail in any way
        raise UserError(f"run folder {run_dir} has no checkpoint this gtajax can load "
                        f"({type(e).__name__}: {e})") from None
    return RunPolicy(loaded)


# =============================================================================================
# Rollout: one episode of one environment, as host records
# =============================================================================================


@dataclass
class StepRecord:
    t: int  # 0 = reset observation; t = after the t-th action
    action: int | None
    rgb: np.ndarray  # uint8 [H, W, 3]
    depth: np.ndarray  # float32 [H, W]
    classes: np.ndarray  # uint8 [H, W]
    feedback: Any  # mask [H, W] uint8 | float (binary) | str (language) | None
    phi: np.ndarray  # float32 [|P_s|]
    lam: float
    cell: int
    yaw: int
    pitch: int
    moved: bool
    info: dict | None  # host info of the step (None at t = 0)
    episode: dict | None  # the episode's metrics, on the final record only
    state: Any  # host EnvState (at t = 0 and while not done: the env's; None on the final record)


def episode_key(seed: int, episode: int):
    """The jax key of episode ``episode`` of a replay with ``seed`` (reset, then per-step keys)."""
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(seed), episode)


def _host(tree, i=0):
    import jax

    return jax.tree.map(lambda x: np.asarray(x)[i], jax.device_get(tree))


@functools.lru_cache(maxsize=None)
def _jitted():
    """Small jitted helpers (one compile each, not one per primitive as eager jax would)."""
    import jax

    from gtajax import uncertainty as unc
    from gtajax.world.placement import object_boxes, object_colours

    def near(cams, centre, radius):
        return unc.distance(cams, centre[None]) <= radius

    def objects_of(slots, placement):
        lo, hi = object_boxes(slots, placement)
        return lo, hi, (lo + hi) / 2, object_colours(placement)

    return jax.jit(objects_of), jax.jit(near)


def placed_objects(scene, placement):
    """NumPy (lo, hi, centres, rgb), each [7, 3], of a placement's object boxes in ``scene``."""
    return tuple(np.asarray(x) for x in _jitted()[0](np.asarray(scene.slots, np.float32), placement))


def _near(cams, centre, radius):
    """Which cameras lie within ``radius`` of ``centre``: uncertainty.distance, the env's own test."""
    return np.asarray(_jitted()[1](np.asarray(cams, np.float32), np.asarray(centre, np.float32), np.float32(radius)))


_NOOP = -1  # an action outside [0, num_actions): a no-op step inside jit (gtajax.env.core)


def _batched(tree):
    import jax

    return jax.tree.map(lambda x: np.asarray(x)[None], tree)


def start_episode(env, params, key):
    """(obs, state, classes) of a fresh episode, batch of one, through the env's own auto-reset.

    A blank state one step short of ``max_steps`` is stepped with a no-op action: the step
    truncates it and returns the fresh episode (drawn by ``_fresh`` as ``reset`` would) with its
    frame's classes in ``info`` — so a replay compiles only ``step_batch_either`` (its steps keep
    their terminal view with the same compile), not ``reset_batch``
    and a separate classes render (10–20 s saved on 2 cores).  With ``max_steps == 1`` it falls
    back to ``reset_batch`` and ``gtajax.render.frame.render``.
    """
    import jax
    import jax.numpy as jnp

    if env.config.max_steps < 2:
        from gtajax.render.frame import render

        obs, state = env.reset_batch(key[None], params)
        h = _host(state)
        f = render(env.scenes[0], int(h.cell), int(h.yaw), int(h.pitch), h.placement)
        return obs, state, f.classes.astype(np.uint8)
    shapes = jax.eval_shape(env.reset, key, params)[1]
    blank = jax.tree.map(lambda x: np.zeros((1, *x.shape), x.dtype), shapes)
    blank = blank._replace(t=np.full((1,), env.config.max_steps - 1, np.int32))
    obs, state, _, done, info = env.step_batch_either(key[None], blank, jnp.full((1,), _NOOP, jnp.int32), params,
                                                      True)
    assert bool(np.asarray(done)[0])
    return obs, state, np.asarray(info["classes"][0], np.uint8)


def _feedback(env, obs) -> Any:
    cfg = env.config
    if "mask" in obs:
        return (np.asarray(obs["mask"]) > 0.5).astype(np.uint8)
    if "feedback" in obs:
        return float(obs["feedback"])
    if "feedback_index" in obs:
        from gtajax.env import language

        return language.load_language_table().sentences[int(obs["feedback_index"])]
    assert cfg.feedback == "none", cfg.feedback
    return None


def run_episode(env, params, policy, key, rng: np.random.Generator) -> Iterator[StepRecord]:
    """Yield the records of one episode (env has ONE kitchen; stepped as a batch of one)."""
    import jax
    import jax.numpy as jnp

    scene = env.scenes[0]
    n = len(scene.slots)
    k_reset, k_steps = jax.random.split(key)
    obs, state, classes0 = start_episode(env, params, k_reset)
    h_obs, h_state = _host(obs), _host(state)
    policy.begin(h_state)
    rec = StepRecord(0, None, h_obs["rgb"], h_obs["depth"], classes0, _feedback(env, h_obs),
                     h_state.phi[:n].astype(np.float32), float(h_state.lambda0), int(h_state.cell), int(h_state.yaw),
                     int(h_state.pitch), False, None, None, h_state)
    yield rec
    t = 0
    while True:
        k_t = jax.random.fold_in(k_steps, t)
        k_act, k_env = jax.random.split(k_t)
        obs_batch = env.with_embeddings(obs, params) if getattr(policy, "wants_obs_batch", False) else None
        a = policy.act(PolicyInput(t, rng, k_act, h_obs, obs_batch, h_state))
        # no auto-reset: a finished episode's observation is its terminal view, from the env itself
        obs, state, _, done, info = env.step_batch_either(k_env[None], state, jnp.asarray([a], jnp.int32), params,
                                                          False)
        t += 1
        h_obs, h_state, h_info = _host(obs), _host(state), _host(info)
        h_info["action"] = a
        ended = bool(np.asarray(done)[0])
        yield StepRecord(t, a, h_obs["rgb"], h_obs["depth"], np.asarray(h_info["classes"], np.uint8),
                         _feedback(env, h_obs), h_state.phi[:n].astype(np.float32), float(h_info["lambda_after"]),
                         int(h_state.cell), int(h_state.yaw), int(h_state.pitch), bool(h_info["moved"]), h_info,
                         h_info["episode"] if ended else None, None if ended else h_state)
        if ended:
            return


# =============================================================================================
# Logging
# =============================================================================================

# Φ colour ramp: (value, RGB) stops, linear in between; 0 = ruled out, 1 = untouched.
PHI_RAMP = np.array([[0.0, 30, 30, 90], [0.25, 60, 80, 170], [0.5, 40, 160, 160], [0.75, 120, 200, 60],
                     [1.0, 250, 230, 30]], np.float64)
OBJECT_CLASS_RGB = ((220, 40, 40), (60, 120, 255), (170, 110, 50), (60, 220, 120), (255, 210, 0), (255, 80, 200),
                    (255, 140, 0))


def phi_colours(phi) -> np.ndarray:
    """uint8 [S, 3]: the colour of each Φ value (clipped to [0, 1]) on ``PHI_RAMP``."""
    v = np.clip(np.asarray(phi, np.float64), 0.0, 1.0)
    rgb = np.stack([np.interp(v, PHI_RAMP[:, 0], PHI_RAMP[:, c]) for c in (1, 2, 3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def class_descriptions():
    """(id, label, colour) of every class of ALL_CLASSES: static classes in their base material's
    colour, objects in bright distinct colours."""
    from gtajax.world.materials import BUILTIN_MATERIALS
    from gtajax.world.objects import ALL_CLASSES, OBJECT_CLASS_BASE

    out = []
    for i, name in enumerate(ALL_CLASSES):
        if i < OBJECT_CLASS_BASE:
            rgb = BUILTIN_MATERIALS[name].rgb if name in BUILTIN_MATERIALS else (128, 128, 128)
        else:
            rgb = OBJECT_CLASS_RGB[(i - OBJECT_CLASS_BASE) % len(OBJECT_CLASS_RGB)]
        out.append((i, name, tuple(int(c) for c in rgb)))
    return out


def surface_voxels(voxels, skip_classes=("ceiling",)):
    """bool [nx, ny, nz]: the occupied voxels with an empty 6-neighbour (the grid's outside counts
    as occupied), without the ``skip_classes`` (the ceiling would hide the room from above)."""
    from gtajax.world.materials import CLASS_ID

    g = np.asarray(voxels.grid)
    occ = g > 0
    p = np.pad(occ, 1, constant_values=True)
    open_nb = np.zeros_like(occ)
    for ax in range(3):
        for d in (0, 2):
            sl = [slice(1, n + 1) for n in occ.shape]
            sl[ax] = slice(d, d + occ.shape[ax])
            open_nb |= ~p[tuple(sl)]
    cls = np.asarray(voxels.class_id)[g]
    return occ & open_nb & ~np.isin(cls, [CLASS_ID[c] for c in skip_classes])


def surface_boxes(voxels, skip_classes=("ceiling",)):
    """(mins float32 [B, 3], sizes float32 [B, 3], material id int [B]) covering exactly the
    surface voxels: runs of one material along x, then equal runs stacked along z, merged into
    one box each (a wall or a floor becomes a few rows instead of thousands of voxels)."""
    g = np.asarray(voxels.grid)
    m = np.where(surface_voxels(voxels, skip_classes), g, 0).transpose(1, 2, 0)  # [y, z, x]
    ny, nz, nx = m.shape
    flat = m.reshape(-1, nx)
    prev = np.concatenate([np.zeros((flat.shape[0], 1), flat.dtype), flat[:, :-1]], axis=1)
    starts = (flat != prev) & (flat > 0)
    row, x0 = np.nonzero(starts)
    # a run ends before the next change of value along the row
    nxt = np.concatenate([flat[:, 1:], np.zeros((flat.shape[0], 1), flat.dtype)], axis=1)
    ends_r, x1 = np.nonzero((flat != nxt) & (flat > 0))  # same order as the starts
    assert np.array_equal(row, ends_r)
    mat = flat[row, x0].astype(np.int64)
    y, z = row // nz, row % nz
    # merge runs with the same (y, x0, x1, material) at consecutive z
    order = np.lexsort((z, mat, x1, x0, y))
    y, z, x0, x1, mat = y[order], z[order], x0[order], x1[order], mat[order]
    same = np.r_[False, (y[1:] == y[:-1]) & (x0[1:] == x0[:-1]) & (x1[1:] == x1[:-1]) & (mat[1:] == mat[:-1])
                 & (z[1:] == z[:-1] + 1)]
    group = np.cumsum(~same) - 1
    first = np.nonzero(~same)[0]
    z1 = np.maximum.reduceat(z, first) if len(first) else z
    y, z0, x0, x1, mat = y[first], z[first], x0[first], x1[first], mat[first]
    assert group[-1] + 1 == len(first) if len(first) else True
    v = voxels.voxel
    lo = np.asarray(voxels.origin, np.float64) + v * np.stack([x0, y, z0], axis=1)
    size = v * np.stack([x1 - x0 + 1, np.ones_like(y), z1 - z0 + 1], axis=1)
    return lo.astype(np.float32), size.astype(np.float32), mat


def _rotation(yaw: int, pitch: int) -> np.ndarray:
    """3×3 whose columns are the camera's (right, up, forward) in world coordinates (RUF)."""
    from gtajax.render import camera

    r, up, f = camera.camera_basis(yaw, pitch)
    return np.stack([r, up, f], axis=1).astype(np.float32)


def log_kitchen(rec, scene) -> None:
    import rerun as rr

    rec.log("/", rr.ViewCoordinates.LEFT_HAND_Y_UP, static=True)  # AI2-THOR: y up, facing +z right is +x
    rec.log("/", rr.AnnotationContext(class_descriptions()), static=True)
    vox = scene.kitchen.voxels
    mins, sizes, mat = surface_boxes(vox)
    rec.log("kitchen/voxels", rr.Boxes3D(mins=mins, sizes=sizes, colors=np.asarray(vox.rgb)[mat], fill_mode="solid"),
            static=True)
    nav = np.c_[scene.cams[:, 0], np.full(len(scene.cams), FLOOR_Y), scene.cams[:, 2]]
    rec.log("kitchen/navigable", rr.Points3D(nav, radii=0.02, colors=(150, 150, 150)), static=True)


def log_episode_static(rec, prefix: str, scene, env, state) -> None:
    import rerun as rr

    from gtajax.render import camera
    from gtajax.world.objects import CATEGORIES

    target = int(state.target)
    lo, hi, _, rgb = placed_objects(scene, state.placement)
    rgb = rgb.astype(np.uint8)
    labels = [c + (" (target)" if i == target else "") for i, c in enumerate(CATEGORIES)]
    rec.log(f"{prefix}/objects", rr.Boxes3D(mins=lo, sizes=hi - lo, colors=rgb, labels=labels, fill_mode="solid"),
            static=True)
    pad = 0.03
    rec.log(f"{prefix}/objects/target",
            rr.Boxes3D(mins=lo[target:target + 1] - pad, sizes=hi[target:target + 1] - lo[target:target + 1] + 2 * pad,
                       colors=(255, 230, 0), radii=0.01, labels=[f"target: {CATEGORIES[target]}"]), static=True)
    slot = int(state.placement.slot[target])
    sc = scene.cams[scene.success_by_category[target][:, slot]]
    if len(sc):
        rec.log(f"{prefix}/success_cells",
                rr.Points3D(np.c_[sc[:, 0], np.full(len(sc), FLOOR_Y), sc[:, 2]], radii=0.05, colors=(80, 220, 80)),
                static=True)
    n = env.resolution
    focal = (n / 2) / math.tan(math.radians(camera.FOV_DEG / 2))
    rec.log(f"{prefix}/camera", rr.Pinhole(focal_length=focal, width=n, height=n, camera_xyz=rr.ViewCoordinates.RUF,
                                           image_plane_distance=0.3), static=True)
    feedback_classes = [(0, "nothing", (0, 0, 0)), (1, "target (teacher)", (255, 230, 0))]
    rec.log(f"{prefix}/feedback", rr.AnnotationContext(feedback_classes), static=True)
    rec.log(f"{prefix}/phi", rr.Points3D.from_fields(positions=np.asarray(scene.slots) + [0.0, 0.04, 0.0], radii=0.04),
            static=True)


def ask_kinds(info) -> list[str]:
    return [k for k in ("consecutive", "vapid", "insignificant") if bool(info[f"ask_{k}"])]


def log_step(rec, prefix: str, r: StepRecord, scene, trajectory: list) -> None:
    import rerun as rr

    from gtajax.env.core import ACTION_NAMES

    rec.set_time("step", sequence=r.t)
    rec.log(f"{prefix}/camera", rr.Transform3D(translation=scene.cams[r.cell], mat3x3=_rotation(r.yaw, r.pitch)))
    rec.log(f"{prefix}/camera/rgb", rr.Image(np.ascontiguousarray(r.rgb)).compress(jpeg_quality=JPEG_QUALITY))
    rec.log(f"{prefix}/camera/depth", rr.DepthImage(np.asarray(r.depth, np.float16), meter=1.0))
    rec.log(f"{prefix}/camera/classes", rr.SegmentationImage(np.asarray(r.classes, np.uint8)))
    if isinstance(r.feedback, np.ndarray):
        rec.log(f"{prefix}/feedback/mask", rr.SegmentationImage(r.feedback))
    elif isinstance(r.feedback, float):
        rec.log(f"{prefix}/feedback/value", rr.Scalars(r.feedback))
    elif isinstance(r.feedback, str):
        rec.log(f"{prefix}/feedback/sentence", rr.TextLog(r.feedback))
    if r.t == 0 or r.moved:
        c = scene.cams[r.cell]
        trajectory.append((float(c[0]), FLOOR_Y, float(c[2])))
        rec.log(f"{prefix}/trajectory", rr.LineStrips3D([trajectory], radii=0.015, colors=(255, 120, 0)))
    rec.log(f"{prefix}/phi", rr.Points3D.from_fields(colors=phi_colours(r.phi)))
    rec.log(f"{prefix}/lambda", rr.Scalars(r.lam))
    if r.info is not None:
        i = r.info
        rec.log(f"{prefix}/dlambda", rr.Scalars(float(i["dlambda"])))
        text = f"{r.t} {ACTION_NAMES[r.action] if 0 <= r.action < len(ACTION_NAMES) else f'invalid({r.action})'}"
        level = rr.TextLogLevel.INFO
        if bool(i["asked"]):
            kinds = ask_kinds(i)
            text += f" [{', '.join(kinds)}]" if kinds else " [informative]"
            level = rr.TextLogLevel.WARN if kinds else rr.TextLogLevel.INFO
        text += f" Δλ={float(i['dlambda']):.2f} λ={r.lam:.2f}"
        rec.log(f"{prefix}/actions", rr.TextLog(text, level=level))


def episode_summary(ep: dict, target: str, teacher: bool) -> dict:
    return {
        "target": target,
        "teacher": bool(teacher),
        "success": bool(ep["success"]),
        "spl": float(ep["spl"]),
        "length": int(ep["length"]),
        "asks": int(ep["asks"]),
        "consecutive_asks": int(ep["consecutive_asks"]),
        "vapid_asks": int(ep["vapid_asks"]),
        "insignificant_asks": int(ep["insignificant_asks"]),
        "shortest_path_m": float(ep["shortest_path"]),
        "distance_m": float(ep["distance"]),
        "lambda0": float(ep["lambda0"]),
        "lambda_final": float(ep["lambda_final"]),
    }


def _summary_markdown(rows: list[dict], title: str) -> str:
    keys = list(rows[0]) if rows else []
    lines = [f"# {title}", "", "| episode | " + " | ".join(keys) + " |", "|" + " --- |" * (len(keys) + 1)]
    for i, r in enumerate(rows):
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _open_recording(out: str, app_id: str):
    import rerun as rr

    # Chunks by size only: rerun's default also flushes every 200 ms, so a replay written on a
    # busy machine came out in more, smaller chunks (1.49 MB instead of 0.62 for the same 500
    # steps, under CI load). A file is written, not streamed, so no latency bound is needed.
    batching = rr.ChunkBatcherConfig(flush_tick=datetime.timedelta(days=1), flush_num_bytes=1 << 21)
    rec = rr.RecordingStream(app_id, batcher_config=batching)
    rec.save(out)
    return rec


def _close_recording(rec) -> None:
    rec.flush()
    rec.disconnect()


def record_replay(env, policy, out: str, episodes: int = 3, seed: int = 0, title: str = "gtajax replay") -> list[dict]:
    """Record ``episodes`` episodes of ``policy`` in ``env`` (one kitchen) into ``out``; return
    the per-episode summaries.  The file appears whole at the end (:func:`gtajax.atomic.atomic_path`)."""
    import rerun as rr

    from gtajax.world.objects import CATEGORIES

    params = env.default_params()
    if len(env.scenes) != 1:
        raise ValueError("record_replay needs an env with exactly one kitchen (EnvConfig(kitchens=(name,)))")
    scene = env.scenes[0]
    rng = np.random.default_rng(seed)
    rows: list[dict] = []
    with atomic_path(out) as tmp, contextlib.ExitStack() as stack:
        rec = _open_recording(tmp, "gtajax")
        try:
            log_kitchen(rec, scene)
            bar = stack.enter_context(progress.task("episodes", total=episodes, unit="episode"))
            for e in range(episodes):
                prefix = f"episode_{e}"
                trajectory: list = []
                state0 = None
                for r in run_episode(env, params, policy, episode_key(seed, e), rng):
                    if r.t == 0:
                        state0 = r.state
                        log_episode_static(rec, prefix, scene, env, state0)
                    log_step(rec, prefix, r, scene, trajectory)
                    if r.episode is not None:
                        s = episode_summary(r.episode, CATEGORIES[int(state0.target)], bool(state0.teacher))
                        rows.append(s)
                        rec.log(f"{prefix}/summary", rr.TextDocument(_summary_markdown([s], f"{prefix} ({scene.name})"),
                                                                     media_type=rr.MediaType.MARKDOWN))
                        rec.log(f"{prefix}/actions", rr.TextLog(
                            f"end: success={s['success']} SPL={s['spl']:.3f} asks={s['asks']} "
                            f"(consecutive {s['consecutive_asks']}, vapid {s['vapid_asks']}, "
                            f"insignificant {s['insignificant_asks']})", level=rr.TextLogLevel.INFO))
                bar.advance(note=f"(success {rows[-1]['success']})" if len(rows) > e else "")
            cfg = env.config
            head = f"{title}: {scene.name}, feedback={cfg.feedback}, η={cfg.teacher}, {cfg.resolution} px, seed {seed}"
            rec.log("summary", rr.TextDocument(_summary_markdown(rows, head), media_type=rr.MediaType.MARKDOWN),
                    static=True)
        finally:
            _close_recording(rec)
    return rows


# =============================================================================================
# Training curves
# =============================================================================================


def _numeric_fields(obj, prefix: str = "") -> Iterator[tuple[str, float]]:
    if isinstance(obj, bool):
        yield prefix, float(obj)
    elif isinstance(obj, (int, float)):
        if math.isfinite(float(obj)):
            yield prefix, float(obj)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numeric_fields(v, f"{prefix}/{k}" if prefix else str(k))


def metrics_file(path) -> Path:
    from gtajax.cli import UserError

    p = Path(path)
    if p.is_dir():
        p = p / "metrics.jsonl"
    if not p.is_file():
        raise UserError(f"metrics file {p} does not exist (give a run folder with metrics.jsonl, or the file)")
    return p


def record_metrics(path, out: str) -> tuple[int, int]:
    """Log every numeric field of a ``metrics.jsonl`` (nested dicts flattened with ``/``) as
    ``metrics/<field>`` Scalars on the ``env_steps`` timeline.  Lines that are not JSON objects
    or lack a numeric ``env_steps`` are skipped.  Returns (lines logged, lines skipped)."""
    import rerun as rr

    p = metrics_file(path)
    logged = skipped = 0
    with atomic_path(out) as tmp:
        rec = _open_recording(tmp, "gtajax-metrics")
        try:
            with p.open(encoding="utf-8") as f:
                for line in f:
                    if not line.strip():
                        continue
                    try:
                        row = json.loads(line)
                    except ValueError:
                        skipped += 1
                        continue
                    steps = row.get("env_steps") if isinstance(row, dict) else None
                    if isinstance(steps, bool) or not isinstance(steps, (int, float)) or not math.isfinite(steps):
                        skipped += 1
                        continue
                    rec.set_time("env_steps", sequence=int(steps))
                    for name, v in _numeric_fields({k: v for k, v in row.items() if k != "env_steps"}):
                        rec.log(f"metrics/{name}", rr.Scalars(v))
                    logged += 1
        finally:
            _close_recording(rec)
    return logged, skipped


# =============================================================================================
# Command line
# =============================================================================================


def check_out(out: str) -> str:
    """Fail early (UserError) when ``out`` cannot be written."""
    from gtajax.cli import UserError

    p = Path(out)
    if p.is_dir():
        raise UserError(f"out={out!r} is a folder; give a file path such as replay.rrd")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"cannot write out={out!r}: folder {parent} does not exist")
    try:
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
        with open(temp_name(out), "wb"):
            pass
        os.unlink(temp_name(out))
    except OSError as e:
        raise UserError(f"cannot write out={out!r}: {e.strerror or e}") from None
    return out


def _check_kitchen(name: str) -> str:
    from gtajax.cli import UserError
    from gtajax.world.kitchen_file import builtin_kitchen_names

    names = builtin_kitchen_names()
    if name in names or (name.endswith(".json") and Path(name).is_file()):
        return name
    raise UserError(f"unknown kitchen {name!r}; allowed: {', '.join(names)} (or a kitchen .json file)")


def _maybe_spawn(out: str) -> None:
    viewer = shutil.which("rerun")
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform == "darwin"
    if viewer and display:
        import subprocess

        subprocess.Popen([viewer, out], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        print(f"opened the viewer on {out}")
    else:
        print(f"no viewer here (no display); open it elsewhere with: rerun {out}")


def build(a: dict):
    """Env and policy from parsed arguments (validated first, without importing jax); raises
    UserError / ValueError."""
    from gtajax.cli import UserError
    from gtajax.env.splits import check_split, split_kitchens
    from gtajax.world import objects

    if a["run"] and a["policy"]:
        raise UserError("give run=<folder> or policy=<name>, not both")
    policy_name = a["policy"] or "scripted"
    if not a["run"] and policy_name not in POLICIES:
        raise UserError(f"unknown policy {policy_name!r}; allowed: {', '.join(POLICIES)} (or run=<folder>)")
    if a["episodes"] <= 0:
        raise UserError(f"episodes must be a positive integer, got {a['episodes']}")
    objects.category_id(a["object"])
    split = check_split(a["split"])
    kitchen = _check_kitchen(a["kitchen"] or split_kitchens(split)[0])
    run_policy = load_policy(a["run"]) if a["run"] else None
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    fields = dict(split=split, feedback=a["feedback"], teacher=a["teacher"], resolution=a["resolution"],
                  max_steps=a["max_steps"])
    if run_policy is not None:
        fields.update({k: v for k, v in run_policy.env_overrides.items() if k in fields})
    cfg = EnvConfig(**fields, kitchens=(kitchen,), categories=(objects.CATEGORIES[objects.category_id(a["object"])],),
                    info_classes=True)
    env = ObjectNavEnv(cfg)
    if run_policy is not None:
        return env, run_policy
    if policy_name == "scripted":
        return env, ScriptedPolicy(env.scenes[0], env.num_actions)
    return env, RandomPolicy(env.num_actions, include_stop=(policy_name == "random"))


def main(argv: list[str]) -> int:
    from gtajax.cli import run_cli

    return run_cli(__doc__, DEFAULTS, argv, _run, errors=(ValueError,), name="gtajax.replay",
                   what="loading JAX, then the kitchen")


def _run(a: dict) -> None:
    progress.configure()  # bars on a terminal, plain lines in a log: the kitchen, the episodes
    if a["metrics"]:
        out = check_out(a["out"] or "curves.rrd")
        logged, skipped = record_metrics(a["metrics"], out)
        print(f"wrote {out}: {logged} metrics lines" + (f" ({skipped} skipped)" if skipped else ""))
    else:
        out = check_out(a["out"] or "replay.rrd")
        env, policy = build(a)
        rows = record_replay(env, policy, out, a["episodes"], a["seed"])
        sr = np.mean([r["success"] for r in rows])
        spl = np.mean([r["spl"] for r in rows])
        print(f"wrote {out} ({os.path.getsize(out) / 1e6:.2f} MB): {len(rows)} episodes in {env.scenes[0].name}, "
              f"SR {sr:.2f}, SPL {spl:.3f}, asks {sum(r['asks'] for r in rows)}")
    if a["spawn"]:
        _maybe_spawn(out)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
