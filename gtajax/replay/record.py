"""``record_replay``: episodes of a policy in a one-kitchen env recorded into one ``.rrd`` file
(the entities of ``gtajax.replay.log``), and the stated bound of its size.

Size: RGB is JPEG (quality 85), depth float16, static things logged once, the kitchen's
surface voxels merged into about 1,300 boxes.  Measured on kitchen_01 with the ``wander``
policy: a 500-step episode is 0.62 MB at 32 px and 1.06 MB at 64 px; the stated bound
``size_bound(steps, resolution)`` gives 1.26 MB and 2.80 MB (the tests hold it at 32 px).
Chunks are cut by size only (``gtajax.replay.recording``), so the size does not depend on the load.
"""

from __future__ import annotations

import numpy as np

from gtajax import progress
from gtajax.replay.episode import episode_key, run_episode
from gtajax.replay.log import log_episode_end, log_episode_static, log_kitchen, log_step, log_summary
from gtajax.replay.recording import recording
from gtajax.world.objects import CATEGORIES


def size_bound(steps: int, resolution: int) -> int:
    """Stated upper bound (bytes) of the ``.rrd`` of ONE episode of ``steps`` steps at
    ``resolution`` px: ``250 KB`` (kitchen, objects, statics) plus per step ``1 KB`` and
    ``1 B`` per pixel (JPEG RGB, float16 depth, classes and feedback mask, LZ4-compressed by
    rerun).  500 steps: 1.26 MB at 32 px, 2.80 MB at 64 px; measured on kitchen_01 with the
    ``wander`` policy: 0.62 MB and 1.06 MB (``docs/replay.md``)."""
    return int(250_000 + steps * (1_000 + resolution * resolution))


def episode_summary(ep: dict, target: str, teacher: bool) -> dict:
    """One episode's summary row, from the env's episode metrics (``info["episode"]``)."""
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


def _record_episode(rec, env, params, policy, key, rng, prefix: str) -> dict:
    """Log one episode under ``prefix``; return its summary row."""
    scene = env.scenes[0]
    trajectory: list = []
    state0 = row = None
    for r in run_episode(env, params, policy, key, rng):
        if r.t == 0:
            state0 = r.state
            log_episode_static(rec, prefix, scene, env, state0)
        log_step(rec, prefix, r, scene, trajectory)
        if r.episode is not None:
            row = episode_summary(r.episode, CATEGORIES[int(state0.target)], bool(state0.teacher))
            log_episode_end(rec, prefix, row, scene.name)
    assert row is not None  # run_episode ends with the record that ends the episode
    return row


def record_replay(env, policy, out: str, episodes: int = 3, seed: int = 0, title: str = "gtajax replay") -> list[dict]:
    """Record ``episodes`` episodes of ``policy`` in ``env`` (one kitchen) into ``out``; return
    the per-episode summaries.  The file appears whole at the end (:func:`gtajax.atomic.atomic_path`)."""
    params = env.default_params()
    if len(env.scenes) != 1:
        raise ValueError("record_replay needs an env with exactly one kitchen (EnvConfig(kitchens=(name,)))")
    scene = env.scenes[0]
    rng = np.random.default_rng(seed)
    rows: list[dict] = []
    with recording(out, "gtajax") as rec:
        log_kitchen(rec, scene)
        with progress.task("episodes", total=episodes, unit="episode") as bar:
            for e in range(episodes):
                rows.append(_record_episode(rec, env, params, policy, episode_key(seed, e), rng, f"episode_{e}"))
                bar.advance(note=f"(success {rows[-1]['success']})")
            cfg = env.config
            head = f"{title}: {scene.name}, feedback={cfg.feedback}, η={cfg.teacher}, {cfg.resolution} px, seed {seed}"
            log_summary(rec, rows, head)
    return rows
