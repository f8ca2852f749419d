"""In-process A/B of the PPO update's input layouts: variants compiled side by side, timed alternately.

On a shared machine, separate processes minutes apart drift by more than the effect being measured.
Here, every variant is built and compiled in one process, then the variants' updates take turns
(order reversed every round), so the drift is the same for each variant.

Variants (``variants=old,enc,table,new``):

- ``new``   : the default. The update's encoder is channel-major on patch planes
              (``policy.encode_pixels_kmajor``), and the target name is a 7-row table
              (``target_index`` + ``target_rows``).
- ``enc``   : the channel-major encoder, with a 384-float ``target_embedding`` row per step.
- ``table`` : the target table, with the row-major encoder (``policy.encode_pixels`` on the
              planes moved back to patch order).
- ``old``   : neither: the update as it was before 2026-12-18.

The variants differ only in float rounding. Writes ``benchmarks/results/ab_learn.json``
(``out=``) and prints the per-update medians.

    python -m benchmarks.ab_learn                          # old,enc,new; 10 rounds; semi25, the CNN path
    python -m benchmarks.ab_learn variants=old,new rounds=4 quick=true    # smoke size
"""
from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path

from gtajax.atomic import write_text

DEFAULTS = {"variants": "old,enc,new", "rounds": 10, "quick": False, "out": "benchmarks/results/ab_learn.json"}
SPEC = {"old": (True, True), "enc": (False, True), "table": (True, False), "new": (False, False)}
CNN_PATH = ["perception=false", "stop_gate=false", "stop_aux_coef=0"]
QUICK_CFG = ["num_envs=8", "num_steps=4", "num_minibatches=2", "resolution=16", "kitchens=[kitchen_06]",
             "total_steps=64"]


@contextlib.contextmanager
def variant(name: str):
    """Swap the update's encoder and/or target input for the older ones while tracing."""
    import jax.numpy as jnp

    from gtajax.env import language
    from gtajax.learn import policy as pol
    from gtajax.learn import trainer as T

    rowmajor, embedding = SPEC[name]
    saved = pol.encode_pixels_kmajor, T.policy_obs

    def enc_rowmajor(enc, cfg, xk, mask_gate=None):  # planes [k*k, N, h, w] -> patch order [N, h, w, k*k]
        return pol.encode_pixels(enc, cfg, jnp.moveaxis(xk, 0, -1), mask_gate)

    def obs_embedding(cobs, embeddings, pcfg, packed_pixels=True):  # a 384-float row per step
        o = saved[1](cobs, embeddings, pcfg, packed_pixels)
        o.pop("target_rows")
        o["target_embedding"] = embeddings[language.target_sentence_index(o.pop("target_index"))]
        return o

    if rowmajor:
        pol.encode_pixels_kmajor = enc_rowmajor
    if embedding:
        T.policy_obs = obs_embedding
    try:
        yield
    finally:
        pol.encode_pixels_kmajor, T.policy_obs = saved


def run(opts: dict, first_params: dict | None = None) -> dict:
    """The A/B; ``first_params``, when given, receives each variant's parameters after its first
    update from the same initial state (for tests: the variants are the same model)."""
    import jax
    import numpy as np

    from gtajax.cli import UserError
    from gtajax.learn import trainer as T
    from gtajax.train import parse_config

    names = [v for v in str(opts["variants"]).split(",") if v]
    bad = [v for v in names if v not in SPEC]
    if bad or not names:
        raise UserError(f"variants={opts['variants']!r}: allowed are {', '.join(SPEC)} (comma-separated)")
    # the layouts are the trainable CNN's: its path, whatever the defaults (perception=true since issue 22)
    argv = ["curriculum=semi25", "out=/dev/null", *CNN_PATH] + (QUICK_CFG if opts["quick"] else [])
    cfg = parse_config(argv)
    built = {}
    for n in names:
        with variant(n):
            t0 = time.perf_counter()
            tr = T.make_train(cfg)
            st = tr.init(jax.random.PRNGKey(0))
            upd = tr.update.lower(st, tr.env_params).compile()
            st, _ = upd(st, tr.env_params)  # warm-up
            jax.block_until_ready(st)
            if first_params is not None:
                first_params[n] = jax.tree.map(np.asarray, st.params)
            built[n] = {"trainer": tr, "update": upd, "state": st, "times": [],
                        "build_compile_s": time.perf_counter() - t0}
        print(f"{n}: built and compiled in {built[n]['build_compile_s']:.1f} s", flush=True)
    for r in range(int(opts["rounds"])):
        for n in (names if r % 2 == 0 else names[::-1]):
            b = built[n]
            t0 = time.perf_counter()
            b["state"], m = b["update"](b["state"], b["trainer"].env_params)
            jax.block_until_ready(m)
            b["times"].append(time.perf_counter() - t0)
    steps = built[names[0]]["trainer"].steps_per_update
    rows = []
    for n in names:
        ts = np.asarray(built[n]["times"])
        rows.append({"variant": n, "update_s_median": float(np.median(ts)), "update_s_min": float(ts.min()),
                     "steps_per_s": steps / float(np.median(ts)), "times": ts.tolist(),
                     "build_compile_s": built[n]["build_compile_s"]})
    return {"benchmark": "ab_learn", "quick": bool(opts["quick"]), "config": argv, "devices": len(jax.devices()),
            "steps_per_update": steps, "rounds": int(opts["rounds"]), "rows": rows,
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "jax": jax.__version__}


def main(argv=None) -> int:
    from gtajax.cli import run_cli

    def body(opts):
        res = run(opts)
        out = Path(opts["out"])
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text(str(out), json.dumps(res, indent=1))
        base = res["rows"][0]["update_s_median"]
        print(f"{'variant':8s} {'update s (median)':>18s} {'min':>7s} {'steps/s':>9s} {'vs ' + res['rows'][0]['variant']:>8s}")
        for r in res["rows"]:
            print(f"{r['variant']:8s} {r['update_s_median']:18.3f} {r['update_s_min']:7.3f} {r['steps_per_s']:9,.0f} "
                  f"{base / r['update_s_median']:8.2f}x")
        print(f"wrote {out}")
        return 0

    return run_cli(__doc__, DEFAULTS, argv, body)


if __name__ == "__main__":
    from gtajax.cli import reexec_with_hugepages

    reexec_with_hugepages(0)  # as `python -m gtajax.train` runs: huge pages, one XLA host device per core
    sys.exit(main())
