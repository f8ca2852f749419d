"""The env and the policy of the replay command's (episode mode) arguments."""

from __future__ import annotations

from gtajax.env.core import EnvConfig, ObjectNavEnv
from gtajax.replay.checks import check_episode_args
from gtajax.replay.policies import RandomPolicy, ScriptedPolicy, load_policy
from gtajax.world import objects


def build(a: dict):
    """(env, policy) of the command's arguments ``a`` (every key; checked first by
    ``checks.check_episode_args``); raises UserError / ValueError.  A run's policy brings the
    env fields it was trained with (``env_overrides``), which take precedence."""
    a = check_episode_args(a)
    run_policy = load_policy(a["run"], a.get("stop_sharpness", 0.0)) if a["run"] else None
    fields = dict(split=a["split"], feedback=a["feedback"], teacher=a["teacher"], resolution=a["resolution"],
                  max_steps=a["max_steps"])
    if run_policy is not None:
        fields.update({k: v for k, v in run_policy.env_overrides.items() if k in fields})
    category = objects.CATEGORIES[objects.category_id(a["object"])]
    env = ObjectNavEnv(EnvConfig(**fields, kitchens=(a["kitchen"],), categories=(category,), info_classes=True))
    if run_policy is not None:
        return env, run_policy
    if a["policy"] == "scripted":
        return env, ScriptedPolicy(env.scenes[0], env.num_actions)
    return env, RandomPolicy(env.num_actions, include_stop=(a["policy"] == "random"))
