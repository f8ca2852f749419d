"""``python -m benchmarks.run``: the summary reads every benchmark's JSON; a quick run of the cheap
ones writes valid JSON (no timing assertions)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import math
import statistics

from benchmarks.run import _commands, summarize


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def _train_result(devices, sps, num_envs=16):
    return {"sps": sps, "num_envs": num_envs, "devices": devices, "curriculum": "semi25", "resolution": 16,
            "num_steps": 8, "num_minibatches": 2, "update_epochs": 4, "kitchens": 1,
            "flops_per_step": {"rollout": 5e5, "learn": 4e6, "env": 2e5, "policy_forward": 3e5, "total": 4.5e6},
            "bytes_per_step": {"rollout": 5e5, "learn": 3e6, "env": 3e5, "policy_forward": 1e5, "total": 3.5e6},
            "ceiling": {"matmul_gflops": 50.0, "memory_gb_per_s": 10.0,
                        "train_gflops_achieved": 4.5e6 * sps / 1e9, "train_flop_fraction": 4.5e6 * sps / 1e9 / 50,
                        "train_gb_per_s_achieved": 3.5e6 * sps / 1e9,
                        "train_bytes_fraction": 3.5e6 * sps / 1e9 / 10}}


def _keys(argv: list[str]) -> dict[str, str]:
    """The ``key=value`` arguments of a benchmark's command line (after ``python -m module``)."""
    assert argv[1] == "-m" and all("=" in a for a in argv[3:]), argv
    return dict(a.split("=", 1) for a in argv[3:])


def test_train_runs_at_one_and_two_devices(tmp_path):
    cmds = _commands("train", True, tmp_path)
    assert [label for label, _ in cmds] == ["train_1dev", "train"]
    for (label, argv), n in zip(cmds, (1, 2)):
        kv = _keys(argv)
        assert kv["devices"] == str(n) and kv["out"].endswith(f"{label}.json") and kv["quick"] == "true"
    # the full suite: train at the default configuration only; render without its env processes
    from gtajax.learn.trainer import TrainConfig

    for _, argv in _commands("train", False, tmp_path):
        kv = _keys(argv)
        assert "quick" not in kv and kv["envs"] == str(TrainConfig().num_envs)
    ((_, argv),) = _commands("render", False, tmp_path)
    assert _keys(argv)["no_env_sweep"] == "true"


def test_suite_trains_at_the_default_rollout(tmp_path):
    """The suite's training row is the default configuration: envs, rollout length, minibatches
    and epochs all TrainConfig's (the benchmark once kept its own 32-step rollout)."""
    from benchmarks.bench_train import Options, config_args
    from gtajax.cli import parse_kv
    from gtajax.learn.trainer import TrainConfig
    from gtajax.train import parse_config

    d = TrainConfig()
    for _, argv in _commands("train", False, tmp_path):
        args = Options(**parse_kv(argv[3:], Options))
        cfg = parse_config(config_args(args, 32, args.envs[0]))
        assert (cfg.num_envs, cfg.num_steps, cfg.num_minibatches, cfg.update_epochs) == \
            (d.num_envs, d.num_steps, d.num_minibatches, d.update_epochs)


def test_every_command_parses_as_its_benchmark_reads_it(tmp_path):
    """The suite's command lines are ``key=value`` arguments that each benchmark's spec accepts."""
    import importlib

    from benchmarks.run import ORDER
    from gtajax.cli import parse_args

    for quick in (True, False):
        for name in ORDER:
            for _, argv in _commands(name, quick, tmp_path):
                spec = importlib.import_module(f"benchmarks.bench_{name}").Options
                parse_args(argv[3:], spec)  # raises UserError on a key the benchmark does not have


def test_summary_scaling_and_limits(tmp_path):
    (tmp_path / "env.json").write_text(json.dumps({"resolution": 32, "obs_bytes_per_step": 4105,
                                                   "speedup_vs_reference": {"best_jax_steps_per_s": 1e5}}))
    (tmp_path / "machine.json").write_text(json.dumps({"matmul_gflops": 40.0, "memory_gb_per_s": 4.0}))
    (tmp_path / "train.json").write_text(json.dumps({"results": [_train_result(2, 3000.0),
                                                                 _train_result(2, 2000.0, 32)]}))
    (tmp_path / "train_1dev.json").write_text(json.dumps({"results": [_train_result(1, 2000.0),
                                                                      _train_result(1, 1800.0, 32)]}))
    s = summarize(tmp_path)
    assert s["train_steps_per_s"] == 3000.0  # the existing keys stay
    sc = s["scaling"]
    assert sc["train_steps_per_s"] == {"1": 2000.0, "2": 3000.0} and sc["train_config"]["num_envs"] == 16
    assert math.isclose(sc["train_speedup"], 1.5)
    for k in ("train_flop_fraction", "train_bytes_fraction", "train_gflops_achieved", "matmul_gflops",
              "memory_gb_per_s", "env_bytes_fraction", "env_obs_bytes_per_step"):
        assert _positive(sc[k]), k
    assert math.isclose(sc["env_bytes_fraction"], 4105 * 1e5 / 4e9)
    # without bench_env's obs_bytes_per_step: the packed pixels, resolution² × 4 bytes
    (tmp_path / "env.json").write_text(json.dumps({"resolution": 32, "speedup_vs_reference":
                                                   {"best_jax_steps_per_s": 1e5}}))
    assert math.isclose(summarize(tmp_path)["scaling"]["env_bytes_fraction"], 32 * 32 * 4 * 1e5 / 4e9)
    # no 1-device run: no ratio, the rest still there
    (tmp_path / "train_1dev.json").unlink()
    sc = summarize(tmp_path)["scaling"]
    assert sc["train_speedup"] is None and sc["train_steps_per_s"] == {"2": 3000.0}
    assert _positive(sc["train_flop_fraction"])


def test_summary_reads_the_startup_benchmark(tmp_path):
    ((label, argv),) = _commands("startup", False, tmp_path)
    assert label == "startup" and argv[2] == "benchmarks.bench_startup" and "quick" not in _keys(argv)
    (tmp_path / "startup.json").write_text(json.dumps({
        "command": "python -m gtajax.train curriculum=semi25",
        "train": [{"run": "cold", "first_line": 0.4, "first_update": 40.0},
                  {"run": "warm", "first_line": 0.3, "first_update": 12.0}],
        "gym_make": [{"gym_make": "first", "make_reset_s": 9.0}, {"gym_make": "second", "make_reset_s": 4.0,
                                                                 "make_s": 2.0}]}))
    s = summarize(tmp_path)
    assert s["gym_make_s"] == 2.0
    from benchmarks.run import headline

    table = headline(tmp_path)  # the README's table: what ran is there, what did not is "–"
    assert "| 40.0 s / 12.0 s (first line 0.4 s) | ≤ 45 s / ≤ 15 s |" in table and "| – (–)" in table
    # partial benchmark files (a figure missing) still make a table
    (tmp_path / "machine.json").write_text(json.dumps({"matmul_gflops": 1.0}))
    (tmp_path / "train.json").write_text(json.dumps({"results": [{"sps": 5000.0, "num_envs": 8}]}))
    table = headline(tmp_path)
    assert "matmul 1 GFLOP/s, stream – GB/s" in table and "5.00 K (–) ⇒ 33.3 min per 10M" in table
    assert s["startup_first_update_s"] == {"cold": 40.0, "warm": 12.0}
    assert s["startup_first_line_s"] == {"cold": 0.4, "warm": 0.3}
    assert s["gym_make_reset_s"] == 4.0 and s["startup_command"].endswith("curriculum=semi25")


def test_headline_shows_the_map_share(tmp_path):
    from benchmarks.run import headline

    (tmp_path / "env.json").write_text(json.dumps({"map_off": [
        {"batch": 4096, "variant": "phi_update_off", "map_share_of_step": 0.061},
        {"batch": 4096, "variant": "map_off", "map_share_of_step": 0.074},
        {"batch": 8, "variant": "map_off", "map_share_of_step": 0.5}]}))
    assert "alternated rounds) | 6.1 % / 7.4 % | < 20 % |" in headline(tmp_path)
    (tmp_path / "env.json").write_text(json.dumps({"map_off": [{"batch": 4096, "variant": "map_off",
                                                                "map_share_of_step": 0.074}]}))
    assert "| – % / 7.4 % |" in headline(tmp_path)


def test_summary_from_benchmark_json(tmp_path):
    (tmp_path / "env.json").write_text(json.dumps({"resolution": 32, "feedback": "segmentation",
                                                   "speedup_vs_reference": {"best_jax_steps_per_s": 1000.0,
                                                                            "best_jax_batch": 64, "ratio": 10.0}}))
    (tmp_path / "peers.json").write_text(json.dumps({"rows": [{"peer": "p", "batch": 64, "steps_per_s": 500.0},
                                                              {"peer": "p", "batch": 256, "steps_per_s": 2000.0},
                                                              {"peer": "gtajax ObjectNav", "batch": 64,
                                                               "steps_per_s": 9e9}],
                                                     "gtajax_over_peer_same_process": {"p": {"64": 1.5}}}))
    (tmp_path / "train.json").write_text(json.dumps({"results": [{"sps": 5000.0, "num_envs": 8},
                                                                 {"sps": 10000.0, "num_envs": 16}]}))
    s = summarize(tmp_path)
    assert s["env_steps_per_s"] == 1000.0 and s["speedup_vs_numpy"] == 10.0
    assert s["peer_steps_per_s"] == {"p": 2000.0} and s["gtajax_over_peer"] == {"p": 0.5}  # gtajax is no peer
    assert s["gtajax_over_peer_same_process"] == {"p": {"64": 1.5}}
    assert s["train_steps_per_s"] == 10000.0 and s["train_settings"]["num_envs"] == 16
    assert abs(s["minutes_per_10M"] - 1e7 / 1e4 / 60) < 1e-9


def test_peer_ratios_pair_the_rounds(tmp_path):
    """bench_peers' ratio is the median of each round's gtajax ÷ peer, at equal batch and device
    count — not the ratio of the medians, which a drift of the host's speed between the two
    programs' timings would skew — and the headline shows the 1- and 2-device ratios."""
    from benchmarks.bench_peers import GTAJAX, _ratios
    from benchmarks.run import headline

    rates = {(GTAJAX, 4096, 1): [100.0, 300.0, 200.0], ("p rgb", 4096, 1): [50.0, 100.0, 200.0],
             (GTAJAX, 4096, 2): [400.0, 400.0, 400.0], ("p rgb", 4096, 2): [100.0, 200.0, 400.0],
             ("p rgb", 64, 1): [1.0, 1.0, 1.0]}  # no gtajax at 64: no ratio
    one, two = _ratios(rates, 1), _ratios(rates, 2)
    assert one == {"p rgb": {"4096": 2.0}} and two == {"p rgb": {"4096": 2.0}}  # medians of (2, 3, 1), (4, 2, 1)
    assert statistics.median(rates[(GTAJAX, 4096, 1)]) / statistics.median(rates[("p rgb", 4096, 1)]) == 2.0
    rates[("p rgb", 4096, 1)] = [50.0, 150.0, 400.0]  # rounds (2, 2, 0.5): 2, though the medians give 1.33
    assert _ratios(rates, 1)["p rgb"]["4096"] == 2.0
    (tmp_path / "peers.json").write_text(json.dumps({"rows": [], "gtajax_over_peer_same_process": one,
                                                     "gtajax_over_peer_same_process_2dev": {"p rgb": {"4096": 1.5}}}))
    assert "| gtajax ÷ p rgb, same process, alternated rounds, 4096 envs, 1 device (2 devices each) | 2.00× (1.50×) | ≥ 2× (rgb) |" \
        in headline(tmp_path)


def test_quick_run_of_cheap_benchmarks(tmp_path):
    env = dict(os.environ, GTAJAX_NO_REEXEC="1")
    r = subprocess.run([sys.executable, "-m", "benchmarks.run", "quick=true", "only=machine,peers", f"out={tmp_path}"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["quick"] is True and [t["benchmark"] for t in summary["timings"]] == ["machine", "peers"]
    assert json.loads((tmp_path / "machine.json").read_text())["matmul_gflops"] > 0


BENCHES = ("env", "render", "train", "peers", "machine", "policy", "startup")


def test_benchmarks_speak_key_value(capsys):
    """Every benchmark: ``--help`` prints its doc and key table; a bad argument is one line, exit 2."""
    import importlib

    import pytest

    for name in BENCHES:
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        assert mod.main(["--help"]) == 0
        out = capsys.readouterr().out
        assert out.startswith(mod.__doc__.rstrip()[:40]) and "keys (key=value; lists as a,b):" in out
        for bad in (["nope=1"], ["--quick"], ["quick=maybe"]):
            with pytest.raises(SystemExit) as e:
                mod.main(bad)
            err = capsys.readouterr().err
            assert e.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1, (name, bad, err)


def test_devices_arg_and_train_overrides():
    from benchmarks.bench_train import train_overrides
    from benchmarks.common import devices_arg

    assert devices_arg(["quick=true", "devices=1"]) == 1 and devices_arg(["quick=true"]) == 0
    assert devices_arg(["devices=2", "devices=1"]) == 1  # the last one, as the command reads it
    assert devices_arg(["devices=x"]) == 0 and devices_arg(["--devices", "2"]) == 0  # the parse names these
    assert train_overrides("") == []
    assert train_overrides("lr=1e-3,backbone=[128,128],update_epochs=2") == \
        ["lr=1e-3", "backbone=[128,128]", "update_epochs=2"]
