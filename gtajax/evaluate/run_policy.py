"""A trained run's policy: its config and parameters read back from the run folder
(``config.yaml`` + ``checkpoint.npz``), and the policy acting one env at a time (the replay tool's
``load_run_policy``)."""

from __future__ import annotations

import dataclasses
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


def with_stop_sharpness(pcfg, stop_sharpness: float, run_dir):
    """``pcfg`` with the gated Stop's sharpness k replaced (0: the run's own, as trained) — the
    evaluation-time choice of docs/design.md §5; UserError when the run has no gated Stop."""
    if not stop_sharpness:
        return pcfg
    if not pcfg.stop_gate:
        raise UserError(f"stop_sharpness={stop_sharpness:g}: run {str(run_dir)!r} has no gated Stop "
                        "(trained with stop_gate=false)")
    return dataclasses.replace(pcfg, stop_sharpness=float(stop_sharpness))


class LoadedPolicy:
    """A run's policy for one-env-at-a-time use (the replay tool): ``initial_carry`` / ``act``."""

    def __init__(self, run_dir: str, greedy: bool = False):
        self.run_dir, self.greedy = str(run_dir), greedy
        self.cfg, self.params, self.pcfg, self.ecfg, _ = load_run(self.run_dir)
        self.env_overrides = {"feedback": self.ecfg.feedback, "resolution": self.ecfg.resolution,
                              "max_steps": self.ecfg.max_steps}
        self._act = None  # compiled on the first act, for the policy config then in force
        self._embeddings = jnp.asarray(language.load_language_table().embeddings)

    def sharpen_stop(self, stop_sharpness: float) -> "LoadedPolicy":
        """Act with the gated Stop at sharpness k (:func:`with_stop_sharpness`; 0: as trained)."""
        self.pcfg = with_stop_sharpness(self.pcfg, stop_sharpness, self.run_dir)
        self._act = None
        return self

    def _compile(self):
        pcfg, feedback, greedy = self.pcfg, self.ecfg.feedback, self.greedy

        @jax.jit
        def act(params, key, obs, hidden, reset, embeddings):
            noise = None if greedy else jax.random.gumbel(key, (1, pcfg.num_actions), jnp.float32)
            a, _, _, hidden, _ = agent.act(params, pcfg, agent.compact_obs(obs, feedback), embeddings, hidden,
                                           reset, noise)
            return a, hidden

        return act

    def initial_carry(self):
        return initial_hidden(self.pcfg, 1), jnp.ones((1,), jnp.float32)

    def act(self, key, obs_batch, carry):
        if self._act is None:
            self._act = self._compile()
        hidden, reset = carry
        a, hidden = self._act(self.params, key, obs_batch, hidden, reset, self._embeddings)
        return a, (hidden, jnp.zeros((1,), jnp.float32))


def load_run_policy(run_dir) -> LoadedPolicy:
    return LoadedPolicy(str(run_dir))
