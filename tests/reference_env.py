"""An independent, plain-NumPy, one-environment-at-a-time reference of the ObjectNav-with-Ask step.

Written from docs/design.md §1 (dynamics, success, reward, episode end), §3 (teacher and feedback
modes), §4 (the uncertainty map Φ, λ and the ask kinds, from the *table* there — not from
``gtajax/uncertainty.py``) and §5 (SPL), never from ``gtajax/env/core.py``.  It is used

* by ``tests/test_env.py`` as the reference the jitted, vmapped JAX step must equal, and
* by ``benchmarks/bench_env.py`` as "the classic simulator": environments stepped one at a time
  in a Python loop.

What it reuses from the package (tested elsewhere): the *data* of each kitchen (``gtajax.scene.Scene``:
the navigation grid, the navigable cells, the start pose, the cameras, the slots ``P_s``, the
per-pose slot visibility ``in(view, p)``, the shortest paths ``l_i``), the per-pose render cache
and the per-frame object compositor (``gtajax.render.frame``) for the observation, the sentence
list of ``gtajax.env.language`` (looked up *by the sentence text*, which this module builds
itself) and, for the noisy mask only, ``gtajax.env.feedback.perturb_mask`` (so a test can drive
both with the same key; its own properties are tested on synthetic masks).

Conventions taken from docs/design.md where it is explicit, and the choices made where it is not:

* cells are ``(i, j)`` on ``(x, z)``; yaw 0 looks along +z, 90° along +x; RotateRight adds 90°;
  pitch index 0..3 is −30°, 0°, 30°, 60° (positive looks down), LookUp lowers the index.
* MoveAhead moves to the neighbouring cell in the facing direction when it is navigable, else
  nothing moves (the step still counts).  Actions outside ``[0, num_actions)`` are no-ops that
  still count a step and do not change the "previous action".
* success: Stop while the frame of the current pose shows ≥ 1 target pixel and the camera is
  within 1.0 m of the target's centre (its box centre: slot x/z, surface y + height/2).
* Φ is updated from the view the action lands on; ψ uses the camera-to-slot distance with the
  slot point of ``P_s`` (x, surface y, z); ``T`` ("the target is in view") is ``in(view, p̂)``, the
  same slot visibility as ``v_p``.
* "navigation action" (Φ's update, the Nav-Δλ statistics) means MoveAhead, RotateLeft/Right,
  LookUp/Down — not Stop (paper §III-D: "a navigation action that is not a termination").
* Ask statistics count every Ask, with or without a teacher (a teacher-less Ask lowers λ by 0, so
  it is always "statistically insignificant").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from gtajax.env import language
from gtajax.env.feedback import perturb_mask
from gtajax.render.frame import compose_objects, ray_tables, static_cached, target_mask
from gtajax.render.shading import unpack_class, unpack_rgb
from gtajax.world import objects as objects_lib
from gtajax.world.placement import Placement

MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN, STOP, ASK = range(7)
NAV_ACTIONS = (MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN)
CELL = 0.25
SUCCESS_DISTANCE = 1.0
NUM_PITCHES = 4
START_PITCH = 1  # level (0°)
YAW_STEP = {0: (0, 1), 1: (1, 0), 2: (0, -1), 3: (-1, 0)}  # (di, dj) of MoveAhead per yaw index
_perturb = jax.jit(perturb_mask)
POSITIONS = ("top-left", "top", "top-right", "left", "middle", "right", "bottom-left", "bottom", "bottom-right")


# ------------------------------------------------------------------------------------------------
# Frames (reusing the project's cache + per-frame compositor)
# ------------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("resolution",))
def _render_pose(cache_rgbc, cache_depth, pose, cam, yaw, pitch, slots, slot_idx, colour, resolution):
    rgbc, depth = static_cached(cache_rgbc, cache_depth, pose, resolution)
    pl = Placement(slot_idx, colour)
    rgbc, depth, _, _ = compose_objects(ray_tables(resolution), rgbc, depth, cam, yaw, pitch, slots, pl)
    # the object mask per category (pixel-centre hits + a sub-pixel object's centre pixel)
    masks = jax.vmap(lambda t: target_mask(ray_tables(resolution), rgbc, depth, cam, yaw, pitch, slots, pl, t))(
        jnp.arange(objects_lib.NUM_CATEGORIES))
    return rgbc, depth, masks


class Frames:
    """Renders one pose of one kitchen with a placement (one compiled function for all kitchens)."""

    def __init__(self, scenes, cache=None):
        self.scenes = list(scenes)
        self.resolution = self.scenes[0].resolution
        self.cell_offset = np.cumsum([0] + [len(s.cams) for s in self.scenes])
        if cache is None:
            cache = (jnp.concatenate([s.cache_rgbc for s in self.scenes]),
                     jnp.concatenate([s.cache_depth for s in self.scenes]))
        self.cache_rgbc, self.cache_depth = cache
        self.s_max = max(len(s.slots) for s in self.scenes)

    def padded_slots(self, k: int, slots=None) -> np.ndarray:
        s = np.asarray(self.scenes[k].slots if slots is None else slots, np.float32)
        out = np.zeros((self.s_max, 3), np.float32)
        out[: len(s)] = s
        return out

    def render(self, k: int, cell: int, yaw: int, pitch: int, slot_idx, colour, slots=None):
        """(rgb uint8 [H, W, 3], depth float32 [H, W], classes int32 [H, W]); ``slots`` overrides
        the kitchen's slot positions (e.g. a test moving one slot)."""
        sc = self.scenes[k]
        pose = ((int(self.cell_offset[k]) + cell) * 4 + yaw) * NUM_PITCHES + pitch
        rgbc, depth, masks = _render_pose(
            self.cache_rgbc, self.cache_depth, np.int32(pose), sc.cams[cell], np.int32(yaw), np.int32(pitch),
            self.padded_slots(k, slots), np.asarray(slot_idx, np.int32), np.asarray(colour, np.int32), self.resolution,
        )
        rgbc = np.asarray(rgbc)
        self.last_masks = np.asarray(masks)  # bool [7, H, W]
        return unpack_rgb(rgbc), np.asarray(depth), unpack_class(rgbc)

    def target_mask(self, k, cell, yaw, pitch, slot_idx, colour, target, slots=None) -> np.ndarray:
        """The target's pixels: the project's object mask (pixel-centre hits, plus the centre
        pixel of a sub-pixel-sized target)."""
        self.render(k, cell, yaw, pitch, slot_idx, colour, slots)
        return self.last_masks[target]


# ------------------------------------------------------------------------------------------------
# State
# ------------------------------------------------------------------------------------------------


@dataclass
class RefStats:
    distance: float = 0.0
    asks: int = 0
    consecutive: int = 0
    vapid: int = 0
    insignificant: int = 0
    nav_actions: int = 0
    nav_dlambda: float = 0.0
    ask_dlambda: float = 0.0


@dataclass
class RefState:
    kitchen: int  # index into the reference's scene list
    cell: int  # index into that kitchen's navigable cells
    yaw: int
    pitch: int
    slot: np.ndarray  # int [7] slot index per category
    colour: np.ndarray  # int [7] palette index per category
    target: int
    teacher: bool
    t: int
    prev_action: int
    phi: np.ndarray  # float64 [|P_s|]
    lambda0: float
    target_visible: bool = False
    stats: RefStats = field(default_factory=RefStats)


def uncertainty(phi: np.ndarray) -> float:
    """λ = ΣΦ − max Φ."""
    return float(np.sum(phi) - np.max(phi))


def psi(dist, alpha: float = 1.0, beta: float = 2.0):
    """The paper's piecewise-linear decay: 1 up to α, linear to 0 at β, 0 beyond."""
    dist = np.asarray(dist, np.float64)
    return np.where(dist <= alpha, 1.0, np.where(dist >= beta, 0.0, (beta - dist) / (beta - alpha)))


def update_phi(phi, kind: str, v, psi_p, p_hat: int, target_in_view: bool) -> np.ndarray:
    """docs/design.md §4's table, one slot at a time.  kind: "nav" | "ask" (teacher present) | "none"."""
    out = np.array(phi, np.float64)
    n = len(out)
    for p in range(n):
        t_p = 1.0 if p == p_hat else 0.0
        vp = 1.0 if v[p] else 0.0
        if kind == "nav":
            if target_in_view:
                out[p] = phi[p] - (1.0 - t_p) * (psi_p[p] * vp + psi_p[p_hat])
            else:
                out[p] = phi[p] - psi_p[p] * vp
        elif kind == "ask":
            if target_in_view:
                out[p] = phi[p] if p == p_hat else min(phi[p] * (1.0 - vp), 1.0 - psi_p[p_hat])
            else:
                out[p] = phi[p] * (1.0 - vp)
    return np.clip(out, 0.0, 1.0)


# ------------------------------------------------------------------------------------------------
# The environment
# ------------------------------------------------------------------------------------------------


class ReferenceEnv:
    """One environment at a time.  ``scenes`` in the bank's order; ``config`` an ``EnvConfig``
    (only its plain values are read: feedback, max_steps, rewards, α, β, γ, vapid fraction);
    ``categories`` the target category ids the split draws from; ``teacher`` η."""

    def __init__(self, scenes, config, categories, teacher: float | None = None, cache=None, seed: int = 0):
        self.scenes = list(scenes)
        self.config = config
        self.feedback = config.feedback
        self.num_actions = 6 if config.feedback == "none" else 7
        self.categories = [int(c) for c in categories]
        self.teacher = float(config.teacher if teacher is None else teacher)
        self.frames = Frames(self.scenes, cache)
        self.rng = np.random.default_rng(seed)
        self._sentences = {s: i for i, s in enumerate(language.enumerate_sentences())}
        # navigable cell lookup per kitchen: (i, j) -> cell index
        self._goal = {}
        self._cell_at = []
        for sc in self.scenes:
            grid = -np.ones(sc.kitchen.navigable.shape, np.int64)
            grid[sc.kitchen.cells[:, 0], sc.kitchen.cells[:, 1]] = np.arange(len(sc.kitchen.cells))
            self._cell_at.append(grid)

    # ------------------------------------------------------------------ geometry helpers
    def object_centre(self, k: int, slot: int, category: int, slots=None) -> np.ndarray:
        pos = np.asarray(self.scenes[k].slots if slots is None else slots, np.float64)[slot]
        h = float(objects_lib.SIZES[category][1])
        return pos + np.array([0.0, h / 2.0, 0.0])

    def move(self, k: int, cell: int, yaw: int) -> int:
        """The cell MoveAhead reaches (itself when the neighbour is not navigable)."""
        sc = self.scenes[k]
        i, j = sc.kitchen.cells[cell]
        di, dj = YAW_STEP[yaw]
        a, b = i + di, j + dj
        nav = sc.kitchen.navigable
        if 0 <= a < nav.shape[0] and 0 <= b < nav.shape[1] and nav[a, b]:
            return int(self._cell_at[k][a, b])
        return cell

    def pose(self, cell: int, yaw: int, pitch: int) -> int:
        return (cell * 4 + yaw) * NUM_PITCHES + pitch

    def goal_distance(self, k: int, slot: int, target: int, cell: int) -> float:
        """Metres from ``cell`` to the nearest cell from which Stop succeeds: a multi-source BFS
        out of the success cells over the cell graph (not the scene's all-pairs table)."""
        key = (k, slot, target)
        if key not in self._goal:
            sc = self.scenes[k]
            n = len(sc.kitchen.cells)
            dist = np.full(n, np.inf)
            frontier = [int(c) for c in np.nonzero(sc.success_by_category[target][:, slot])[0]]
            for c in frontier:
                dist[c] = 0.0
            while frontier:
                nxt = []
                for c in frontier:
                    for yaw in range(4):
                        m = self.move(k, c, yaw)
                        if dist[m] == np.inf:
                            dist[m] = dist[c] + CELL
                            nxt.append(m)
                frontier = nxt
            self._goal[key] = dist
        return float(self._goal[key][cell])

    # ------------------------------------------------------------------ episodes
    def new_state(self, k, slot, colour, target, teacher, cell=None, yaw=None, pitch=START_PITCH) -> RefState:
        sc = self.scenes[k]
        n = len(sc.slots)
        s = RefState(
            kitchen=int(k),
            cell=int(sc.kitchen.start_cell if cell is None else cell),
            yaw=int(sc.kitchen.start_yaw if yaw is None else yaw),
            pitch=int(pitch),
            slot=np.asarray(slot, np.int64).copy(),
            colour=np.asarray(colour, np.int64).copy(),
            target=int(target),
            teacher=bool(teacher),
            t=0,
            prev_action=self.num_actions,
            phi=np.ones(n, np.float64),
            lambda0=float(n - 1),
        )
        return s

    def reset(self) -> tuple[dict, RefState]:
        """A fresh episode from this reference's own RNG (uniform kitchen and target, teacher with
        probability η, 7 distinct uniform slots, uniform colours)."""
        rng = self.rng
        k = int(rng.integers(len(self.scenes)))
        target = self.categories[int(rng.integers(len(self.categories)))]
        teacher = bool(rng.random() < self.teacher)
        n = len(self.scenes[k].slots)
        slot = rng.choice(n, size=objects_lib.NUM_CATEGORIES, replace=False)
        colour = np.array([rng.integers(len(p)) for p in objects_lib.PALETTES])
        s = self.new_state(k, slot, colour, target, teacher)
        obs, _ = self._observe(s, answered=False, noise_key=None)
        return obs, s

    def from_jax(self, state, i: int, cell_offset=None) -> RefState:
        """The reference state of env ``i`` of a batched JAX ``EnvState`` (numpy-converted or not).
        ``target_visible`` is recomputed by rendering (not copied)."""
        g = lambda x: np.asarray(x)[i]  # noqa: E731
        off = self.frames.cell_offset if cell_offset is None else cell_offset
        k = int(g(state.kitchen))
        n = len(self.scenes[k].slots)
        st = state.stats
        s = RefState(
            kitchen=k,
            cell=int(g(state.cell)) - int(off[k]),
            yaw=int(g(state.yaw)),
            pitch=int(g(state.pitch)),
            slot=np.asarray(g(state.placement.slot), np.int64),
            colour=np.asarray(g(state.placement.colour), np.int64),
            target=int(g(state.target)),
            teacher=bool(g(state.teacher)),
            t=int(g(state.t)),
            prev_action=int(g(state.prev_action)),
            phi=np.asarray(g(state.phi), np.float64)[:n].copy(),
            lambda0=float(g(state.lambda0)),
            stats=RefStats(float(g(st.distance)), int(g(st.asks)), int(g(st.consecutive)), int(g(st.vapid)),
                           int(g(st.insignificant)), int(g(st.nav_actions)), float(g(st.nav_dlambda)),
                           float(g(st.ask_dlambda))),
        )
        s.target_visible = bool(self.target_mask(s).any())
        return s

    # ------------------------------------------------------------------ observation
    def target_mask(self, s: RefState) -> np.ndarray:
        return self.frames.target_mask(s.kitchen, s.cell, s.yaw, s.pitch, s.slot, s.colour, s.target)

    def position_cell(self, mask: np.ndarray) -> int:
        """3×3 cell (row-major) of the centroid of the mask's pixel centres."""
        h, w = mask.shape
        ys, xs = np.nonzero(mask)
        cy, cx = (ys + 0.5).mean(), (xs + 0.5).mean()
        row = min(int(np.floor(3 * cy / h)), 2)
        col = min(int(np.floor(3 * cx / w)), 2)
        return 3 * row + col

    def sentence(self, s: RefState, answered: bool, mask: np.ndarray) -> str:
        name = objects_lib.DISPLAY_NAMES[s.target]
        if not answered:
            return f"The target object is {name}."
        if not mask.any():
            return f"The {name} is absent from the frame."
        colour = objects_lib.PALETTES[s.target][int(s.colour[s.target])]
        dist = np.linalg.norm(self.object_centre(s.kitchen, int(s.slot[s.target]), s.target)
                              - self.scenes[s.kitchen].cams[s.cell])
        close = "close" if dist <= SUCCESS_DISTANCE else "far"
        return f"The {colour} {name} is {close}, at the {POSITIONS[self.position_cell(mask)]} of the frame."

    def _observe(self, s: RefState, answered: bool, noise_key):
        rgb, depth, cls = self.frames.render(s.kitchen, s.cell, s.yaw, s.pitch, s.slot, s.colour)
        mask = self.frames.last_masks[s.target]
        s.target_visible = bool(mask.any())
        obs = {
            "rgb": rgb,
            "depth": depth,
            "target_mask": mask,
            "target": s.target,
            "teacher_present": float(s.teacher),
            "prev_action": s.prev_action,
        }
        mode = self.feedback
        if mode == "segmentation":
            obs["mask"] = (mask & answered).astype(np.float32)
        elif mode == "noisy":
            if answered:
                if noise_key is None:
                    noise_key = jax.random.PRNGKey(int(self.rng.integers(2**31)))
                obs["mask"] = np.asarray(_perturb(noise_key, jnp.asarray(mask))).astype(np.float32)
            else:
                obs["mask"] = np.zeros(mask.shape, np.float32)
        elif mode == "binary":
            obs["feedback"] = (1.0 if mask.any() else 0.0) if answered else -1.0
        elif mode == "language":
            text = self.sentence(s, answered, mask)
            obs["feedback_sentence"] = text
            obs["feedback_index"] = self._sentences[text]
        return obs, mask

    # ------------------------------------------------------------------ the step
    def step(self, s: RefState, action: int, noise_key=None):
        """Advance ``s`` in place by one action.  Returns ``(obs, reward, terminated, truncated,
        info)``; ``obs`` is the continued episode's (no auto-reset: the caller resets when done);
        ``info["episode"]`` holds the episode's metrics when it ended."""
        cfg = self.config
        sc = self.scenes[s.kitchen]
        a = int(action)
        invalid = not (0 <= a < self.num_actions)
        if invalid:
            a = -1

        # success is judged on the pose the agent stops at (Stop does not move it)
        centre = self.object_centre(s.kitchen, int(s.slot[s.target]), s.target)
        near = bool(np.linalg.norm(centre - sc.cams[s.cell]) <= SUCCESS_DISTANCE)
        success = a == STOP and s.target_visible and near

        cell, yaw, pitch = s.cell, s.yaw, s.pitch
        if a == MOVE_AHEAD:
            cell = self.move(s.kitchen, s.cell, s.yaw)
        elif a == ROTATE_LEFT:
            yaw = (yaw - 1) % 4
        elif a == ROTATE_RIGHT:
            yaw = (yaw + 1) % 4
        elif a == LOOK_UP:
            pitch = max(pitch - 1, 0)
        elif a == LOOK_DOWN:
            pitch = min(pitch + 1, NUM_PITCHES - 1)
        moved = cell != s.cell

        # uncertainty map from the view the action lands on
        v = sc.visible[self.pose(cell, yaw, pitch)]
        d = np.linalg.norm(np.asarray(sc.slots, np.float64) - np.asarray(sc.cams[cell], np.float64), axis=1)
        psi_p = psi(d, cfg.alpha, cfg.beta)
        p_hat = int(s.slot[s.target])
        t_in_view = bool(v[p_hat])
        is_nav = a in NAV_ACTIONS
        asked = a == ASK
        answered = asked and s.teacher
        kind = "nav" if is_nav else ("ask" if answered else "none")
        lam_before = uncertainty(s.phi)
        phi = update_phi(s.phi, kind, v, psi_p, p_hat, t_in_view)
        lam_after = uncertainty(phi)
        dlam = lam_before - lam_after

        st = s.stats
        consecutive = asked and s.prev_action == ASK
        vapid = asked and lam_before < cfg.vapid_fraction * s.lambda0
        insignificant = asked and dlam < cfg.gamma
        st.distance += CELL if moved else 0.0
        st.asks += int(asked)
        st.consecutive += int(consecutive)
        st.vapid += int(vapid)
        st.insignificant += int(insignificant)
        st.nav_actions += int(is_nav)
        st.nav_dlambda += dlam if is_nav else 0.0
        st.ask_dlambda += dlam if asked else 0.0

        t = s.t + 1
        terminated = a == STOP
        truncated = (t >= cfg.max_steps) and not terminated
        done = terminated or truncated
        reward = (cfg.success_reward if success else 0.0) - cfg.step_penalty
        if cfg.reward_shaping:
            reward += cfg.reward_shaping * (self.goal_distance(s.kitchen, p_hat, s.target, s.cell)
                                            - self.goal_distance(s.kitchen, p_hat, s.target, cell))

        s.cell, s.yaw, s.pitch, s.phi, s.t = cell, yaw, pitch, phi, t
        if not invalid:
            s.prev_action = a
        obs, _ = self._observe(s, answered and not done, noise_key)

        info = {
            "success": success,
            "terminated": terminated,
            "truncated": truncated,
            "invalid_action": invalid,
            "moved": moved,
            "target_near": near,
            "target_slot_in_view": t_in_view,
            "lambda_before": lam_before,
            "lambda_after": lam_after,
            "dlambda": dlam,
            "kind": kind,
            "asked": asked,
            "ask_consecutive": consecutive,
            "ask_vapid": vapid,
            "ask_insignificant": insignificant,
        }
        if done:
            shortest = float(sc.shortest[p_hat, s.target])
            if success:
                longest = max(st.distance, shortest)
                spl = shortest / longest if longest > 0 else 1.0
            else:
                spl = 0.0
            info["episode"] = {
                "success": success,
                "spl": spl,
                "length": t,
                "shortest_path": shortest,
                "distance": st.distance,
                "asks": st.asks,
                "consecutive_asks": st.consecutive,
                "vapid_asks": st.vapid,
                "insignificant_asks": st.insignificant,
                "nav_actions": st.nav_actions,
                "nav_dlambda": st.nav_dlambda,
                "ask_dlambda": st.ask_dlambda,
                "lambda0": s.lambda0,
                "lambda_final": lam_after,
                "teacher": s.teacher,
                "target": s.target,
            }
        return obs, reward, terminated, truncated, info


def run_loop(env: ReferenceEnv, num_envs: int, steps: int, seed: int = 0) -> int:
    """The classic simulator loop: ``num_envs`` environments stepped one at a time, random
    actions, resetting an environment when its episode ends.  Returns the number of env steps."""
    rng = np.random.default_rng(seed)
    states = [env.reset()[1] for _ in range(num_envs)]
    n = 0
    for _ in range(steps):
        for i in range(num_envs):
            _, _, term, trunc, _ = env.step(states[i], int(rng.integers(env.num_actions)))
            n += 1
            if term or trunc:
                states[i] = env.reset()[1]
    return n
