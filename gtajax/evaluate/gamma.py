"""γ from a Baseline run, the paper's rule (§IV-A): 10 % of its average decrease in uncertainty
over all actions, both seen, teacher absent — read from the Baseline's ``eval.json`` where that
evaluated the same episodes, else evaluated now."""

from __future__ import annotations

import json
import os

from gtajax.cli import UserError
from gtajax.evaluate.episodes import evaluate_split
from gtajax.evaluate.report import made_by_pool
from gtajax.evaluate.run_policy import load_run


def baseline_gamma(run_dir: str, episodes: int, seed: int, chunk: int, progress=None,
                   pool: int = 256) -> tuple[float, float, str]:
    """γ = 10 % of the Baseline's average decrease in uncertainty over all actions (§IV-A), and
    where it came from: the Baseline's own ``eval.json`` when that evaluated the same episodes
    (both seen, teacher absent, same count and seed, sampled actions), else an evaluation now."""
    cfg, params, pcfg, ecfg, _ = load_run(run_dir)
    if ecfg.feedback != "none":
        raise UserError(f"baseline={run_dir!r} is a {cfg.curriculum!r} run, not a baseline")
    row = _baseline_row(os.path.join(run_dir, "eval.json"), episodes, seed)
    if row is not None:
        avg = row["metrics"]["all_dlambda"]
        return 0.1 * avg, avg, "its eval.json"
    r = evaluate_split(cfg, params, pcfg, ecfg, "both_seen", False, episodes, 2.0, seed=seed, chunk=chunk,
                       progress=progress, pool=pool)
    avg = r["metrics"]["all_dlambda"]
    return 0.1 * avg, avg, "evaluated now"


def _baseline_row(path: str, episodes: int, seed: int) -> dict | None:
    """The both-seen, teacher-absent result of a Baseline's report at ``path`` if it was made
    with these episodes and seed by the trained, sampling policy as trained (its own Stop
    sharpness: ``stop_sharpness`` 0, or absent in reports older than that key) and this
    evaluator (``pool``)."""
    try:
        with open(path) as f:
            rep = json.load(f)
    except (OSError, ValueError):
        return None
    e = rep.get("eval", {})
    if (e.get("episodes"), e.get("seed"), e.get("greedy"), e.get("random"), e.get("stop_sharpness", 0.0)) != \
            (episodes, seed, False, False, 0.0):
        return None
    if not made_by_pool(rep):
        return None
    rows = [r for r in rep.get("results", []) if r.get("split") == "both_seen" and not r.get("teacher_present")
            and r.get("metrics", {}).get("all_dlambda") is not None]
    return rows[0] if rows else None
