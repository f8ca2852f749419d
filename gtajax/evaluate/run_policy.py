"""A trained run's policy: its config and parameters read back from the run folder
(``config.yaml`` + ``checkpoint.npz``), and the policy acting one env at a time (the replay tool's
``load_run_policy``)."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import yaml

from gtajax import checkpoint as ckpt_lib
from gtajax.cli import UserError
from gtajax.env import language
from gtajax.evaluate.checks import check_run_folder
from gtajax.learn import agent
from gtajax.learn import trainer as T
from gtajax.learn.config import ConfigError, config_from_dict
from gtajax.learn.policy import init_policy, initial_hidden
from gtajax.learn.pytree import unflatten_tree
from gtajax.run.folder import CONFIG


def load_run(run_dir: str):
    """-> (TrainConfig, policy params (host arrays), PolicyConfig, EnvConfig of training)."""
    check_run_folder(run_dir)
    cfg_path = os.path.join(run_dir, CONFIG)
    try:
        with open(cfg_path) as f:
            saved = yaml.safe_load(f)
        cfg = config_from_dict(saved)  # strings literal: a path with ${ in it is a path
    except UserError as e:  # a run this gtajax cannot read (its removed CNN encoder)
        raise UserError(f"{cfg_path}: {e}") from None
    except Exception as e:  # noqa: BLE001 - any unreadable config is the user's folder's problem
        raise UserError(f"unreadable run config {cfg_path}: {type(e).__name__}") from None
    arrays, meta = ckpt_lib.load_checkpoint(run_dir)
    ecfg = T.env_config(cfg)
    pcfg = T.policy_config(cfg, ecfg)
    template = jax.eval_shape(lambda k: init_policy(k, pcfg), jax.random.PRNGKey(0))
    prefix = "train/params/"
    try:
        params = unflatten_tree(template, {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)})
    except ConfigError as e:
        raise UserError(f"the policy in {run_dir!r} does not fit its config: {e}") from None
    return cfg, params, pcfg, ecfg, meta


class LoadedPolicy:
    """A run's policy for one-env-at-a-time use (the replay tool): ``initial_carry`` / ``act``."""

    def __init__(self, run_dir: str, greedy: bool = False):
        self.cfg, self.params, self.pcfg, self.ecfg, _ = load_run(str(run_dir))
        self.env_overrides = {"feedback": self.ecfg.feedback, "resolution": self.ecfg.resolution,
                              "max_steps": self.ecfg.max_steps}
        pcfg, feedback = self.pcfg, self.ecfg.feedback
        self._hidden0 = lambda: initial_hidden(pcfg, 1)

        @jax.jit
        def act(params, key, obs, hidden, reset, embeddings):
            noise = None if greedy else jax.random.gumbel(key, (1, pcfg.num_actions), jnp.float32)
            a, _, _, hidden, _ = agent.act(params, pcfg, agent.compact_obs(obs, feedback), embeddings, hidden,
                                           reset, noise)
            return a, hidden

        self._act = act
        self._embeddings = jnp.asarray(language.load_language_table().embeddings)

    def initial_carry(self):
        return self._hidden0(), jnp.ones((1,), jnp.float32)

    def act(self, key, obs_batch, carry):
        hidden, reset = carry
        a, hidden = self._act(self.params, key, obs_batch, hidden, reset, self._embeddings)
        return a, (hidden, jnp.zeros((1,), jnp.float32))


def load_run_policy(run_dir) -> LoadedPolicy:
    return LoadedPolicy(str(run_dir))
