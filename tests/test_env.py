"""The environment step (gtajax/env/core.py) against docs/design.md §1, §3, §4, §5.

* dynamics, episode ends, success, reward, invalid actions and the config errors on hand-built
  states (a reset batch whose first rows are overwritten: kitchen, cell, yaw, pitch, placement…);
* the feedback modes case by case (Ask / no Ask × teacher present / absent × target in view / not);
* the noisy mask's scale and boundary shift measured on synthetic masks;
* the JAX env against ``tests/reference_env.py`` (an independent NumPy one-env step) over long
  random rollouts in every feedback mode, with the teacher present and absent;
* the uncertainty map's invariants over a 256 × 500 random rollout;
* SPL with a BFS oracle policy, and the bank's shortest paths against a BFS written here.

Compile time dominates (2 cores): every env is shared for the session (``conftest.env_factory``),
the segmentation env runs at batch 256 and the other modes at batch 16 only, at 16 px, over three
small kitchens; reset states of all modes come from one compiled ``reset_batch``.
"""

from __future__ import annotations

from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import ENV_KITCHENS, ENV_TEACHER
from gtajax import uncertainty as unc
from gtajax.env import feedback as fb
from gtajax.env import language
from gtajax.env.core import observation_key
from gtajax.world import objects
from reference_env import ASK, LOOK_DOWN, LOOK_UP, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, STOP, YAW_STEP, ReferenceEnv

B_BIG = 256  # the segmentation env's batch
B_SMALL = 16  # the other modes' batch
MODES_SMALL = ("binary", "noisy", "language", "none")
KIND_ID = {"nav": unc.NAV, "ask": unc.ASK, "none": unc.NONE}
APPLE = objects.CATEGORIES.index("Apple")
BOWL = objects.CATEGORIES.index("Bowl")
SLOT_LIFT = 0.04  # docs/design.md §2: the slot point is a small object's centre above the surface


# ------------------------------------------------------------------------------------------------
# shared fixtures and helpers
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def seg(env_factory):
    return env_factory("segmentation")


@pytest.fixture(scope="module")
def offsets(env_scenes):
    return np.cumsum([0] + [len(s.cams) for s in env_scenes])


@pytest.fixture(scope="module")
def reset_big(seg, env_params):
    """One reset batch (numpy) that every hand-built state and every rollout starts from."""
    keys = jax.random.split(jax.random.PRNGKey(0), B_BIG)
    _, state = seg.reset_batch(keys, env_params)
    return jax.device_get(state)


@pytest.fixture(scope="module")
def refs(env_scenes, env_params):
    """Factory ``refs(mode, teacher)`` → ``ReferenceEnv`` sharing the bank's render cache."""
    from gtajax.env.core import EnvConfig

    cache = (env_params.bank.cache_rgbc, env_params.bank.cache_depth)
    cats = np.asarray(env_params.categories)
    memo = {}

    def get(mode="segmentation", teacher=ENV_TEACHER):
        key = (mode, teacher)
        if key not in memo:
            cfg = EnvConfig(kitchens=ENV_KITCHENS, resolution=16, teacher=teacher, feedback=mode)
            memo[key] = ReferenceEnv(env_scenes, cfg, cats, teacher=teacher, cache=cache)
        return memo[key]

    return get


def small_base(reset_big, num_actions):
    s = jax.tree.map(lambda x: np.array(x[:B_SMALL]), reset_big)
    s.prev_action[:] = num_actions
    return s


def build_states(base, cases, offsets, num_slots, num_actions):
    """A copy of the numpy batch ``base`` whose first ``len(cases)`` rows are hand-built.

    Each case is a dict: kitchen, cell (local index), yaw, pitch, slot [7], colour [7], target;
    optional teacher (True), t (0), prev_action ("none"), phi (1 on every slot), target_visible
    (False).  Episode statistics start at zero."""
    s = jax.tree.map(lambda x: np.array(x), base)
    for i, c in enumerate(cases):
        k = c["kitchen"]
        n = int(num_slots[k])
        s.kitchen[i] = k
        s.cell[i] = offsets[k] + c["cell"]
        s.yaw[i] = c["yaw"]
        s.pitch[i] = c["pitch"]
        s.placement.slot[i] = c["slot"]
        s.placement.colour[i] = c["colour"]
        s.target[i] = c["target"]
        s.teacher[i] = c.get("teacher", True)
        s.t[i] = c.get("t", 0)
        s.prev_action[i] = c.get("prev_action", num_actions)
        s.phi[i] = 0.0
        s.phi[i, :n] = c.get("phi", 1.0)
        s.lambda0[i] = n - 1
        s.target_visible[i] = c.get("target_visible", False)
        for leaf in s.stats:
            leaf[i] = 0
    return s


def run_steps(env, params, state, actions, seed=0):
    """Step a numpy batch through ``env.step_batch`` for each row of ``actions`` [L, B]; returns the
    list of (obs, state, reward, done, info, keys) per step, numpy."""
    out = []
    st = jax.tree.map(jnp.asarray, state)
    key = jax.random.PRNGKey(seed)
    for a in actions:
        key, k = jax.random.split(key)
        keys = jax.random.split(k, len(a))
        obs, st, r, d, info = env.step_batch(keys, st, jnp.asarray(np.asarray(a), jnp.int32), params)
        out.append(jax.device_get((obs, st, r, d, info)) + (np.asarray(keys),))
    return out


def actions_for(batch, pattern, fill=ROTATE_RIGHT):
    """[L, batch] actions: column i follows pattern[i] (a list), the others ``fill``."""
    n = max(len(p) for p in pattern)
    a = np.full((n, batch), fill, np.int64)
    for i, p in enumerate(pattern):
        a[: len(p), i] = p
    return a


def far_slots(scene, cell, exclude, count=6):
    """The ``count`` slots farthest from ``cell``'s camera, not in ``exclude`` (distractors that
    cannot stand between the camera and a near target)."""
    d = np.linalg.norm(scene.slots - scene.cams[cell], axis=1)
    order = [int(s) for s in np.argsort(-d) if int(s) not in exclude]
    return order[:count]


def placement_with(target, target_slot, others):
    slot = np.zeros(objects.NUM_CATEGORIES, np.int64)
    slot[target] = target_slot
    rest = [c for c in range(objects.NUM_CATEGORIES) if c != target]
    slot[rest] = others
    return slot


def centre_distance(scene, cell, slot_pos, category):
    c = np.asarray(slot_pos, np.float64) + np.array([0.0, objects.SIZES[category][1] / 2, 0.0])
    return float(np.linalg.norm(c - scene.cams[cell]))


def shifted_slots(scene, cell, slot, category, distance):
    """The kitchen's slots with ``slot`` moved horizontally (along the camera → slot direction) so
    that the camera is exactly ``distance`` from the object's centre."""
    s = np.array(scene.slots, np.float64)
    cam = np.asarray(scene.cams[cell], np.float64)
    centre = s[slot] + np.array([0.0, objects.SIZES[category][1] / 2, 0.0])
    rel = centre - cam
    hor = np.array([rel[0], rel[2]])
    want = np.sqrt(distance**2 - rel[1] ** 2)
    hor = hor * want / np.linalg.norm(hor)
    s[slot, 0], s[slot, 2] = cam[0] + hor[0], cam[2] + hor[1]
    return s.astype(np.float32)


@pytest.fixture(scope="module")
def view_cases(refs, env_scenes):
    """Hand-found poses (the apple as target): ``near`` sees the target from ≤ 1.0 m (and still
    does with the slot moved to 0.999 m and 1.001 m: ``near_in`` / ``near_out`` slot arrays),
    ``far`` sees it from just over 1.0 m; ``away`` poses (yaw + 180°) see no target pixel."""
    ref = refs()
    colour = np.zeros(objects.NUM_CATEGORIES, np.int64)
    cands = []
    for k, sc in enumerate(env_scenes):
        for c in range(len(sc.cams)):
            for s in range(len(sc.slots)):
                cands.append((centre_distance(sc, c, sc.slots[s], APPLE), k, c, s))

    def sees(k, c, yaw, pitch, slot_idx, slots=None):
        return ref.frames.target_mask(k, c, yaw, pitch, slot_idx, colour, APPLE, slots).sum()

    def search(lo, hi, shift_check):
        picks = sorted([x for x in cands if lo < x[0] <= hi], key=lambda x: abs(x[0] - 1.0))
        for d, k, c, s in picks:
            sc = env_scenes[k]
            slot_idx = placement_with(APPLE, s, far_slots(sc, c, {s}))
            for pose in np.nonzero(sc.visible[c * 16 : (c + 1) * 16, s])[0]:
                yaw, pitch = divmod(int(pose), 4)
                if sees(k, c, yaw, pitch, slot_idx) < 2 or sees(k, c, (yaw + 2) % 4, pitch, slot_idx) > 0:
                    continue
                extra = {}
                if shift_check:
                    s_in = shifted_slots(sc, c, s, APPLE, 0.999)
                    s_out = shifted_slots(sc, c, s, APPLE, 1.001)
                    if sees(k, c, yaw, pitch, slot_idx, s_in) < 1 or sees(k, c, yaw, pitch, slot_idx, s_out) < 1:
                        continue
                    extra = {"slots_in": s_in, "slots_out": s_out}
                case = dict(kitchen=k, cell=c, yaw=yaw, pitch=pitch, slot=slot_idx, colour=colour.copy(),
                            target=APPLE, distance=d, **extra)
                return case
        raise AssertionError(f"no visible apple pose with distance in ({lo}, {hi}]")

    near = search(0.9, 1.0, True)
    excl = (near["kitchen"], int(near["slot"][APPLE]))
    cands = [x for x in cands if (x[1], x[3]) != excl]  # moving near's slot must not move far's
    far = search(1.0, 1.3, False)
    return {"near": near, "far": far}


def case_of(c, **kw):
    out = {k: v for k, v in c.items() if k in ("kitchen", "cell", "yaw", "pitch", "slot", "colour", "target")}
    out.update(kw)
    return out


def with_slots(params, kitchen, slots):
    """``params`` with kitchen ``kitchen``'s slot positions replaced (same shapes: no recompile)."""
    b = params.bank
    arr = np.array(b.slots)
    arr[kitchen, : len(slots)] = slots
    return params._replace(bank=b._replace(slots=jnp.asarray(arr)))


# ------------------------------------------------------------------------------------------------
# dynamics
# ------------------------------------------------------------------------------------------------


def _blocked_and_free(scene):
    """(cell, yaw) facing the room's outer wall (the blocked neighbour is on the grid's border ring:
    the footprint keeps the agent off the cells along the walls), facing an interior obstacle (a
    blocked neighbour inside the room), and facing a free neighbour."""
    nav = scene.kitchen.navigable
    wall = obstacle = free = None
    for c, (i, j) in enumerate(scene.kitchen.cells):
        for y, (di, dj) in YAW_STEP.items():
            a, b = i + di, j + dj
            inside = 0 < a < nav.shape[0] - 1 and 0 < b < nav.shape[1] - 1  # off the grid's border ring
            blocked = not (0 <= a < nav.shape[0] and 0 <= b < nav.shape[1]) or not nav[a, b]
            if blocked and not inside and wall is None:
                wall = (c, y)
            elif blocked and inside and obstacle is None:
                obstacle = (c, y)
            elif not blocked and free is None:
                free = (c, y, (a, b))
    assert wall and obstacle and free
    return wall, obstacle, free


def test_dynamics_hand_worked(seg, env_params, env_scenes, reset_big, offsets):
    sc = env_scenes[0]
    n_slots = np.asarray(env_params.bank.num_slots)
    wall, obstacle, free = _blocked_and_free(sc)
    slot = np.arange(7)
    col = np.zeros(7, np.int64)
    base = dict(kitchen=0, slot=slot, colour=col, target=APPLE)
    start = int(sc.kitchen.start_cell)
    cases = [
        dict(base, cell=start, yaw=1, pitch=1),  # 0: RotateRight ×4
        dict(base, cell=start, yaw=3, pitch=1),  # 1: RotateLeft ×4
        dict(base, cell=start, yaw=0, pitch=1),  # 2: LookUp ×4
        dict(base, cell=start, yaw=0, pitch=1),  # 3: LookDown ×4
        dict(base, cell=wall[0], yaw=wall[1], pitch=1),  # 4: MoveAhead into the outer wall ×2
        dict(base, cell=obstacle[0], yaw=obstacle[1], pitch=2),  # 5: MoveAhead into an obstacle ×2
        dict(base, cell=free[0], yaw=free[1], pitch=0),  # 6: MoveAhead onto a free cell
    ]
    state = build_states(reset_big, cases, offsets, n_slots, seg.num_actions)
    acts = actions_for(B_BIG, [[ROTATE_RIGHT] * 4, [ROTATE_LEFT] * 4, [LOOK_UP] * 4, [LOOK_DOWN] * 4,
                               [MOVE_AHEAD] * 2, [MOVE_AHEAD] * 2, [MOVE_AHEAD]])
    out = run_steps(seg, env_params, state, acts)
    yaw = np.array([o[1].yaw[:7] for o in out])
    pitch = np.array([o[1].pitch[:7] for o in out])
    cell = np.array([o[1].cell[:7] for o in out]) - offsets[0]
    t = np.array([o[1].t[:7] for o in out])
    assert list(yaw[:, 0]) == [2, 3, 0, 1]  # four RotateRight return to the start yaw
    assert list(yaw[:, 1]) == [2, 1, 0, 3]
    assert list(pitch[:, 2]) == [0, 0, 0, 0]  # −30° is the top
    assert list(pitch[:, 3]) == [2, 3, 3, 3]  # 60° is the bottom
    assert (cell[:, :4] == start).all() and (pitch[:, :2] == 1).all() and (yaw[:, 2:4] == 0).all()
    for i, c in ((4, wall), (5, obstacle)):  # blocked moves: pose unchanged, the step counted
        assert (cell[:2, i] == c[0]).all() and (yaw[:2, i] == c[1]).all()
        assert list(t[:2, i]) == [1, 2]
        assert not out[0][4]["moved"][i] and out[1][1].stats.distance[i] == 0.0
        assert np.allclose(out[0][2][i], -0.01)
    want = sc.cell_index(*free[2])
    assert cell[0, 6] == want and out[0][4]["moved"][6] and out[0][1].stats.distance[6] == pytest.approx(0.25)
    assert (t[:, :4] == np.arange(1, 5)[:, None]).all()
    assert not np.any([o[3][:7] for o in out])  # nothing ended


def test_agent_never_off_the_navigation_grid(rollout, env_scenes, offsets, env_params):
    r = rollout
    ck = np.asarray(env_params.bank.cell_kitchen)
    assert (ck[r["cell"]] == r["kitchen"]).all()
    prev_cell = np.concatenate([r["cell0"][None], r["cell"][:-1]])
    prev_yaw = np.concatenate([r["yaw0"][None], r["yaw"][:-1]])
    prev_k = np.concatenate([r["kitchen0"][None], r["kitchen"][:-1]])
    checked = 0
    for k, sc in enumerate(env_scenes):
        nav = sc.kitchen.navigable
        cells = sc.kitchen.cells
        # info["cell"] is the cell the action landed on (before any auto-reset)
        m = prev_k == k
        loc = r["info_cell"][m] - offsets[k]
        assert ((loc >= 0) & (loc < len(cells))).all()
        assert nav[cells[loc, 0], cells[loc, 1]].all()
        # MoveAhead goes to the facing neighbour iff it is navigable; nothing else moves
        p = prev_cell[m] - offsets[k]
        a = r["action"][m]
        di = np.array([YAW_STEP[y][0] for y in range(4)])[prev_yaw[m]]
        dj = np.array([YAW_STEP[y][1] for y in range(4)])[prev_yaw[m]]
        ni, nj = cells[p, 0] + di, cells[p, 1] + dj
        inside = (ni >= 0) & (ni < nav.shape[0]) & (nj >= 0) & (nj < nav.shape[1])
        ok = inside & nav[np.clip(ni, 0, nav.shape[0] - 1), np.clip(nj, 0, nav.shape[1] - 1)]
        li, lj = cells[loc, 0], cells[loc, 1]
        mv = a == MOVE_AHEAD
        assert ((li == np.where(mv & ok, ni, cells[p, 0])) & (lj == np.where(mv & ok, nj, cells[p, 1]))).all()
        checked += m.sum()
    assert checked == r["action"].size == 500 * B_BIG


# ------------------------------------------------------------------------------------------------
# episodes
# ------------------------------------------------------------------------------------------------


def test_stop_and_step_limit_end_episodes(seg, env_params, env_scenes, reset_big, offsets):
    n_slots = np.asarray(env_params.bank.num_slots)
    base = dict(kitchen=1, cell=3, yaw=0, pitch=1, slot=np.arange(7) + 2, colour=np.zeros(7, np.int64), target=APPLE)
    T = seg.config.max_steps
    cases = [dict(base, t=5), dict(base, t=T - 1), dict(base, t=T - 1), dict(base, t=10), dict(base, t=T - 2)]
    state = build_states(reset_big, cases, offsets, n_slots, seg.num_actions)
    acts = actions_for(B_BIG, [[STOP], [ROTATE_RIGHT], [STOP], [ROTATE_RIGHT], [ASK]])
    obs, st, r, d, info, _ = run_steps(seg, env_params, state, acts)[0]
    term, trunc, ep = info["terminated"], info["truncated"], info["episode"]
    assert (d[:5] == [True, True, True, False, False]).all()
    assert (term[:5] == [True, False, True, False, False]).all()
    assert (trunc[:5] == [False, True, False, False, False]).all()
    assert list(ep["length"][:3]) == [6, T, T]
    assert np.allclose(r[:5], -0.01)  # no success (facing an arbitrary way, target far)
    for i in range(3):  # auto-reset: a fresh episode's start
        k = int(st.kitchen[i])
        assert st.t[i] == 0 and st.pitch[i] == 1 and st.prev_action[i] == seg.num_actions
        assert st.cell[i] == offsets[k] + env_scenes[k].kitchen.start_cell
        assert st.yaw[i] == env_scenes[k].kitchen.start_yaw
        assert (st.phi[i] == np.asarray(env_params.bank.slot_mask)[k]).all()
        assert st.lambda0[i] == n_slots[k] - 1 and all(float(x[i]) == 0 for x in st.stats)
    assert st.t[3] == 11 and st.t[4] == T - 1 and st.cell[3] == offsets[1] + 3


def test_step_batch_either_resets_or_keeps_the_terminal_view(seg, env_params, env_scenes, reset_big, offsets):
    """``step_batch_either(..., True)`` is ``step_batch`` (auto-reset) leaf for leaf; with
    ``False`` it is the step without reset: where an episode ended, the terminal state and the
    view from it (the frame a no-op step from that state shows), elsewhere the same as auto-reset."""
    n_slots = np.asarray(env_params.bank.num_slots)
    base = dict(kitchen=1, cell=3, yaw=0, pitch=1, slot=np.arange(7) + 2, colour=np.zeros(7, np.int64), target=APPLE)
    T = seg.config.max_steps
    state = jax.tree.map(jnp.asarray, build_states(reset_big, [dict(base, t=5), dict(base, t=T - 1), dict(base, t=3)],
                                                   offsets, n_slots, seg.num_actions))
    acts = jnp.asarray(actions_for(B_BIG, [[STOP], [ROTATE_RIGHT], [ASK]])[0], jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(7), B_BIG)
    auto = jax.device_get(seg.step_batch(keys, state, acts, env_params))
    same = jax.device_get(seg.step_batch_either(keys, state, acts, env_params, True))
    for a, b in zip(jax.tree.leaves(auto), jax.tree.leaves(same)):
        np.testing.assert_array_equal(a, b)
    obs, st, r, d, info = jax.device_get(seg.step_batch_either(keys, state, acts, env_params, False))
    np.testing.assert_array_equal(r, auto[2])
    np.testing.assert_array_equal(d, auto[3])
    assert d[0] and d[1] and not d[2:].any()
    for i in (0, 1):  # the terminal pose, not a fresh episode's start
        assert st.t[i] == (6 if i == 0 else T) and st.cell[i] == offsets[1] + 3
        assert st.yaw[i] == (0 if i == 0 else 1)
    live = ~d
    np.testing.assert_array_equal(obs["pixels"][live], auto[0]["pixels"][live])
    # the terminal view is what the terminal state shows: a no-op (invalid action) step from it
    assert not (obs["pixels"][:2] == auto[0]["pixels"][:2]).all()  # (and not the fresh episode's)
    noop = jax.device_get(seg.step_batch_either(keys, jax.tree.map(jnp.asarray, st), jnp.full((B_BIG,), -1, jnp.int32),
                                                env_params, False))  # (env 1 would truncate again: no reset)
    np.testing.assert_array_equal(obs["pixels"][:2], noop[0]["pixels"][:2])
    np.testing.assert_array_equal(obs["rgb"][:2], noop[0]["rgb"][:2])


def _reset_frequencies(seg, params, reset_big, n_steps, seed):
    """Stop every env every step: each step auto-resets all of them."""
    st = jax.tree.map(jnp.asarray, reset_big)
    key = jax.random.PRNGKey(seed)
    stop = jnp.full((B_BIG,), STOP, jnp.int32)
    fresh = []
    for _ in range(n_steps):
        key, k = jax.random.split(key)
        _, st, _, d, _ = seg.step_batch(jax.random.split(k, B_BIG), st, stop, params)
        assert bool(jnp.all(d))
        fresh.append(jax.device_get(st))
    return jax.tree.map(lambda *x: np.concatenate(x), *fresh)


def test_auto_reset_frequencies(seg, env_params, reset_big):
    """4096 resets at η = 0.25 (the configured value) and 4096 at η = 0.75: teacher, kitchen and
    target frequencies within 4.5 standard errors of the configured ones (a false alarm every
    ~10⁵ runs); every placement puts the 7 categories at 7 distinct valid slots."""
    assert float(env_params.teacher) == ENV_TEACHER  # EnvConfig(teacher=…) reaches the params
    n_slots = np.asarray(env_params.bank.num_slots)
    cats = np.asarray(env_params.categories)
    for eta, seed in ((ENV_TEACHER, 1), (0.75, 2)):
        s = _reset_frequencies(seg, env_params._replace(teacher=jnp.float32(eta)), reset_big, 16, seed)
        n = len(s.teacher)
        assert n == 4096

        def close(p_hat, p):
            return abs(p_hat - p) <= 4.5 * np.sqrt(p * (1 - p) / n)

        assert close(s.teacher.mean(), eta), (eta, s.teacher.mean())
        for k in range(len(ENV_KITCHENS)):
            assert close((s.kitchen == k).mean(), 1 / len(ENV_KITCHENS))
        for c in cats:
            assert close((s.target == c).mean(), 1 / len(cats))
        assert np.isin(s.target, cats).all()
        slot = s.placement.slot
        assert (np.sort(slot, axis=1)[:, 1:] != np.sort(slot, axis=1)[:, :-1]).all()  # distinct
        assert (slot >= 0).all() and (slot < n_slots[s.kitchen][:, None]).all()
        assert (s.placement.colour >= 0).all() and (s.placement.colour < objects.PALETTE_SIZES[None]).all()
        # slots are uniform: the target's slot index over its kitchen's slot count is ~U(0, 1)
        u = (slot[np.arange(n), s.target] + 0.5) / n_slots[s.kitchen]
        assert abs(u.mean() - 0.5) < 4.5 * np.sqrt(1 / 12 / n)


def test_success_rule_both_sides_of_the_boundary(seg, env_params, env_scenes, reset_big, offsets, view_cases, refs):
    """Success = Stop ∧ ≥ 1 target pixel ∧ camera within 1.0 m of the target's centre."""
    near, far = view_cases["near"], view_cases["far"]
    n_slots = np.asarray(env_params.bank.num_slots)
    k = near["kitchen"]
    sc = env_scenes[k]
    ts = near["slot"][APPLE]
    away = dict(yaw=(near["yaw"] + 2) % 4)
    cases = [
        case_of(near),  # 0: visible, near → success
        case_of(near, **away),  # 1: near but facing away (no target pixel) → no success
        case_of(far),  # 2: visible but > 1.0 m → no success
        case_of(near),  # 3: visible and near but Ask instead of Stop → nothing
        case_of(near, teacher=False),  # 4: teacher absence does not matter
    ]
    state = build_states(reset_big, cases, offsets, n_slots, seg.num_actions)
    # first a no-op (invalid action) so the env renders the pose itself, then Stop
    acts = actions_for(B_BIG, [[-1, STOP], [-1, STOP], [-1, STOP], [-1, ASK], [-1, STOP]])
    for label, slots, dist, want0 in (
        ("natural", None, near["distance"], True),
        ("0.999 m", near["slots_in"], 0.999, True),
        ("1.001 m", near["slots_out"], 1.001, False),
    ):
        params = env_params if slots is None else with_slots(env_params, k, slots)
        if slots is not None:
            assert centre_distance(sc, near["cell"], slots[ts], APPLE) == pytest.approx(dist, abs=1e-6)
        o1, o2 = run_steps(seg, params, state, acts)
        vis = o1[1].target_visible
        assert list(vis[:5]) == [True, False, True, True, True], label
        assert o1[4]["target_near"][0] == want0 and o1[4]["target_near"][1] == want0, label
        assert not o1[4]["target_near"][2]
        succ, r, d = o2[4]["success"], o2[2], o2[3]
        assert list(succ[:5]) == [want0, False, False, False, want0], label
        assert np.allclose(r[:5], [9.99 if want0 else -0.01, -0.01, -0.01, -0.01, 9.99 if want0 else -0.01])
        assert list(d[:5]) == [True, True, True, False, True]
        assert o2[4]["episode"]["success"][0] == want0
    # the env's own render agrees with the reference renderer on these poses
    ref = refs()
    for i, c in enumerate(cases[:3]):
        s = ref.new_state(c["kitchen"], c["slot"], c["colour"], c["target"], True, c["cell"], c["yaw"], c["pitch"])
        assert ref.target_mask(s).any() == [True, False, True][i]


# ------------------------------------------------------------------------------------------------
# feedback modes
# ------------------------------------------------------------------------------------------------


def _feedback_cases(near):
    """8 cases (ask / no ask × teacher / none × in view / not) landing on the near pose or on its
    away pose; a no-ask step is a RotateRight from the yaw before.  Returns (cases, actions,
    (asked, teacher, in_view) per case)."""
    cases, acts, flags = [], [], []
    for in_view in (True, False):
        yaw = near["yaw"] if in_view else (near["yaw"] + 2) % 4
        for teacher in (True, False):
            for asked in (True, False):
                cases.append(case_of(near, yaw=yaw if asked else (yaw - 1) % 4, teacher=teacher))
                acts.append([ASK if asked else ROTATE_RIGHT])
                flags.append((asked, teacher, in_view))
    return cases, acts, flags


@pytest.mark.parametrize("mode", ["segmentation", "binary", "noisy", "language", "none"])
def test_feedback_modes_case_by_case(mode, env_factory, env_params, env_scenes, reset_big, offsets, view_cases):
    env = env_factory(mode)
    near, far = view_cases["near"], view_cases["far"]
    n_slots = np.asarray(env_params.bank.num_slots)
    batch = B_BIG if mode == "segmentation" else B_SMALL
    base = reset_big if batch == B_BIG else small_base(reset_big, env.num_actions)
    cases, acts, flags = _feedback_cases(near)
    cases.append(case_of(far))  # 8: Ask, teacher, in view but far (language: "far")
    acts.append([ASK])
    flags.append((True, True, True))
    state = build_states(base, cases, offsets, n_slots, env.num_actions)
    obs, st, r, d, info, keys = run_steps(env, env_params, state, actions_for(batch, acts))[0]
    target_mask = (obs["pixels"] >> 31).astype(bool)
    if mode == "noisy":  # the pixels' target bit (what the policy reads) is the noisy mask
        noisy_bit, target_mask = target_mask, info["target_mask"]
    assert not d[:9].any()
    for i, (asked, teacher, in_view) in enumerate(flags):
        tm = target_mask[i]
        assert tm.any() == in_view, i
        answered = asked and teacher
        if mode == "none":
            assert set(obs) & {"mask", "feedback", "feedback_index"} == set()
            assert info["invalid_action"][i] == asked  # no Ask action in the Baseline
        elif mode == "segmentation":
            want = tm if answered else np.zeros_like(tm)
            assert (obs["mask"][i] == want.astype(np.float32)).all(), i
        elif mode == "binary":
            assert obs["feedback"][i] == ((1.0 if in_view else 0.0) if answered else -1.0), i
        elif mode == "noisy":
            k_obs = observation_key(keys[i])  # the step's observation key
            want = np.asarray(fb.perturb_mask(k_obs, jnp.asarray(tm)))
            assert (noisy_bit[i] == want).all(), i
            if answered and in_view:
                assert (obs["mask"][i] == want).all() and want.any(), i
            else:
                assert not obs["mask"][i].any(), i
        elif mode == "language":
            name = "apple"
            colour = objects.PALETTES[APPLE][int(cases[i]["colour"][APPLE])]
            if not answered:
                text = f"The target object is {name}."
            elif not in_view:
                text = f"The {name} is absent from the frame."
            else:
                ys, xs = np.nonzero(tm)
                h = tm.shape[0]
                row, col = int(3 * (ys + 0.5).mean() // h), int(3 * (xs + 0.5).mean() // h)
                pos = ["top-left", "top", "top-right", "left", "middle", "right", "bottom-left", "bottom",
                       "bottom-right"][3 * row + col]
                dist = "close" if i < 8 else "far"
                text = f"The {colour} {name} is {dist}, at the {pos} of the frame."
            assert language.enumerate_sentences()[int(obs["feedback_index"][i])] == text, (i, text)
    assert (obs["teacher_present"][:9] == np.array([f[1] for f in flags], np.float32)).all()


def test_language_sentence_index_hand_built():
    s = language.enumerate_sentences()

    def idx(asked, teacher, in_view, cat, colour, close, pos):
        return int(language.feedback_sentence_index(asked, teacher, in_view, cat, colour, close, pos))

    bread, cup = objects.CATEGORIES.index("Bread"), objects.CATEGORIES.index("Cup")
    assert s[idx(True, True, True, APPLE, 0, True, 0)] == "The red apple is close, at the top-left of the frame."
    assert s[idx(True, True, True, APPLE, 2, False, 8)] == "The yellow apple is far, at the bottom-right of the frame."
    assert s[idx(True, True, True, bread, 1, True, 4)] == "The yellow bread is close, at the middle of the frame."
    assert s[idx(True, True, False, cup, 0, True, 4)] == "The cup is absent from the frame."
    assert s[idx(True, False, True, cup, 0, True, 4)] == "The target object is cup."  # no teacher
    assert s[idx(False, True, True, bread, 0, True, 4)] == "The target object is bread."  # no Ask

    def blob(y0, y1, x0, x1, n=16):
        m = np.zeros((n, n), bool)
        m[y0:y1, x0:x1] = True
        return int(language.position_cell(jnp.asarray(m)))

    assert blob(0, 3, 0, 3) == 0  # top-left
    assert blob(0, 2, 6, 10) == 1  # top
    assert blob(1, 4, 12, 16) == 2  # top-right
    assert blob(6, 10, 0, 2) == 3  # left
    assert blob(6, 10, 6, 10) == 4  # middle
    assert blob(6, 10, 13, 16) == 5  # right
    assert blob(13, 16, 1, 4) == 6  # bottom-left
    assert blob(11, 16, 7, 9) == 7  # bottom
    assert blob(14, 16, 14, 16) == 8  # bottom-right
    # a mask across two cells: the centroid decides (rows 3..8 → centre 6.0 → row cell 1)
    assert blob(3, 9, 0, 4) == 3


def _two_boxes(n, a, b, size):
    """Two size×size squares at (a, a) and (b, b) (top-left corners) in an n×n mask."""
    m = np.zeros((n, n), bool)
    m[a : a + size, a : a + size] = True
    m[b : b + size, b : b + size] = True
    return m


@pytest.mark.parametrize("n, a, b, size", [(224, 30, 130, 50), (64, 8, 38, 16)])
def test_noisy_mask_scale_and_boundary(n, a, b, size):
    """Scale ∈ [0.6, 1.0] per axis (from the distance between the two squares' centres) and
    boundary shift |k| ≤ 5 px rescaled to the resolution (from each square's size after scaling)."""
    mask = _two_boxes(n, a, b, size)
    keys = jax.random.split(jax.random.PRNGKey(7), 160)
    out = np.asarray(jax.jit(jax.vmap(fb.perturb_mask, in_axes=(0, None)))(keys, jnp.asarray(mask)))
    kmax = max(1, round(5 * n / 224))
    assert fb.boundary_steps(n) == kmax
    d0 = b - a  # centre distance of the squares, per axis
    mid = (a + b + size) / 2  # the mask's centre
    sy, sx, ks = [], [], []
    for m in out:
        parts = []
        for quad in (slice(0, int(mid)), slice(int(mid), n)):
            sub = np.zeros_like(m)
            sub[quad, quad] = m[quad, quad]
            ys, xs = np.nonzero(sub)
            assert len(ys) > 0
            parts.append((ys.min(), ys.max() + 1, xs.min(), xs.max() + 1))
        (ay0, ay1, ax0, ax1), (by0, by1, bx0, bx1) = parts
        s_y = ((by0 + by1) / 2 - (ay0 + ay1) / 2) / d0
        s_x = ((bx0 + bx1) / 2 - (ax0 + ax1) / 2) / d0
        sy.append(s_y)
        sx.append(s_x)
        for h, s in ((ay1 - ay0, s_y), (by1 - by0, s_y), (ax1 - ax0, s_x), (bx1 - bx0, s_x)):
            ks.append((h - s * size) / 2)  # size after scaling is s·size (±1 px), then ±2k
    sy, sx, ks = np.array(sy), np.array(sx), np.array(ks)
    tol_s = 1.5 / d0  # centres are pixel-quantised
    for s in (sy, sx):
        assert s.min() >= 0.6 - tol_s and s.max() <= 1.0 + tol_s, (s.min(), s.max())
        assert s.min() < 0.65 and s.max() > 0.95  # the whole range is used
    assert np.abs(ks).max() <= kmax + 1.0, np.abs(ks).max()
    assert ks.min() < -kmax + 1.0 and ks.max() > kmax - 1.0  # both dilation and erosion occur
    # no perturbation of an empty mask creates pixels
    empty = np.asarray(fb.perturb_mask(keys[0], jnp.zeros((n, n), bool)))
    assert not empty.any()


# ------------------------------------------------------------------------------------------------
# invalid actions and configuration errors
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode, bad", [("none", (-1, 6, 7, 99)), ("segmentation", (-1, 7, 99))])
def test_invalid_actions_are_counted_no_ops(mode, bad, env_factory, env_params, reset_big, offsets, view_cases):
    env = env_factory(mode)
    batch = B_BIG if mode == "segmentation" else B_SMALL
    base = reset_big if batch == B_BIG else small_base(reset_big, env.num_actions)
    n_slots = np.asarray(env_params.bank.num_slots)
    near = view_cases["near"]
    cases = [case_of(near, t=7, prev_action=ROTATE_LEFT, phi=0.5, target_visible=True) for _ in bad]
    cases.append(case_of(near, t=7))
    state = build_states(base, cases, offsets, n_slots, env.num_actions)
    acts = np.full((1, batch), ROTATE_RIGHT)
    acts[0, : len(bad)] = bad
    look, dp = (LOOK_DOWN, 1) if near["pitch"] < 3 else (LOOK_UP, -1)
    acts[0, len(bad)] = look
    obs, st, r, d, info, _ = run_steps(env, env_params, state, acts)[0]
    m = len(bad)
    assert info["invalid_action"][:m].all() and not info["invalid_action"][m:].any()
    assert (st.t[: m + 1] == 8).all()  # a step is counted either way
    assert not d[: m + 1].any() and np.allclose(r[: m + 1], -0.01)
    for f in ("cell", "yaw", "pitch", "phi", "prev_action", "target_visible"):
        assert (getattr(st, f)[:m] == getattr(state, f)[:m]).all(), f
    assert (info["action_kind"][:m] == unc.NONE).all() and not info["asked"][:m].any()
    assert st.pitch[m] == state.pitch[m] + dp and st.prev_action[m] == look
    assert (obs["prev_action"][:m] == ROTATE_LEFT).all()


@pytest.mark.parametrize("mode", ("segmentation",) + MODES_SMALL)
def test_observations_lie_in_the_observation_space(mode, env_factory, env_params, reset_big):
    """gymnax's spaces: every env's observation after a reset and after a step of random actions
    lies in ``observation_space(params)`` (keys, shapes, dtypes, bounds), and ``action_space`` holds
    exactly the actions ``step`` accepts."""
    env = env_factory(mode)
    space, acts = env.observation_space(env_params), env.action_space(env_params)
    assert acts.n == env.num_actions == (6 if mode == "none" else 7)
    assert all(acts.contains(np.int64(a)) for a in range(env.num_actions)) and not acts.contains(np.int64(env.num_actions))
    st = reset_big if mode == "segmentation" else small_base(reset_big, env.num_actions)
    b = len(np.asarray(st.t))
    rng = np.random.default_rng(3)
    for t in range(2):
        a = jnp.asarray(rng.integers(0, env.num_actions, size=b), jnp.int32)
        obs, st, _, _, _ = env.step_batch(jax.random.split(jax.random.PRNGKey(40 + t), b), st, a, env_params)
        obs = jax.device_get(obs)
        assert set(obs) == set(space.spaces), (sorted(obs), sorted(space.spaces))
        for i in range(0, b, max(1, b // 8)):
            one = {k: (np.asarray(v[i]) if v[i].ndim else v[i][()]) for k, v in obs.items()}
            for k, sub in space.spaces.items():
                assert sub.contains(one[k]), (mode, k, one[k].dtype, np.shape(one[k]))


def test_config_errors(monkeypatch):
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    with pytest.raises(ValueError, match="'rgb'.*segmentation"):
        EnvConfig(feedback="rgb")
    with pytest.raises(ValueError, match="'validation'.*both_seen"):
        EnvConfig(split="validation")
    for eta in (1.5, -0.1, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="teacher"):
            EnvConfig(teacher=eta)
    with pytest.raises(ValueError, match="Banana"):
        EnvConfig(categories=("Banana",))
    with pytest.raises(ValueError, match="scenes"):
        ObjectNavEnv(EnvConfig(scenes="nowhere")).default_params()
    import gtajax.env.splits as splits_lib

    monkeypatch.setattr(splits_lib, "builtin_kitchen_names", lambda split=None: [])  # the split's own list
    with pytest.raises(ValueError, match="no kitchens"):
        ObjectNavEnv(EnvConfig(split="unseen_scenes")).default_params()


# ------------------------------------------------------------------------------------------------
# the JAX env against the NumPy reference, and the big random rollout
# ------------------------------------------------------------------------------------------------

STAT_FIELDS = ("distance", "asks", "consecutive", "vapid", "insignificant", "nav_actions", "nav_dlambda", "ask_dlambda")
EP_INT = ("success", "length", "asks", "consecutive_asks", "vapid_asks", "insignificant_asks", "nav_actions",
          "teacher", "target")
EP_FLOAT = ("spl", "shortest_path", "distance", "nav_dlambda", "ask_dlambda", "lambda0", "lambda_final")


def _rgb565(rgb):
    r, g, b = rgb[..., 0] >> 3, rgb[..., 1] >> 2, rgb[..., 2] >> 3
    return np.stack([(r << 3) | (r >> 2), (g << 2) | (g >> 4), (b << 3) | (b >> 2)], -1).astype(np.uint8)


def _compare(ref, rs, i, a, res, o, sn, r, d, info, mode, keys, offsets, t, errors):
    """Step the reference env ``i`` and compare it with the JAX step's outputs; re-sync on done."""

    def err(what, want, got):
        if len(errors) < 20:
            errors.append(f"step {t} env {i} action {a} ({mode}): {what}: reference {want!r}, jax {got!r}")
        elif len(errors) == 20:
            errors.append("… (more)")

    s = rs[i]
    k = s.kitchen
    ro, rr, rterm, rtrunc, ri = ref.step(s, a, noise_key=observation_key(keys[i]))
    res["teachers"].add(bool(s.teacher))
    res["asks"] += int(ri["asked"])
    res["answered"] += int(ri["kind"] == "ask")
    if abs(rr - r[i]) > 1e-5:
        err("reward", rr, r[i])
    for key in ("terminated", "truncated", "success", "invalid_action", "moved", "target_near",
                "target_slot_in_view", "asked", "ask_consecutive", "ask_vapid", "ask_insignificant"):
        if bool(ri[key]) != bool(info[key][i]):
            err(key, ri[key], info[key][i])
    for key in ("lambda_before", "lambda_after", "dlambda"):
        if abs(ri[key] - info[key][i]) > 2e-4:
            err(key, ri[key], info[key][i])
    if KIND_ID[ri["kind"]] != info["action_kind"][i]:
        err("action kind", ri["kind"], info["action_kind"][i])
    if (s.cell + offsets[k], s.yaw, s.pitch) != (info["cell"][i], info["yaw"][i], info["pitch"][i]):
        err("pose", (s.cell + offsets[k], s.yaw, s.pitch), (info["cell"][i], info["yaw"][i], info["pitch"][i]))
    if rterm or rtrunc:
        res["episodes"] += 1
        ep = ri["episode"]
        for key in EP_INT:
            if int(ep[key]) != int(info["episode"][key][i]):
                err(f"episode {key}", ep[key], info["episode"][key][i])
        for key in EP_FLOAT:
            if abs(float(ep[key]) - float(info["episode"][key][i])) > 1e-3:
                err(f"episode {key}", ep[key], info["episode"][key][i])
        rs[i] = ref.from_jax(sn, i, offsets)  # the fresh episode drawn by the JAX reset
        if rs[i].target_visible != bool(sn.target_visible[i]):
            err("target visible after reset", rs[i].target_visible, sn.target_visible[i])
        return
    n = len(s.phi)
    if (s.cell + offsets[k], s.yaw, s.pitch, s.t, s.prev_action) != (
        sn.cell[i], sn.yaw[i], sn.pitch[i], sn.t[i], sn.prev_action[i]
    ):
        err("state", (s.cell + offsets[k], s.yaw, s.pitch, s.t, s.prev_action),
            (sn.cell[i], sn.yaw[i], sn.pitch[i], sn.t[i], sn.prev_action[i]))
    if np.abs(s.phi - sn.phi[i, :n]).max() > 1e-5 or sn.phi[i, n:].any():
        err("phi max abs diff", 0.0, float(np.abs(s.phi - sn.phi[i, :n]).max()))
    for j, f in enumerate(STAT_FIELDS):
        if abs(float(getattr(s.stats, f)) - float(sn.stats[j][i])) > 1e-3:
            err(f"stats {f}", getattr(s.stats, f), sn.stats[j][i])
    if s.target_visible != bool(sn.target_visible[i]):
        err("target visible", s.target_visible, sn.target_visible[i])
    # the observation
    jm = (o["pixels"][i] >> 31).astype(bool)
    if mode == "noisy":  # the pixels carry the noisy mask, what the policy's mask channel reads
        if ri["kind"] == "ask" and not (rterm or rtrunc) and not (jm == ro["mask"]).all():
            err("noisy mask in the pixels", int(ro["mask"].sum()), int(jm.sum()))
        jm = info["target_mask"][i]
    if not (jm == ro["target_mask"]).all():
        err("target mask pixels", int(ro["target_mask"].sum()), int(jm.sum()))
    if not (_rgb565(ro["rgb"]) == o["rgb"][i]).all():
        err("rgb", "", "differs")
    if np.abs(np.minimum(ro["depth"], 32.767) - o["depth"][i]).max() > 6e-4:
        err("depth", "", float(np.abs(np.minimum(ro["depth"], 32.767) - o["depth"][i]).max()))
    if (ro["target"], ro["teacher_present"], ro["prev_action"]) != (o["target"][i], o["teacher_present"][i],
                                                                    o["prev_action"][i]):
        err("obs scalars", (ro["target"], ro["teacher_present"], ro["prev_action"]),
            (o["target"][i], o["teacher_present"][i], o["prev_action"][i]))
    if mode in ("segmentation", "noisy") and not (ro["mask"] == o["mask"][i]).all():
        err("feedback mask", int(ro["mask"].sum()), int(o["mask"][i].sum()))
    if mode == "binary" and ro["feedback"] != o["feedback"][i]:
        err("binary feedback", ro["feedback"], o["feedback"][i])
    if mode == "language" and ro["feedback_index"] != o["feedback_index"][i]:
        err("sentence", ro["feedback_sentence"], language.enumerate_sentences()[int(o["feedback_index"][i])])


def _random_actions(rng, batch, num_actions, n):
    """Mostly moves, some turns/looks, 22 % Asks, 1 % Stop, 3 % invalid (−1, num_actions, 99)."""
    if num_actions == 7:
        p = np.array([0.33, 0.12, 0.12, 0.08, 0.09, 0.01, 0.22, 0.01, 0.01, 0.01])
        vals = np.array([0, 1, 2, 3, 4, 5, 6, -1, 7, 99])
    else:
        p = np.array([0.45, 0.15, 0.15, 0.1, 0.1, 0.02, 0.01, 0.01, 0.01])
        vals = np.array([0, 1, 2, 3, 4, 5, 6, -1, 99])
    return vals[rng.choice(len(vals), size=(n, batch), p=p / p.sum())]


def rollout_against_reference(env, params, ref, state0, steps, compare_envs, seed, record=False):
    """Random rollout of the batch; the first ``compare_envs`` envs are stepped by the reference too."""
    rng = np.random.default_rng(seed)
    acts = _random_actions(rng, len(state0.t), env.num_actions, steps)
    offsets = ref.frames.cell_offset
    rs = [ref.from_jax(state0, i, offsets) for i in range(compare_envs)]
    errors = [f"initial target_visible env {i}" for i in range(compare_envs)
              if rs[i].target_visible != bool(state0.target_visible[i])]
    res = {"errors": errors, "teachers": set(), "asks": 0, "answered": 0, "episodes": 0}
    rec = {k: [] for k in ("cell", "kitchen", "yaw", "pitch", "t", "phi", "lambda0", "teacher", "target_slot",
                           "info_cell", "info_yaw", "info_pitch", "done", "terminated", "truncated", "success",
                           "reward", "lambda_before", "lambda_after", "dlambda", "kind", "in_view", "consecutive",
                           "spl", "ep_success", "ep_length", "ep_shortest", "ep_distance")}
    st = jax.tree.map(jnp.asarray, state0)
    key = jax.random.PRNGKey(seed)
    for t in range(steps):
        key, k = jax.random.split(key)
        keys = jax.random.split(k, len(acts[t]))
        o, st, r, d, info = env.step_batch(keys, st, jnp.asarray(acts[t], jnp.int32), params)
        o, sn, r, d, info, keys = jax.device_get((o, st, r, d, info, keys))
        for i in range(compare_envs):
            _compare(ref, rs, i, int(acts[t, i]), res, o, sn, r, d, info, env.config.feedback, keys, offsets, t,
                     errors)
        if record:
            tgt = sn.placement.slot[np.arange(len(sn.t)), sn.target]
            for name, v in (("cell", sn.cell), ("kitchen", sn.kitchen), ("yaw", sn.yaw), ("pitch", sn.pitch),
                            ("t", sn.t), ("phi", sn.phi), ("lambda0", sn.lambda0), ("teacher", sn.teacher),
                            ("target_slot", tgt), ("info_cell", info["cell"]), ("info_yaw", info["yaw"]),
                            ("info_pitch", info["pitch"]), ("done", d), ("terminated", info["terminated"]),
                            ("truncated", info["truncated"]), ("success", info["success"]), ("reward", r),
                            ("lambda_before", info["lambda_before"]), ("lambda_after", info["lambda_after"]),
                            ("dlambda", info["dlambda"]), ("kind", info["action_kind"]),
                            ("in_view", info["target_slot_in_view"]), ("consecutive", info["ask_consecutive"]),
                            ("spl", info["episode"]["spl"]), ("ep_success", info["episode"]["success"]),
                            ("ep_length", info["episode"]["length"]), ("ep_shortest", info["episode"]["shortest_path"]),
                            ("ep_distance", info["episode"]["distance"])):
                rec[name].append(v)
    if record:
        res.update({k: np.stack(v) for k, v in rec.items()})
        res["action"] = acts
        for f in ("cell", "kitchen", "yaw", "pitch", "phi", "teacher", "t"):
            res[f + "0"] = np.asarray(getattr(state0, f))
        res["target_slot0"] = state0.placement.slot[np.arange(len(state0.t)), state0.target]
    return res


@pytest.fixture(scope="module")
def rollout(seg, env_params, reset_big, refs):
    """256 envs × 500 random steps at η = 0.5 (segmentation); envs 0–7 also run the reference."""
    params = env_params._replace(teacher=jnp.float32(0.5))
    return rollout_against_reference(seg, params, refs("segmentation", 0.5), reset_big, 500, 8, seed=11, record=True)


def test_segmentation_matches_reference(rollout):
    assert rollout["errors"] == []
    assert rollout["teachers"] == {True, False} and rollout["answered"] > 50 and rollout["episodes"] > 10


@pytest.mark.parametrize("mode", MODES_SMALL)
def test_mode_matches_reference(mode, env_factory, env_params, reset_big, refs):
    env = env_factory(mode)
    params = env_params._replace(teacher=jnp.float32(0.5))
    state0 = small_base(reset_big, env.num_actions)
    res = rollout_against_reference(env, params, refs(mode, 0.5), state0, 100, B_SMALL, seed=20 + len(mode))
    assert res["errors"] == []
    assert res["teachers"] == {True, False} and res["episodes"] > 5
    if mode != "none":
        assert res["answered"] > 30


def test_reward_shaping_matches_reference(env_scenes, env_params, reset_big):
    """The optional distance-reduction reward (AllenAct's shaping_weight) equals the reference's,
    whose goal distances come from a multi-source BFS out of the success cells."""
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    cfg = EnvConfig(kitchens=ENV_KITCHENS, resolution=16, teacher=0.5, feedback="none", reward_shaping=2.0)
    env = ObjectNavEnv(cfg)
    params = env_params._replace(teacher=jnp.float32(0.5))
    cache = (env_params.bank.cache_rgbc, env_params.bank.cache_depth)
    ref = ReferenceEnv(env_scenes, cfg, np.asarray(env_params.categories), teacher=0.5, cache=cache)
    res = rollout_against_reference(env, params, ref, small_base(reset_big, env.num_actions), 100, B_SMALL, seed=5,
                                    record=True)
    assert res["errors"] == [] and res["episodes"] > 5
    # not vacuous: moves towards the goal earn 2·0.25 − 0.01, moves away −2·0.25 − 0.01
    r = res["reward"][~res["success"]]
    assert np.isclose(r, 0.49).any() and np.isclose(r, -0.51).any()
    assert (np.isclose(r[:, None], [-0.01, 0.49, -0.51], atol=1e-5).any(-1)).all()
    sc = env_scenes[0]
    g = sc.goal_distance
    assert g.min() == 0 and np.isfinite(g).all() and g.max() >= 1.0
    assert np.allclose(g[sc.kitchen.start_cell], sc.shortest)


# ------------------------------------------------------------------------------------------------
# uncertainty map invariants (issue 4)
# ------------------------------------------------------------------------------------------------


def _before(r, name):
    return np.concatenate([r[name + "0"][None], r[name][:-1]])


def test_phi_and_lambda_invariants(rollout, env_params):
    r = rollout
    mask = np.asarray(env_params.bank.slot_mask)
    phi, phi0 = r["phi"], _before(r, "phi")
    assert (phi >= 0).all() and (phi <= 1).all()
    assert not phi[~mask[r["kitchen"]]].any()  # padding stays 0
    cont = ~r["done"]  # within an episode: the state after the step continues the one before
    assert (phi[cont] <= phi0[cont] + 1e-7).all()  # Φ never rises
    lam = phi.sum(-1) - phi.max(-1)
    assert (r["lambda_after"] >= -1e-5).all() and (r["lambda_before"] >= -1e-5).all()
    assert (r["lambda_after"] <= r["lambda_before"] + 1e-5).all()  # λ non-increasing
    assert np.allclose(r["lambda_after"][cont], lam[cont], atol=1e-4)
    lam0_b = phi0.sum(-1) - phi0.max(-1)
    assert np.allclose(r["lambda_before"], lam0_b, atol=1e-4)
    # λ₀ = |P_s| − 1 at every episode start (the reset batch and every auto-reset)
    n = np.asarray(env_params.bank.num_slots)
    starts = r["done"]
    assert (r["lambda0"] == n[r["kitchen"]] - 1).all()
    assert (phi[starts] == mask[r["kitchen"][starts]]).all() and (r["t"][starts] == 0).all()
    assert np.allclose(lam[starts], n[r["kitchen"][starts]] - 1)
    assert (r["phi0"] == mask[r["kitchen0"]]).all()
    assert starts.sum() > 500


def test_asks_on_phi(rollout, env_params):
    """An answered Ask with the target out of view zeros every visible slot; an Ask right after an
    Ask changes nothing (teacher or not); the map's λ drop is what the ask-kind flags see."""
    r = rollout
    vis_tab = np.asarray(env_params.bank.visible)
    pose = (r["info_cell"] * 4 + r["info_yaw"]) * 4 + r["info_pitch"]
    vis = vis_tab[pose]  # [T, B, S]
    cont = ~r["done"]
    teacher0 = _before(r, "teacher")
    ask = r["action"] == ASK
    zero = ask & teacher0 & ~r["in_view"] & cont
    assert zero.sum() > 100
    assert (r["phi"][zero][vis[zero]] == 0).all()
    assert (r["kind"][ask & teacher0] == unc.ASK).all() and (r["kind"][ask & ~teacher0] == unc.NONE).all()
    # the previous action of the same episode (invalid actions are no-ops and do not count) was an
    # Ask: Φ unchanged
    prev_ask = np.zeros_like(ask)
    last = np.full(ask.shape[1], -2)
    for t in range(len(ask)):
        prev_ask[t] = last == ASK
        a = r["action"][t]
        valid = (a >= 0) & (a < 7)
        last = np.where(r["done"][t], -2, np.where(valid, a, last))
    cons = ask & prev_ask & cont
    assert cons.sum() > 100
    phi0 = _before(r, "phi")
    assert (r["phi"][cons] == phi0[cons]).all() and (r["dlambda"][cons] == 0).all()
    assert r["consecutive"][cons].all() and not r["consecutive"][ask & ~prev_ask].any()
    # in view: an answered Ask keeps Φ at the target's slot
    seen = ask & teacher0 & r["in_view"] & cont
    if seen.any():
        ts = r["target_slot"][seen]
        assert (r["phi"][seen][np.arange(len(ts)), ts] == phi0[seen][np.arange(len(ts)), ts]).all()


def test_lambda_hand_built(seg, env_params, reset_big, offsets, view_cases):
    """λ = 0 with one slot left, λ = the smaller value with two, through the env and directly."""
    n_slots = np.asarray(env_params.bank.num_slots)
    near = view_cases["near"]
    n = int(n_slots[near["kitchen"]])
    one = np.zeros(n)
    one[3] = 0.7
    two = one.copy()
    two[5] = 0.4
    cases = [case_of(near, phi=one), case_of(near, phi=two), case_of(near, phi=np.ones(n))]
    state = build_states(reset_big, cases, offsets, n_slots, seg.num_actions)
    info = run_steps(seg, env_params, state, actions_for(B_BIG, [[-1]] * 3))[0][4]
    assert info["lambda_before"][0] == 0.0 and info["lambda_after"][0] == 0.0
    assert info["lambda_before"][1] == pytest.approx(0.4)
    assert info["lambda_before"][2] == pytest.approx(n - 1) and info["uncertainty_initial"][2] == n - 1
    m = np.zeros(8, bool)
    m[:4] = True
    phi = jnp.asarray([0.0, 0.9, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5])  # padding values never count
    assert float(unc.uncertainty(phi, jnp.asarray(m))) == 0.0


# ------------------------------------------------------------------------------------------------
# SPL (issue 4)
# ------------------------------------------------------------------------------------------------


def _bfs(nav, start):
    """Cell distances and parents from ``start`` over the 4-connected navigable grid."""
    dist = -np.ones(nav.shape, np.int64)
    parent = {}
    dist[start] = 0
    q = deque([start])
    while q:
        i, j = q.popleft()
        for y, (di, dj) in YAW_STEP.items():
            a, b = i + di, j + dj
            if 0 <= a < nav.shape[0] and 0 <= b < nav.shape[1] and nav[a, b] and dist[a, b] < 0:
                dist[a, b] = dist[i, j] + 1
                parent[(a, b)] = ((i, j), y)
                q.append((a, b))
    return dist, parent


def test_bank_shortest_paths_equal_bfs(env_scenes, env_params):
    """l_i per target category: geodesic distance from the start to the nearest cell from which the
    slot is seen (``in(view, p)`` at some yaw/pitch) with the camera within 1.0 m of the object's
    centre (half the category's height above the surface)."""
    bank_short = np.asarray(env_params.bank.shortest)
    for k, sc in enumerate(env_scenes):
        kit = sc.kitchen
        dist, _ = _bfs(kit.navigable, tuple(kit.cells[kit.start_cell]))
        cd = dist[kit.cells[:, 0], kit.cells[:, 1]]
        assert (cd >= 0).all()
        seen = sc.visible.reshape(len(sc.cams), 16, -1).any(axis=1)  # [C, S]
        for c in range(len(objects.CATEGORIES)):
            pts = sc.slots + np.array([0.0, objects.SIZES[c][1] / 2, 0.0], np.float32)
            near = np.linalg.norm(sc.cams[:, None, :] - pts[None], axis=-1) <= 1.0
            ok = seen & near
            assert ok.any(axis=0).all()  # every slot of P_s allows success for every category
            want = np.array([cd[ok[:, s]].min() for s in range(len(sc.slots))]) * 0.25
            assert np.allclose(bank_short[k, : len(sc.slots), c], want)
            assert np.allclose(sc.shortest[:, c], want)


def _oracle_actions(ref, s):
    """BFS oracle: shortest path to the nearest cell from which Stop succeeds (some yaw/pitch shows a
    target pixel, camera within 1.0 m of the target's centre), turn/look to that view, Stop.
    Returns (actions, path length in metres)."""
    sc = ref.scenes[s.kitchen]
    kit = sc.kitchen
    centre = ref.object_centre(s.kitchen, int(s.slot[s.target]), s.target)
    d = np.linalg.norm(sc.cams - centre, axis=1)
    views = {}
    for c in np.nonzero(d <= 1.0)[0]:
        for yaw in range(4):
            fwd = np.array([np.sin(yaw * np.pi / 2), np.cos(yaw * np.pi / 2)])
            if fwd @ (centre[[0, 2]] - sc.cams[c][[0, 2]]) < -0.2:
                continue  # behind the camera
            for pitch in range(4):
                if ref.frames.target_mask(s.kitchen, int(c), yaw, pitch, s.slot, s.colour, s.target).any():
                    views.setdefault(int(c), (yaw, pitch))
                    break
    assert views, "success impossible for this placement"
    start = tuple(kit.cells[s.cell])
    dist, parent = _bfs(kit.navigable, start)
    goal = min(views, key=lambda c: dist[tuple(kit.cells[c])])
    path = []
    node = tuple(kit.cells[goal])
    while node != start:
        node, y = parent[node]
        path.append(y)
    path.reverse()
    acts, yaw = [], s.yaw

    def turn(to):
        nonlocal yaw
        diff = (to - yaw) % 4
        acts.extend({0: [], 1: [ROTATE_RIGHT], 2: [ROTATE_RIGHT] * 2, 3: [ROTATE_LEFT]}[diff])
        yaw = to

    for y in path:
        turn(y)
        acts.append(MOVE_AHEAD)
    vy, vp = views[goal]
    turn(vy)
    acts.extend([LOOK_UP] * (s.pitch - vp) if vp < s.pitch else [LOOK_DOWN] * (vp - s.pitch))
    acts.append(STOP)
    return acts, len(path) * 0.25


def test_spl_oracle_gets_one(seg, env_params, reset_big, refs, env_scenes, offsets):
    """The BFS oracle succeeds with SPL = 1 (its path equals l_i) in every episode it plays; the
    same walk that turns around before its Stop fails with SPL = 0.

    The episodes are the reset batch's first 24 (random kitchens and placements) with the Bowl as
    target: its centre (3.4 cm above the surface) is where the scene's ``P_s``/``l_i`` put the slot
    point (4 cm); for the other categories l_i is not their shortest path — see
    ``test_success_possible_and_shortest_path_per_category`` (xfail)."""
    ref = refs()
    K = 24
    state = jax.tree.map(np.array, reset_big)
    state.target[:K] = BOWL
    plans = []
    for i in range(K):
        s = ref.from_jax(state, i, offsets)
        acts, length = _oracle_actions(ref, s)
        plans.append((acts, length, float(env_scenes[s.kitchen].shortest[s.slot[s.target], s.target])))
    # envs K..2K-1 replay the oracle of env i−K but turn around (the target leaves the 90° view)
    # before the Stop: a failure
    short = [plans[i][0][:-1] + [ROTATE_RIGHT, ROTATE_RIGHT, STOP] for i in range(K)]
    for i in range(K):  # env K + i starts like env i
        for leaf in jax.tree.leaves(state):
            leaf[K + i] = leaf[i]
    pattern = [p[0] for p in plans] + short
    L = max(len(p) for p in pattern)
    acts = np.full((L, B_BIG), -1, np.int64)
    for i, p in enumerate(pattern):
        acts[: len(p), i] = p
    acts[:, 2 * K :] = ROTATE_RIGHT
    out = run_steps(seg, env_params, state, acts)
    for i, (p, length, l_i) in enumerate(plans):
        n = len(p) - 1
        ep, info, d = out[n][4]["episode"], out[n][4], out[n][3]
        assert d[i] and info["success"][i], (i, p)
        assert ep["distance"][i] == pytest.approx(length) and ep["shortest_path"][i] == pytest.approx(l_i)
        assert length == pytest.approx(l_i), (i, length, l_i)
        assert ep["spl"][i] == pytest.approx(1.0)
        assert not any(o[3][i] for o in out[:n])  # nothing ended it earlier
        m, j = len(short[i]) - 1, K + i
        assert out[m][3][j] and not out[m][4]["success"][j] and out[m][4]["episode"]["spl"][j] == 0.0
        assert out[m][4]["episode"]["distance"][j] == pytest.approx(length)


def test_success_possible_and_shortest_path_per_category(env_scenes):
    """docs/design.md §1/§5 per target category: every slot of P_s has a cell that sees it within 1.0 m
    of the *object's centre*, and l_i is the BFS distance to the nearest such cell (cheap proxy:
    ``in(view, p)`` for the visibility)."""
    problems = []
    for sc in env_scenes:
        kit = sc.kitchen
        dist, _ = _bfs(kit.navigable, tuple(kit.cells[kit.start_cell]))
        cd = dist[kit.cells[:, 0], kit.cells[:, 1]]
        seen = sc.visible.reshape(len(sc.cams), 16, -1).any(axis=1)
        for c, name in enumerate(objects.CATEGORIES):
            centre = sc.slots + np.array([0.0, objects.SIZES[c][1] / 2, 0.0], np.float32)
            ok = seen & (np.linalg.norm(sc.cams[:, None, :] - centre[None], axis=-1) <= 1.0)
            l_c = np.where(ok, cd[:, None], np.inf).min(axis=0) * 0.25
            for s in np.nonzero(~np.isclose(l_c, sc.shortest[:, c]))[0]:
                problems.append(f"{sc.name} {name} slot {s}: l_i {sc.shortest[s, c]} m, shortest to success {l_c[s]} m")
    assert problems == []


def test_spl_bounds_in_random_rollout(rollout):
    r = rollout
    d = r["done"]
    spl, succ = r["spl"][d], r["ep_success"][d]
    l, p = r["ep_shortest"][d], r["ep_distance"][d]
    assert (spl >= 0).all() and (spl <= 1 + 1e-6).all()
    assert (spl[~succ] == 0).all()
    want = np.where(np.maximum(p, l) > 0, l / np.maximum(np.maximum(p, l), 1e-9), 1.0)
    assert np.allclose(spl[succ], want[succ]) and succ.sum() > 0
    assert np.allclose(r["reward"][d & r["success"]], 9.99) and np.allclose(r["reward"][~r["success"]], -0.01)
    assert (r["terminated"] | r["truncated"] == d).all() and not (r["terminated"] & r["truncated"]).any()
