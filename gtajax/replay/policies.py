"""The replay's policies, host side (one environment, Python ints), behind one protocol:
``begin(state)`` at an episode's start, ``act(PolicyInput) -> action``.

``random`` draws every action uniformly (episodes end at the first random Stop, after about 7
steps); ``wander`` draws uniformly among all actions but Stop, so an episode runs to
``max_steps`` (the worst case of the file size); ``scripted`` is an oracle that knows the
target's slot: it walks a shortest action sequence (breadth-first over the poses cell × yaw ×
pitch, so turns and looks count) to a pose within 1.0 m of the target's centre from which the
target's slot is in view (``scene.visible``), Asks once where the method has Ask, then Stops;
if the rendered frame does not show the target at that pose it drops the pose and replans.
``load_policy`` gives a trained run's policy.
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import numpy as np

from gtajax.cli import UserError
from gtajax.env.core import ASK, LOOK_DOWN, LOOK_UP, MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, STOP
from gtajax.evaluate.run_policy import load_run_policy
from gtajax.render.visibility import SUCCESS_DISTANCE
from gtajax.replay.checks import check_run_folder
from gtajax.replay.geometry import near, placed_objects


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
        self.scene = scene
        self.has_ask = num_actions > ASK
        self.moves = np.asarray(scene.kitchen.moves)
        self.plan: list[int] = []
        self.bad: set[tuple[int, int, int]] = set()
        self.goals: set[tuple[int, int, int]] = set()
        self.asked = False

    def begin(self, state):
        target = int(state.target)
        slot = int(state.placement.slot[target])
        centre = placed_objects(self.scene, state.placement)[2][target]
        close = near(self.scene.cams, centre, SUCCESS_DISTANCE)  # the env's success distance test
        vis = self.scene.visible[:, slot].reshape(len(self.scene.cams), 4, 4)
        self.goals = {(int(c), int(y), int(p)) for c, y, p in zip(*np.nonzero(vis & close[:, None, None]))}
        self.bad = set()
        self.plan = []
        self.asked = False

    def _bfs(self, start):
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
    """Adapter from a run's loaded policy to the replay's ``begin``/``act`` protocol.

    ``loaded`` is what ``gtajax.evaluate.run_policy.load_run_policy(run_dir)`` returns: an object with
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


def load_policy(run_dir, stop_sharpness: float = 0.0) -> RunPolicy:
    """The policy of a run folder's checkpoint, through ``gtajax.evaluate.run_policy.load_run_policy``: the
    one place that wires the replay to a run.  Raises ``UserError`` (one line) when the folder is
    missing, has no file named like a checkpoint (``checks.check_run_folder``), or the loader
    refuses its checkpoint; ``stop_sharpness`` as ``gtajax.evaluate``'s key (UserError where the run
    has no gated Stop)."""
    run_dir = check_run_folder(run_dir)
    try:
        loaded = load_run_policy(run_dir)
    except Exception as e:  # noqa: BLE001 - a corrupt or foreign checkpoint can fail in any way
        raise UserError(f"run folder {run_dir} has no checkpoint this gtajax can load "
                        f"({type(e).__name__}: {e})") from None
    return RunPolicy(loaded.sharpen_stop(stop_sharpness))  # outside the try: its error is the key's
