"""The evaluation command's work: a run's policy on the chosen splits, with the teacher present
and/or absent, into ``eval.json`` (every number, the config, the seed, the commit, γ) and the
printed tables."""

from __future__ import annotations

import os
import time

import numpy as np

from gtajax import compile_cache
from gtajax.atomic import write_json
from gtajax.cli import UserError, git_commit
from gtajax.evaluate.checks import TEACHERS, check_args
from gtajax.evaluate.episodes import evaluate_split
from gtajax.evaluate.gamma import baseline_gamma
from gtajax.evaluate.report import format_tables, split_progress
from gtajax.evaluate.run_policy import load_run, with_stop_sharpness
from gtajax.run import provenance


def _settings(a: dict, ecfg) -> tuple[tuple[bool, ...], str | None]:
    """The teacher settings (present: True) and the feedback override (``noisy`` or None) of the
    arguments for a run trained with ``ecfg``; UserError where the run cannot take them."""
    if ecfg.feedback == "none":
        if a["teacher"] == "present":
            raise UserError(f"run {a['run']!r} is a Baseline (no Ask action): it cannot be evaluated with a teacher")
        teachers = (False,)
    else:
        teachers = TEACHERS[a["teacher"]]
    feedback = None
    if a["noise"]:
        if ecfg.feedback != "segmentation":
            raise UserError(f"noise=true needs a segmentation-trained agent; {a['run']!r} was trained with "
                            f"feedback {ecfg.feedback!r}")
        feedback = "noisy"
    return teachers, feedback


def run(a: dict, xla_cache: bool = False) -> dict:
    """Evaluate the run of the arguments ``a`` (every key of ``EvalArgs``), write the report and
    print the tables; returns the report.  ``xla_cache``: JAX's persistent compilation cache on
    first (:mod:`gtajax.compile_cache`; the command line's setting)."""
    out, splits = check_args(a)
    if xla_cache:
        compile_cache.enable()
    cfg, params, pcfg, ecfg, meta = load_run(a["run"])
    pcfg = with_stop_sharpness(pcfg, a["stop_sharpness"], a["run"])
    if a["random"]:
        # zero policy head: equal logits, so sampling is uniform over the run's actions
        params = dict(params, pi={k: np.zeros_like(v) for k, v in params["pi"].items()})
    teachers, feedback = _settings(a, ecfg)
    bar = split_progress(a["quiet"])
    gamma, gamma_source = float(a["gamma"]), "fixed (gamma=)"
    baseline_avg = None
    if a["baseline"]:
        gamma, baseline_avg, how = baseline_gamma(a["baseline"], a["episodes"], a["seed"], a["chunk"], bar("baseline γ"),
                                                  a["envs"])
        gamma_source = (f"10% of the Baseline's average Δλ over all actions ({a['baseline']}, both_seen, teacher "
                        f"absent; {how})")
    results = []
    t0 = time.time()
    for split in splits:
        for tp in teachers:
            label = f"{split} teacher {'present' if tp else 'absent'}"
            results.append(evaluate_split(cfg, params, pcfg, ecfg, split, tp, a["episodes"], gamma, feedback,
                                          a["greedy"], a["seed"], a["chunk"], bar(label), a["envs"]))
    report = {"run": os.path.abspath(a["run"]), "curriculum": cfg.curriculum, "train_seed": cfg.seed,
              "policy": "uniform random" if a["random"] else "trained",
              "trained_steps": meta.get("env_steps"),
              # the command and commit of each stretch of the training (gtajax.run.provenance)
              "training": provenance.carried(meta),
              # the settings as given, but with the γ actually used (a baseline's, when one was given)
              "eval": {**a, "splits": ",".join(a["splits"]), "gamma": gamma},
              "feedback": feedback or ecfg.feedback, "gamma": gamma, "gamma_source": gamma_source,
              "baseline_all_dlambda": baseline_avg, "commit": git_commit(), "seconds": time.time() - t0,
              "results": results}
    try:
        write_json(out, report)
    except OSError as e:
        raise UserError(f"cannot write {out!r}: {e.strerror}") from None
    who = "uniform random policy over the actions of" if a["random"] else ""
    print(f"# {who} {cfg.curriculum} ({a['run']}), γ = {gamma:.3g} [{gamma_source}]".replace("#  ", "# "))
    print(format_tables(results))
    print(f"wrote {out}")
    return report
