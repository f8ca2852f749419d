"""``python -m benchmarks.run [quick=true]`` — every benchmark in one go, and the summary.

Runs each benchmark of this folder as its own process (so each gets a fresh allocator and the
huge-page re-exec), writing its JSON under ``out`` (default ``benchmarks/results``), then
``summary.json`` with the headline figures and the settings they were measured at, and prints a
table.  ``quick=true`` runs each benchmark's smoke size (minutes; numbers not meaningful).

Benchmarks: machine (matmul and element-wise GFLOP/s, memory GB/s), peers (navix, xminigrid), env (gtajax's step,
gymnasium vector env, NumPy reference), render (cached/direct frames/s), train (PPO end to end),
startup (``python -m gtajax.train`` cold and warm to its first update, ``gymnasium.make``).

A benchmark that measured nothing (its JSON missing; peers: every peer skipped, not installed)
is named on stderr; when none of the benchmarks asked for measured anything the run fails with
one line naming what is missing (exit 2), after the summary is written.

Each benchmark runs its standard size (the whole suite took 15 min here on 2026-12-17): train at the default
configuration only (``python -m benchmarks.bench_train`` alone sweeps 512–2048 envs), render
without its env-variant processes (``python -m benchmarks.bench_render`` alone runs them).

train runs twice, at 1 and at 2 (fake CPU) devices (``train_1dev.json``, ``train.json``); the
summary's ``scaling`` entry holds steps/s at each device count for the same configuration and
their ratio, the fractions of this machine's matmul / memory ceilings the training reaches (from
``train.json``), and ``env_bytes_fraction``: the env's observation bytes per step × env steps/s
÷ the memory bandwidth (``machine.json``) — the share of the bandwidth spent writing observations.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import RESULTS, machine, table, write_json
from gtajax.cli import UserError, run_cli
from gtajax.learn.trainer import TrainConfig

DEFAULTS = {"quick": False, "out": str(RESULTS), "only": ""}
ORDER = ("machine", "peers", "env", "render", "train", "startup")
# the train benchmark's device counts and JSON names (the last one is train.json, the headline)
TRAIN_RUNS = ((1, "train_1dev"), (2, "train"))


def _commands(name: str, quick: bool, out: Path) -> list[tuple[str, list[str]]]:
    """``[(label, argv)]``: the processes benchmark ``name`` runs (train: one per device count)."""
    py = [sys.executable, "-m", f"benchmarks.bench_{name}"]
    q = ["quick=true"] if quick else []
    if name == "startup":
        return [(name, py + q + [f"out={out / f'{name}.json'}"])]
    if name in ("machine", "peers"):
        return [(name, py + q + [f"out={out}"])]
    if name == "train":  # the default configuration (bench_train's own default sweeps 512–2048 envs)
        envs = [] if quick else [f"envs={TrainConfig().num_envs}"]
        return [(label, py + q + envs + [f"devices={n}", f"out={out / f'{label}.json'}"])
                for n, label in TRAIN_RUNS]
    if name == "render" and not quick:  # env throughput is bench_env's; its process variants are opt-in
        return [(name, py + ["no_env_sweep=true", f"out={out / f'{name}.json'}"])]
    return [(name, py + q + [f"out={out / f'{name}.json'}"])]


def _config_key(r: dict) -> tuple:
    return tuple(r.get(k) for k in ("curriculum", "resolution", "num_envs", "num_steps", "num_minibatches",
                                    "update_epochs", "kitchens"))


def _obs_bytes(env: dict):
    """The env's stored observation bytes per step (bench_env records it; else the packed pixels)."""
    if env.get("obs_bytes_per_step"):
        return float(env["obs_bytes_per_step"])
    return float(env["resolution"]) ** 2 * 4 if env.get("resolution") else None


def scaling(env, train, train_1dev, mach) -> dict:
    """The ``scaling`` entry of the summary (see the module docstring); absent figures are None."""
    sc: dict = {}
    if train and train.get("results"):
        best = max(train["results"], key=lambda x: x.get("sps", 0))
        ones = {_config_key(r): r for r in (train_1dev or {}).get("results", []) if r.get("sps")}
        common = [r for r in train["results"] if _config_key(r) in ones and r.get("sps")]
        r = best if _config_key(best) in ones else (max(common, key=lambda x: x["sps"]) if common else best)
        one = ones.get(_config_key(r))
        sc["train_config"] = {k: r.get(k) for k in ("curriculum", "resolution", "num_envs", "num_steps",
                                                     "num_minibatches", "update_epochs")}
        sc["train_steps_per_s"] = {**({str(one.get("devices")): one["sps"]} if one else {}),
                                   str(r.get("devices")): r.get("sps")}
        sc["train_devices"] = [one["devices"] if one else None, r.get("devices")]
        sc["train_speedup"] = r["sps"] / one["sps"] if one and r.get("sps") else None
        c = r.get("ceiling") or {}
        for k in ("train_flop_fraction", "train_bytes_fraction", "train_gflops_achieved", "train_gb_per_s_achieved",
                  "matmul_gflops", "memory_gb_per_s"):
            sc[k] = c.get(k)
        if one and one.get("ceiling"):
            sc["train_flop_fraction_1dev"] = one["ceiling"].get("train_flop_fraction")
            sc["train_bytes_fraction_1dev"] = one["ceiling"].get("train_bytes_fraction")
        sc["flops_per_step"] = r.get("flops_per_step")
        sc["bytes_per_step"] = r.get("bytes_per_step")
    if env and env.get("limits"):
        sc["env_limits"] = env["limits"]
    if env:
        sps = env.get("speedup_vs_reference", {}).get("best_jax_steps_per_s")
        ob = _obs_bytes(env)
        bw = (mach or {}).get("memory_gb_per_s")
        sc["env_obs_bytes_per_step"] = ob
        sc["env_bytes_fraction"] = ob * sps / (bw * 1e9) if ob and sps and bw else None
    return sc


def _load(out: Path, name: str):
    p = out / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def summarize(out: Path) -> dict:
    env, peers, train, train_1dev, mach, startup = (_load(out, n) for n in ("env", "peers", "train", "train_1dev",
                                                                          "machine", "startup"))
    s: dict = {}
    if env:
        sp = env.get("speedup_vs_reference", {})
        s["env_steps_per_s"] = sp.get("best_jax_steps_per_s")
        s["env_batch"] = sp.get("best_jax_batch")
        s["speedup_vs_numpy"] = sp.get("ratio")
        s["env_settings"] = {k: env.get(k) for k in ("resolution", "feedback", "uncertainty_map", "auto_reset",
                                                     "num_kitchens")}
        best_row = next((r for r in env.get("jax", []) if r.get("batch") == sp.get("best_jax_batch")), {})
        s["env_settings"]["devices"] = best_row.get("devices", 1)
    if peers:
        rows = [r for r in peers["rows"] if r.get("steps_per_s") and not r["peer"].startswith("gtajax")]
        best = {}
        for r in rows:
            best[r["peer"]] = max(best.get(r["peer"], 0.0), r["steps_per_s"])
        s["peer_steps_per_s"] = best
        if s.get("env_steps_per_s") and best:
            s["gtajax_over_peer"] = {k: s["env_steps_per_s"] / v for k, v in best.items()}
        # gtajax's step timed in the peers' process, batch by batch, rounds alternated (one device each;
        # _2dev: each split over two)
        s["gtajax_over_peer_same_process"] = peers.get("gtajax_over_peer_same_process")
        s["gtajax_over_peer_same_process_2dev"] = peers.get("gtajax_over_peer_same_process_2dev")
    if train and train.get("results"):
        r = max(train["results"], key=lambda x: x.get("sps", 0))
        s["train_steps_per_s"] = r.get("sps")
        s["minutes_per_10M"] = 1e7 / r["sps"] / 60 if r.get("sps") else None
        s["train_settings"] = {k: r.get(k) for k in ("curriculum", "resolution", "num_envs", "num_steps",
                                                      "num_minibatches", "update_epochs", "devices")}
    if startup:
        runs = {r["run"]: r for r in startup.get("train", [])}
        s["startup_first_update_s"] = {k: r.get("first_update") for k, r in runs.items()}
        s["startup_first_line_s"] = {k: r.get("first_line") for k, r in runs.items()}
        gm = startup.get("gym_make") or []
        s["gym_make_reset_s"] = gm[-1].get("make_reset_s") if gm else None
        s["gym_make_s"] = gm[-1].get("make_s") if gm else None
        s["startup_command"] = startup.get("command")
    if mach:
        s["machine_matmul_gflops"] = mach.get("matmul_gflops")
        s["machine_memory_gb_per_s"] = mach.get("memory_gb_per_s")
        s["machine_elementwise_gflops"] = mach.get("elementwise_gflops")
    if env or train:
        s["scaling"] = scaling(env, train, train_1dev, mach)
    return s


def _scaling_lines(sc: dict) -> str:
    def f(v, fmt):
        return format(v, fmt) if isinstance(v, (int, float)) else "n/a"

    lines = []
    if "train_steps_per_s" in sc:
        per = ", ".join(f"{d} dev {f(v, ',.0f')}" for d, v in sc["train_steps_per_s"].items())
        lines.append(f"train steps/s: {per}; ratio {f(sc.get('train_speedup'), '.2f')}")
        lines.append(f"train reaches {f(sc.get('train_gflops_achieved'), '.2f')} GFLOP/s = "
                     f"{f(100 * sc['train_flop_fraction'] if sc.get('train_flop_fraction') else None, '.1f')} % "
                     f"of the matmul peak ({f(sc.get('matmul_gflops'), '.1f')}), "
                     f"{f(sc.get('train_gb_per_s_achieved'), '.2f')} GB/s = "
                     f"{f(100 * sc['train_bytes_fraction'] if sc.get('train_bytes_fraction') else None, '.1f')} % "
                     f"of the stream bandwidth ({f(sc.get('memory_gb_per_s'), '.1f')})")
    if sc.get("env_limits"):
        e = sc["env_limits"]
        lines.append(f"env at {e['batch']} envs: {e['flops_per_pixel']:.0f} FLOP and {e['bytes_per_pixel']:.0f} B "
                     f"(XLA's bytes accessed) per pixel; "
                     + (f"{100 * e['elementwise_fraction']:.0f} % of the element-wise rate, "
                        if e.get("elementwise_fraction") else "")
                     + f"{100 * e['flop_fraction']:.1f} % of the matmul peak, "
                     f"{100 * e['bytes_fraction']:.0f} % of the stream bandwidth")
    if "env_bytes_fraction" in sc:
        eb = sc.get("env_bytes_fraction")
        lines.append(f"env writes {f(sc.get('env_obs_bytes_per_step'), '.0f')} B of observation per step: "
                     f"{f(100 * eb if eb is not None else None, '.2f')} % of the memory bandwidth")
    return "\n".join(lines)


def _env_rows(out: Path) -> dict:
    env = _load(out, "env") or {}
    return {"2dev": {r["batch"]: r["steps_per_s_median"] for r in env.get("jax", [])},
            "1dev": {r["batch"]: r["steps_per_s_median"] for r in env.get("jax_1dev", [])},
            "hires": {r["resolution"]: r["steps_per_s_median"] for r in env.get("hires", [])},
            "map_share": {r.get("variant"): r.get("map_share_of_step") for r in env.get("map_off", [])
                          if r.get("batch") == 4096}}


def headline(out: Path) -> str:
    """The README's performance table: a Markdown table of the headline figures in ``out``'s
    JSON, each beside the issues' target (``–`` where a benchmark has not run)."""
    s = summarize(out)
    sc = s.get("scaling") or {}
    rows = []

    def f(v, fmt):  # a figure, or "–" where the benchmark did not measure it
        return format(v, fmt) if isinstance(v, (int, float)) else "–"

    def k(v, unit=""):
        if not isinstance(v, (int, float)):
            return "–"
        return f"{v / 1e3:.2f} K{unit}" if v < 1e4 else f"{v / 1e3:,.0f} K{unit}"

    env = _env_rows(out)
    e4 = env["2dev"].get(4096)
    rows.append(("env steps/s, 32 px, 4096 envs, segmentation + Φ + auto-reset, 2 devices (1 device)",
                 f"{k(e4)} ({k(env['1dev'].get(4096))}); best batch {s.get('env_batch', '–')}: {k(s.get('env_steps_per_s'))}",
                 "≥ 300 K"))
    rows.append(("env steps/s, 64 px / 128 px, 4096 envs", f"{k(env['hires'].get(64))} / {k(env['hires'].get(128))}",
                 "64 px ≥ 100 K"))
    shares = {k: 100 * v for k, v in env["map_share"].items() if isinstance(v, (int, float))}
    if env["map_share"]:  # issue 4's bar on the uncertainty map's cost
        rows.append(("the Φ map's share of the env step, 4096 envs (its update off / the whole map off, "
                     "alternated rounds)", f"{f(shares.get('phi_update_off'), '.1f')} % / {f(shares.get('map_off'), '.1f')} %",
                     "< 20 %"))
    lim = sc.get("env_limits")
    if lim:
        rows.append(("env cost per step at 4096 envs (XLA cost analysis, at the objects the culled pass composes)",
                     (f"{f(lim.get('objects_composed_per_frame'), '.2f')} objects composed per frame; "
                      if lim.get("objects_composed_per_frame") is not None else "")
                     + f"{f(lim.get('flops_per_pixel'), ',.0f')} FLOP and {f(lim.get('bytes_per_pixel'), ',.0f')} B accessed per pixel: "
                     + (f"{f(100 * lim['elementwise_fraction'], '.0f')} % of the element-wise rate, "
                        if lim.get("elementwise_fraction") else "")
                     + f"{f(100 * lim['flop_fraction'] if lim.get('flop_fraction') else None, '.0f')} % of the matmul rate, "
                     f"{f(100 * lim['bytes_fraction'] if lim.get('bytes_fraction') else None, '.0f')} % of the "
                     "stream bandwidth (bytes ignore caches)", "the gap as a number"))
    if s.get("speedup_vs_numpy"):
        rows.append(("the batch over the NumPy one-env-at-a-time reference", f"{f(s['speedup_vs_numpy'], ',.0f')}×", "≥ 100×"))
    same = s.get("gtajax_over_peer_same_process") or {}
    split = s.get("gtajax_over_peer_same_process_2dev") or {}
    for peer, by_batch in sorted(same.items()):
        r, r2 = by_batch.get("4096"), (split.get(peer) or {}).get("4096")
        if r is not None:
            rows.append((f"gtajax ÷ {peer}, same process, alternated rounds, 4096 envs, 1 device (2 devices each)",
                         f"{f(r, '.2f')}× ({f(r2, '.2f')}×)", "≥ 2× (rgb)" if "rgb" in peer else ""))
    if s.get("train_steps_per_s"):
        tps = sc.get("train_steps_per_s", {})
        d = s.get("train_settings") or {}  # what the benchmark trained, not today's defaults
        rows.append((f"PPO training, the defaults ({d.get('num_envs', '?')} envs × {d.get('num_steps', '?')} steps, "
                     f"{d.get('update_epochs', '?')} epochs), env steps/s on 2 devices (1)",
                     f"{k(s['train_steps_per_s'])} ({k(tps.get('1'))}) ⇒ {f(s.get('minutes_per_10M'), '.1f')} min per 10M",
                     "10M ≤ 20 min"))
        if sc.get("train_flop_fraction"):
            rows.append(("training against the limits", f"{100 * sc['train_flop_fraction']:.0f} % of the matmul rate, "
                         f"{f(100 * sc['train_bytes_fraction'] if sc.get('train_bytes_fraction') else None, '.0f')} % of the stream bandwidth", ""))
    st = s.get("startup_first_update_s")
    if st:
        rows.append((f"`{s.get('startup_command')}` to its first update, cold / warm caches",
                     f"{st.get('cold', '–')} s / {st.get('warm', '–')} s (first line {(s.get('startup_first_line_s') or {}).get('cold', '–')} s)",
                     "≤ 45 s / ≤ 15 s"))
        rows.append(("`gymnasium.make` / + `reset`, one env, warm caches", f"{s.get('gym_make_s')} s / "
                     f"{s.get('gym_make_reset_s')} s", "make ≤ 5 s"))
    if s.get("machine_matmul_gflops"):
        rows.append(("this machine (bench_machine)", f"matmul {f(s['machine_matmul_gflops'], '.0f')} GFLOP/s, "
                     + (f"element-wise {f(s['machine_elementwise_gflops'], '.0f')} GFLOP/s, "
                        if s.get("machine_elementwise_gflops") else "")
                     + f"stream {f(s.get('machine_memory_gb_per_s'), '.1f')} GB/s", ""))
    lines = ["| what | figure | target |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def unmeasured(name: str, out: Path) -> str | None:
    """Why benchmark ``name`` measured nothing in ``out`` (None when it has figures): its JSON is
    missing, or (peers) every peer was skipped — a report of nothing is an error, not a result."""
    files = [f"{label}.json" for _, label in TRAIN_RUNS] if name == "train" else [f"{name}.json"]
    missing = [f for f in files if not (out / f).exists()]
    if missing:
        return f"{name}: no {', '.join(missing)} written"
    if name == "peers":
        rows = (_load(out, "peers") or {}).get("rows", [])
        if not any(r.get("steps_per_s") for r in rows if not r["peer"].startswith("gtajax")):  # gtajax is no peer
            why = sorted({f"{r['peer'].split()[0]} {r['skipped']}" for r in rows if r.get("skipped")})
            return ("peers: nothing measured (" + ("; ".join(why) or "no rows") +
                    "); install them with pip install -e \".[bench]\"")
    return None


def main(argv=None) -> int:
    return run_cli(__doc__, DEFAULTS, argv, _run)


def _run(a: dict) -> int:
    names = ORDER if not a["only"] else tuple(x for x in a["only"].split(","))
    bad = [n for n in names if n not in ORDER]
    if bad:
        raise UserError(f"unknown benchmark {bad[0]!r}; allowed: {', '.join(ORDER)}")
    out = Path(a["out"])
    out.mkdir(parents=True, exist_ok=True)
    timings = []
    for n in names:
        for label, cmd in _commands(n, a["quick"], out):
            t0 = time.perf_counter()
            r = subprocess.run(cmd)
            timings.append({"benchmark": label, "seconds": time.perf_counter() - t0, "exit": r.returncode})
    summary = {"quick": a["quick"], "figures": summarize(out), "timings": timings, "machine": machine()}
    write_json("summary.json", summary, out)
    print(table(timings, ["benchmark", "seconds", "exit"]))
    print(json.dumps(summary["figures"], indent=1, default=float))
    sc = summary["figures"].get("scaling")
    if sc:
        print(_scaling_lines(sc))
    print(headline(out))
    if any(t["exit"] != 0 for t in timings):
        return 1
    empty = [w for w in (unmeasured(n, out) for n in names) if w]
    if empty and len(empty) == len(names):  # the report would report nothing
        raise UserError("; ".join(empty))
    for w in empty:
        print(f"note: {w}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
