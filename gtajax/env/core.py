"""The ObjectNav-with-Ask environment as pure functions over a state pytree (docs/design.md §1, §3, §4).

gymnax/Brax style::

    env = ObjectNavEnv(EnvConfig(split="both_seen", feedback="segmentation", teacher=1.0))
    params = env.default_params()                      # the kitchen bank (device arrays)
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)

Both are jittable and vmappable (``env.reset_batch`` / ``env.step_batch`` are the vmapped,
jitted versions).  ``step`` auto-resets inside ``jit``: when an episode ends, the returned state
and observation are those of a *fresh* episode (new kitchen of the split, placement, target and
teacher flag), while ``reward``, ``done`` and ``info`` describe the step that ended the old one
(``info["episode"]`` holds its metrics).  The reset is optimistic (Craftax-style): the fresh
episode's state is drawn every step (a few integers) and selected where ``done``; the frame is
rendered once, after the selection, so a reset costs no extra render.

Actions (docs/design.md §1): 0 MoveAhead, 1 RotateLeft, 2 RotateRight, 3 LookUp, 4 LookDown, 5 Stop,
6 Ask (only when the feedback mode is not ``none``).  An action outside ``[0, num_actions)``
inside ``jit`` is a no-op that still costs a step (``info["invalid_action"]`` flags it); the
gymnasium adapter rejects it with an error instead.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from gtajax import uncertainty as unc
from gtajax.env import feedback as fb
from gtajax.env import language
from gtajax.env.bank import Bank, split_bank
from gtajax.env.splits import check_split, split_categories
from gtajax.render import camera, packed
from gtajax.render.frame import packed_view
from gtajax.render.visibility import SUCCESS_DISTANCE
from gtajax.world import objects
from gtajax.world.placement import PLACEMENT_UNIFORMS, Placement, object_centres, placement_from_uniforms, uniform_index
from gtajax.world.spec import CELL

MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN, STOP, ASK = range(7)
ACTION_NAMES = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop", "Ask")
NUM_NAV_ACTIONS = 6


@dataclass(frozen=True)
class EnvConfig:
    """Static configuration of the environment (hashable; changing it recompiles)."""

    split: str = "both_seen"  # both_seen | unseen_scenes | unseen_objects | both_unseen
    feedback: str = "segmentation"  # none | segmentation | binary | noisy | language
    teacher: float = 1.0  # η: probability that the teacher is present for a whole episode
    resolution: int = 32  # image side, pixels
    scenes: str = "builtin"  # builtin | thor:<folder>
    max_steps: int = 500  # episode length limit (truncation)
    success_reward: float = 10.0
    step_penalty: float = 0.01
    # Weight of the distance-reduction reward: + w · (d_before − d_after), d the geodesic metres to
    # the nearest cell from which Stop succeeds (AllenAct ObjectNav's ``shaping_weight``; 0 = the
    # paper's reward as docs/design.md §1 states it).
    reward_shaping: float = 0.0
    alpha: float = 1.0  # ψ's α (metres)
    beta: float = 2.0  # ψ's β (metres)
    gamma: float = 2.0  # Δλ threshold for "statistically insignificant" Asks
    vapid_fraction: float = 0.1  # λ_before < this · λ₀ makes an Ask vapid
    kitchens: tuple = field(default=())  # override the split's kitchen list (names or paths)
    categories: tuple = field(default=())  # override the split's target categories (names)
    info_classes: bool = False  # add the semantic classes image to info (a second render pass)

    def __post_init__(self):
        object.__setattr__(self, "split", check_split(self.split))
        fb.check_mode(self.feedback)
        if isinstance(self.teacher, bool) or not isinstance(self.teacher, (int, float)) or not 0.0 <= self.teacher <= 1.0:
            raise ValueError(f"teacher (η) must be a probability in [0, 1], got {self.teacher!r}")
        camera.check_resolution(self.resolution)
        if not isinstance(self.max_steps, int) or self.max_steps <= 0:
            raise ValueError(f"max_steps must be a positive integer, got {self.max_steps!r}")
        for c in self.categories:
            objects.category_id(c)

    @property
    def num_actions(self) -> int:
        return NUM_NAV_ACTIONS if self.feedback == "none" else NUM_NAV_ACTIONS + 1


class EnvParams(NamedTuple):
    bank: Bank
    kitchens: jax.Array  # int32 [n]: bank indices the split draws from
    categories: jax.Array  # int32 [m]: target categories the split draws from
    teacher: jax.Array  # float32 []: η
    embeddings: jax.Array  # float32 [N_sentences, 384] language table


class EpisodeStats(NamedTuple):
    """Per-episode accumulators (paper §IV-A); emitted in ``info["episode"]`` at the end."""

    distance: jax.Array  # metres moved (SPL's p_i)
    asks: jax.Array
    consecutive: jax.Array
    vapid: jax.Array
    insignificant: jax.Array
    nav_actions: jax.Array
    nav_dlambda: jax.Array  # Σ Δλ (decrease) over navigation actions
    ask_dlambda: jax.Array  # Σ Δλ over Ask actions


class EnvState(NamedTuple):
    kitchen: jax.Array  # int32 bank index
    cell: jax.Array  # int32 global cell
    yaw: jax.Array  # int32 0..3
    pitch: jax.Array  # int32 0..3
    placement: Placement
    target: jax.Array  # int32 category
    teacher: jax.Array  # bool
    t: jax.Array  # int32 steps taken in this episode
    prev_action: jax.Array  # int32, num_actions at the episode start ("none")
    phi: jax.Array  # float32 [S_max] the uncertainty map Φ
    lambda0: jax.Array  # float32 λ₀ = |P_s| − 1
    target_visible: jax.Array  # bool: the current frame shows the target
    stats: EpisodeStats


FRESH_UNIFORMS = 3 + PLACEMENT_UNIFORMS  # kitchen, target, teacher flag, placement


def _draw(key):
    """A step's randomness from one threefry call: FRESH_UNIFORMS uniforms for the optimistic
    reset and a key for the observation (the noisy teacher).  On CPU each threefry call is an XLA
    while loop of 5 rounds, and the step used to make a dozen of them (split, randint, uniform):
    each a separate loop of small kernels over the batch; one call costs one loop."""
    bits = jax.random.bits(key, (FRESH_UNIFORMS + 2,), jnp.uint32)
    # the standard bits → [0, 1) float conversion: 23 mantissa bits under exponent 0
    one = jax.lax.bitcast_convert_type((bits[:FRESH_UNIFORMS] >> 9) | jnp.uint32(0x3F800000), jnp.float32)
    return one - 1.0, bits[FRESH_UNIFORMS:]  # a raw uint32[2] key, as jax.random.PRNGKey makes


def observation_key(key):
    """The key a ``step`` (or ``reset``) with ``key`` hands its observation (the noisy teacher's
    perturbation draws from it): for tests and tools that replay a step's noise."""
    return _draw(key)[1]


def _dynamics(a, cell, yaw, pitch, moves):
    """(cell, yaw, pitch, pose) after action ``a`` (docs/design.md §1): MoveAhead follows the cell's
    precomputed move for its yaw (itself where blocked), turns are 90°, the pitch is clamped."""
    new_cell = jnp.where(a == MOVE_AHEAD, moves[cell, yaw], cell)
    new_yaw = jnp.where(a == ROTATE_LEFT, (yaw + 3) % 4, jnp.where(a == ROTATE_RIGHT, (yaw + 1) % 4, yaw))
    new_pitch = jnp.clip(pitch - (a == LOOK_UP) + (a == LOOK_DOWN), 0, camera.NUM_PITCHES - 1)
    pose = (new_cell * camera.NUM_YAWS + new_yaw) * camera.NUM_PITCHES + new_pitch
    return new_cell, new_yaw, new_pitch, pose


def _zeros_stats() -> EpisodeStats:
    z = jnp.float32(0.0)
    i = jnp.int32(0)
    return EpisodeStats(z, i, i, i, i, i, z, z)


class Asks(NamedTuple):
    """What kind of Ask this step's action was (paper §IV-A, docs/design.md §4)."""

    asked: jax.Array  # the action is Ask
    asked_ok: jax.Array  # ... and the teacher is present: the feedback answers it
    consecutive: jax.Array = None  # ... right after an Ask
    vapid: jax.Array = None  # ... while λ was already under vapid_fraction · λ₀
    insignificant: jax.Array = None  # ... and it lowered λ by less than γ


class UncertaintyStep(NamedTuple):
    """The uncertainty map's update by one action (docs/design.md §4)."""

    phi: jax.Array  # Φ after the action
    before: jax.Array  # λ before
    after: jax.Array  # λ after
    dlambda: jax.Array  # before − after (≥ 0: Φ never rises)
    kind: jax.Array  # unc.NAV / unc.ASK / unc.NONE
    nav: jax.Array  # a navigation action (MoveAhead … LookDown; not Stop, paper §III-D)
    target_slot: jax.Array  # the target's slot
    target_in_view: jax.Array  # in(view, p̂) of the target's slot from the landed-on view


def _success(a, state: EnvState, b: Bank):
    """Stop while the target is visible within 1.0 m (camera to target centre): (success, near)."""
    centre = object_centres(b.slots[state.kitchen], state.placement)[state.target]
    near = unc.distance(centre, b.cams[state.cell]) <= SUCCESS_DISTANCE
    return (a == STOP) & state.target_visible & near, near


def _ask_kinds(a, state: EnvState) -> Asks:
    asked = a == ASK
    return Asks(asked=asked, asked_ok=fb.answered(asked, state.teacher))


def _uncertainty_step(cfg: EnvConfig, a, asked_ok, state: EnvState, cell, pose, b: Bank) -> UncertaintyStep:
    """Φ from the view the action lands on. T is that view's in(view, p̂) — the same slot
    visibility as v_p — so the map needs no render."""
    vis = b.visible[pose]
    slot_pos = b.slots[state.kitchen]
    mask = b.slot_mask[state.kitchen]
    psi = unc.decay(unc.distance(slot_pos, b.cams[cell]), cfg.alpha, cfg.beta)
    nav = (a >= MOVE_AHEAD) & (a < STOP)
    kind = jnp.where(nav, unc.NAV, jnp.where(asked_ok, unc.ASK, unc.NONE))
    before = unc.uncertainty(state.phi, mask)
    target_slot = state.placement.slot[state.target]
    phi = unc.update(state.phi, kind, vis, psi, target_slot, vis[target_slot], mask)
    after = unc.uncertainty(phi, mask)
    return UncertaintyStep(phi, before, after, before - after, kind, nav, target_slot, vis[target_slot])


def _tally(cfg: EnvConfig, a, state: EnvState, cell, lam: UncertaintyStep, asks: Asks):
    """The episode's accumulators after this step, and the Ask's kinds (paper §IV-A)."""
    st = state.stats
    asked = asks.asked
    asks = asks._replace(consecutive=asked & (state.prev_action == ASK),
                         vapid=asked & (lam.before < cfg.vapid_fraction * state.lambda0),
                         insignificant=asked & (lam.dlambda < cfg.gamma))
    stats = EpisodeStats(
        distance=st.distance + (cell != state.cell) * CELL,
        asks=st.asks + asked,
        consecutive=st.consecutive + asks.consecutive,
        vapid=st.vapid + asks.vapid,
        insignificant=st.insignificant + asks.insignificant,
        nav_actions=st.nav_actions + lam.nav,
        nav_dlambda=st.nav_dlambda + jnp.where(lam.nav, lam.dlambda, 0.0),
        ask_dlambda=st.ask_dlambda + jnp.where(asked, lam.dlambda, 0.0),
    )
    return stats, asks


def _reward(cfg: EnvConfig, success, state: EnvState, cell, target_slot, b: Bank):
    """The paper's +success_reward on success, −step_penalty every step; optionally AllenAct's
    reward for reducing the geodesic distance (``reward_shaping``, off by default)."""
    reward = jnp.where(success, cfg.success_reward, 0.0) - cfg.step_penalty
    if cfg.reward_shaping:
        d_before = b.goal_distance[state.cell, target_slot, state.target]
        d_after = b.goal_distance[cell, target_slot, state.target]
        reward = reward + cfg.reward_shaping * (d_before - d_after)
    return reward


def _step_info(state: EnvState, success, near, invalid, cell, yaw, pitch, t, terminated, truncated,
               stats: EpisodeStats, lam: UncertaintyStep, asks: Asks, b: Bank) -> dict:
    """The step's ``info``, with ``info["episode"]``: the metrics of the episode this step
    continued or ended (SPL, paper §IV-A: success · ℓ / max(p, ℓ))."""
    shortest = b.shortest[state.kitchen, state.placement.slot[state.target], state.target]
    spl = jnp.where(success, jnp.where(jnp.maximum(stats.distance, shortest) > 0,
                                       shortest / jnp.maximum(jnp.maximum(stats.distance, shortest), 1e-9), 1.0), 0.0)
    episode = {
        "success": success, "spl": spl, "length": t, "shortest_path": shortest, "distance": stats.distance,
        "asks": stats.asks, "consecutive_asks": stats.consecutive, "vapid_asks": stats.vapid,
        "insignificant_asks": stats.insignificant, "nav_actions": stats.nav_actions,
        "nav_dlambda": stats.nav_dlambda, "ask_dlambda": stats.ask_dlambda,
        "lambda0": state.lambda0, "lambda_final": lam.after, "teacher": state.teacher,
        "kitchen": state.kitchen, "target": state.target,
    }
    return {
        "success": success, "terminated": terminated, "truncated": truncated, "invalid_action": invalid,
        "moved": cell != state.cell, "distance": stats.distance, "cell": cell, "yaw": yaw, "pitch": pitch,
        "target_near": near,
        # what Stop would have given in the state this action was taken in (the policy's
        # auxiliary Stop-success target, learn/policy.py)
        "stop_would_succeed": state.target_visible & near,
        "target_slot_in_view": lam.target_in_view,
        "lambda_before": lam.before, "lambda_after": lam.after, "dlambda": lam.dlambda,
        "action_kind": lam.kind, "asked": asks.asked, "ask_consecutive": asks.consecutive,
        "ask_vapid": asks.vapid, "ask_insignificant": asks.insignificant,
        "uncertainty": lam.after, "uncertainty_initial": state.lambda0,
        "episode": episode,
    }


class ObjectNavEnv:
    """Object-goal navigation with an Ask action; see the module docstring."""

    def __init__(self, config: EnvConfig | None = None, bank: tuple | None = None, **kwargs):
        """``bank``: a ``(Bank, scenes)`` pair from :func:`gtajax.env.bank.split_bank` of the
        config's kitchens at its resolution, to share one bank between envs that differ only in
        feedback or η (the evaluation tool); built from the config when omitted."""
        self.config = config if config is not None else EnvConfig(**kwargs)
        self._params = None
        self._scenes = None
        self._bank = bank
        if bank is not None and any(s.resolution != self.config.resolution for s in bank[1]):
            raise ValueError(f"the bank's scenes are not at the config's {self.config.resolution} px")

    # ---------------------------------------------------------------- parameters
    @property
    def num_actions(self) -> int:
        return self.config.num_actions

    @property
    def resolution(self) -> int:
        return self.config.resolution

    def default_params(self) -> EnvParams:
        """Build (once) the bank of the split's kitchens and the split's arrays."""
        if self._params is None:
            cfg = self.config
            if self._bank is not None:
                bank, scenes = self._bank
            else:
                bank, scenes = split_bank(cfg.split, cfg.kitchens, cfg.scenes, cfg.resolution)
            cats = [objects.category_id(c) for c in cfg.categories] or split_categories(cfg.split)
            table = language.load_language_table()
            self._scenes = scenes
            self._params = EnvParams(
                bank=bank,
                kitchens=jnp.arange(len(scenes), dtype=jnp.int32),
                categories=jnp.asarray(np.array(cats, np.int32)),
                teacher=jnp.float32(cfg.teacher),
                embeddings=jnp.asarray(table.embeddings),
            )
        return self._params

    @property
    def scenes(self):
        self.default_params()
        return self._scenes

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        """The actions (gymnax's ``action_space(params)``): 0 MoveAhead … 5 Stop (6 Ask)."""
        return spaces.Discrete(self.num_actions)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Dict:
        """One env's observation as ``reset`` and ``step`` return it (gymnax's
        ``observation_space(params)``; the gymnasium adapter's differs: see gtajax.interop.gym)."""
        n, cfg = self.resolution, self.config
        d = {
            "pixels": spaces.Box(0, np.iinfo(np.uint32).max, (n, n), np.uint32),  # render/packed.py
            "rgb": spaces.Box(0, 255, (n, n, 3), np.uint8),
            # one unit over the packed maximum: the decoded float may round up by an ulp
            "depth": spaces.Box(np.float32(0.0), np.float32((packed.DEPTH_MAX_UNITS + 1) / packed.DEPTH_SCALE),
                                (n, n), np.float32),
            "target": spaces.Discrete(objects.NUM_CATEGORIES),
            "teacher_present": spaces.Box(np.float32(0.0), np.float32(1.0), (), np.float32),
            "prev_action": spaces.Discrete(self.num_actions + 1),  # num_actions: the episode start
        }
        if cfg.feedback in fb.MASK_MODES:
            d["mask"] = spaces.Box(np.float32(0.0), np.float32(1.0), (n, n), np.float32)
        elif cfg.feedback == "binary":
            d["feedback"] = spaces.Box(np.float32(-1.0), np.float32(1.0), (), np.float32)
        elif cfg.feedback == "language":
            d["feedback_index"] = spaces.Discrete(language.NUM_SENTENCES)
        return spaces.Dict(d)

    # ---------------------------------------------------------------- episodes
    def _fresh(self, u, params: EnvParams) -> EnvState:
        """A new episode's state (no render) from ``u``, FRESH_UNIFORMS uniforms in [0, 1)."""
        b = params.bank
        kitchen = params.kitchens[uniform_index(u[0], params.kitchens.shape[0])]
        target = params.categories[uniform_index(u[1], params.categories.shape[0])]
        teacher = u[2] < params.teacher
        placement = placement_from_uniforms(u[3:3 + PLACEMENT_UNIFORMS], b.num_slots[kitchen])
        mask = b.slot_mask[kitchen]
        phi = unc.initial_map(mask)
        return EnvState(
            kitchen=kitchen,
            cell=b.start_cell[kitchen],
            yaw=b.start_yaw[kitchen],
            pitch=jnp.int32(camera.START_PITCH),
            placement=placement,
            target=target,
            teacher=teacher,
            t=jnp.int32(0),
            prev_action=jnp.int32(self.num_actions),
            phi=phi,
            lambda0=b.num_slots[kitchen].astype(jnp.float32) - 1.0,
            target_visible=jnp.bool_(False),
            stats=_zeros_stats(),
        )

    def _frame(self, state: EnvState, params: EnvParams, with_classes: bool = False):
        """Render the state's view as packed pixels (``gtajax.render.packed``), fenced into a buffer.

        With ``with_classes`` also return the semantic classes [H, W] (uint8), from a second pass.
        """
        b = params.bank
        pose = (state.cell * camera.NUM_YAWS + state.yaw) * camera.NUM_PITCHES + state.pitch
        out = packed_view(b.cache_rgbc, b.cache_depth, pose, b.cams[state.cell], state.yaw, state.pitch,
                          b.slots[state.kitchen], state.placement, state.target, self.resolution, with_classes)
        return out if with_classes else (out, None)

    def _observe(self, key, state: EnvState, params: EnvParams, px, asked_ok):
        """Observation dict for the policy: ``pixels`` (packed) plus its decoded channels."""
        cfg = self.config
        target_mask = packed.unpack_mask(px)
        obs = {
            "pixels": px,
            "rgb": packed.unpack_rgb(px),
            "depth": packed.unpack_depth(px),
            "target": state.target,
            "teacher_present": state.teacher.astype(jnp.float32),
            "prev_action": state.prev_action,
        }
        in_view = jnp.any(target_mask)
        if cfg.feedback in fb.MASK_MODES:
            m = target_mask
            if cfg.feedback == "noisy":
                m = fb.perturb_mask(key, m)
                # the policy reads the mask from the pixels' target bit: the teacher's noisy mask
                # replaces it there (success and in-view tests used the clean bit before this)
                obs["pixels"] = (px & jnp.uint32(0x7FFFFFFF)) | (m.astype(jnp.uint32) << 31)
            obs["mask"] = fb.mask_feedback(m, asked_ok)
        elif cfg.feedback == "binary":
            obs["feedback"] = fb.binary_feedback(asked_ok, in_view)
        elif cfg.feedback == "language":
            cam = params.bank.cams[state.cell]
            centre = object_centres(params.bank.slots[state.kitchen], state.placement)[state.target]
            close = unc.distance(centre, cam) <= SUCCESS_DISTANCE
            idx = language.feedback_sentence_index(
                asked_ok, True, in_view, state.target, state.placement.colour[state.target], close,
                language.position_cell(target_mask),
            )
            obs["feedback_index"] = idx
        return obs

    def with_embeddings(self, obs, params: EnvParams):
        """Add the sentence embeddings (``target_embedding``, and ``feedback_embedding`` in language
        mode) looked up from the shipped table; the hot path keeps indices only (1.5 KB per env
        and step saved), the policy looks them up itself."""
        obs = dict(obs)
        obs["target_embedding"] = params.embeddings[language.target_sentence_index(obs["target"])]
        if "feedback_index" in obs:
            obs["feedback_embedding"] = params.embeddings[obs["feedback_index"]]
        return obs

    def reset(self, key, params: EnvParams):
        u, k_obs = _draw(key)
        state = self._fresh(u, params)
        px, _ = self._frame(state, params)
        state = state._replace(target_visible=jnp.any(packed.unpack_mask(px)))
        return self._observe(k_obs, state, params, px, jnp.bool_(False)), state

    def step(self, key, state: EnvState, action, params: EnvParams, autoreset: bool = True):
        """One step, as named stages: the action's dynamics, its success and reward, the
        uncertainty map's update and the episode's tallies, then (``autoreset``: where the
        episode ended, a fresh one, gymnax's ``step_env`` + ``reset_env``) the new view rendered
        once and observed. Returns ``(obs, state, reward, done, info)``; see the module
        docstring for what belongs to which episode."""
        cfg, b = self.config, params.bank
        u_reset, k_obs = _draw(key)
        action = jnp.asarray(action, jnp.int32)
        invalid = (action < 0) | (action >= self.num_actions)
        a = jnp.where(invalid, -1, action)
        cell, yaw, pitch, pose = _dynamics(a, state.cell, state.yaw, state.pitch, b.moves)
        success, near = _success(a, state, b)
        asks = _ask_kinds(a, state)
        lam = _uncertainty_step(cfg, a, asks.asked_ok, state, cell, pose, b)
        stats, asks = _tally(cfg, a, state, cell, lam, asks)
        t = state.t + 1
        terminated = a == STOP
        truncated = (t >= cfg.max_steps) & ~terminated
        done = terminated | truncated
        reward = _reward(cfg, success, state, cell, lam.target_slot, b)
        info = _step_info(state, success, near, invalid, cell, yaw, pitch, t, terminated, truncated,
                          stats, lam, asks, b)
        cont = EnvState(
            kitchen=state.kitchen, cell=cell, yaw=yaw, pitch=pitch, placement=state.placement,
            target=state.target, teacher=state.teacher, t=t, prev_action=jnp.where(invalid, state.prev_action, a),
            phi=lam.phi, lambda0=state.lambda0, target_visible=state.target_visible, stats=stats,
        )
        if autoreset is False:
            # no reset (gymnasium / brax adapters, the evaluator): the terminal state and its own view
            new_state, shown = cont, asks.asked_ok
        else:
            # optimistic auto-reset: draw a fresh episode, keep it where done, render once;
            # a traced ``autoreset`` (step_batch_either) chooses per call, in one compile
            reset = done if autoreset is True else done & autoreset
            fresh = self._fresh(u_reset, params)
            new_state = jax.tree.map(lambda f, c: jnp.where(reset, f, c), fresh, cont)
            shown = asks.asked_ok & ~reset
        obs, new_state, seen = self._view(k_obs, new_state, params, shown)
        info.update(seen)
        return obs, new_state, reward, done, info

    def _view(self, key, state: EnvState, params: EnvParams, shown):
        """Render the state's view once and observe it: ``(obs, state with target_visible, info)``.
        The frame and these info keys belong to ``state`` (the fresh episode's start where one
        ended)."""
        cfg = self.config
        px, classes = self._frame(state, params, with_classes=cfg.info_classes)
        target_visible = jnp.any(packed.unpack_mask(px))
        state = state._replace(target_visible=target_visible)
        obs = self._observe(key, state, params, px, shown)
        info = {"target_visible": target_visible}
        if cfg.feedback == "noisy":  # the observation's target bit is the noisy mask; the clean one
            info["target_mask"] = packed.unpack_mask(px)
        if classes is not None:
            info["classes"] = classes
        return obs, state, info

    # ---------------------------------------------------------------- batched
    @functools.cached_property
    def reset_batch(self):
        return jax.jit(jax.vmap(self.reset, in_axes=(0, None)))

    @functools.cached_property
    def step_batch(self):
        return jax.jit(jax.vmap(self.step, in_axes=(0, 0, 0, None)))

    @functools.cached_property
    def step_batch_either(self):
        """``step_batch`` with ``autoreset`` a traced bool (the 5th argument): one compile that
        starts episodes (``True``) and keeps a finished one's terminal observation (``False``),
        as the replay tool needs."""
        return jax.jit(jax.vmap(self.step, in_axes=(0, 0, 0, None, None)))
