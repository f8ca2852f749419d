"""Issue 25, the first minute: a command's first line at once (before JAX is imported), then
progress over the kitchen build and the compile; plain lines when quiet=true / not a terminal."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.bench_startup import start_train

REPO = Path(__file__).resolve().parents[1]
TINY = ["curriculum=feedback", "num_envs=8", "num_steps=8", "num_minibatches=2", "resolution=16",
        "kitchens=[kitchen_06]", "total_steps=1024", "cpu_devices=1", "quiet=true"]


def _start(args, drop=(), **env):
    e = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    for k in drop:
        e.pop(k, None)
    e.update(env)
    return start_train(args, e)


def _read_until(p, lines, done, timeout=240.0):
    """stdout lines (with their arrival times) up to the first for which ``done(line)``; the
    process is then stopped (no need to wait for its training)."""
    got, deadline = [], time.perf_counter() + timeout
    try:
        while time.perf_counter() < deadline:
            try:
                t, line = lines.get(timeout=max(0.1, deadline - time.perf_counter()))
            except queue.Empty:
                break
            if line is None:
                break
            got.append((t, line))
            if done(line):
                return got
        raise AssertionError(f"no such line; stdout so far: {[x for _, x in got]}; "
                             f"stderr: {p.stderr.read() if p.poll() is not None else '(running)'}")
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=60)


def test_train_prints_at_once_then_the_kitchen_build(tmp_path):
    """quiet=true, a cold bank cache: the start line first (within seconds: JAX is not imported
    yet), the run's line, then the kitchen build as plain lines (n of N)."""
    banks = tmp_path / "banks"
    t0 = time.perf_counter()
    p, lines = _start(TINY + [f"out={tmp_path / 'run'}"], GTAJAX_NO_REEXEC="1", GTAJAX_BANK_CACHE=str(banks))
    got = _read_until(p, lines, lambda ln: ln.startswith("kitchens: 1 ready"))
    text = [ln for _, ln in got]
    assert text[0].startswith("gtajax.train: starting"), text
    # generous for a loaded CI machine; ≈ 0.3 s here (no JAX import before it)
    assert got[0][0] - t0 < 10.0, f"first line after {got[0][0] - t0:.1f}s"
    assert text[1].startswith("gtajax.train: feedback, 1.0k steps, 8 envs on 1 cpu device(s)"), text
    assert text[2] == f"kitchens: 1 at 16 px (bank cache {banks})", text
    assert text[3].startswith("kitchens: 1/1 kitchen_06 built in "), text
    assert text[4].startswith("kitchens: 1 ready in ") and "(1 built, 0 from the cache)" in text[4], text
    assert len(list(banks.glob("kitchen_06-16px-*.npz"))) == 1


def test_second_start_reads_the_cache_and_says_so_once(tmp_path):
    """With the re-exec (huge pages) the start line is still printed once, and a warm bank cache
    (the session's, tests/conftest.py) reports the kitchen read from it."""
    from gtajax.bank_cache import cached_scene

    cached_scene("kitchen_06", 16)  # warm (already there when another test built it)
    p, lines = _start(TINY + [f"out={tmp_path / 'b'}"], drop=("GTAJAX_NO_REEXEC", "GLIBC_TUNABLES"))
    got = [ln for _, ln in _read_until(p, lines, lambda ln: ln.startswith("kitchens: 1 ready"))]
    assert sum(ln.startswith("gtajax.train: starting") for ln in got) == 1, got
    assert got[-2].startswith("kitchens: 1/1 kitchen_06 from the cache in "), got
    assert "(0 built, 1 from the cache)" in got[-1], got


def test_bad_input_is_still_one_line_on_stderr(tmp_path):
    """The start line goes to stdout: a user error stays one line on stderr, exit 2."""
    r = subprocess.run([sys.executable, "-m", "gtajax.train", "curriculum=nonsense", f"out={tmp_path / 'x'}"],
                       cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO), GTAJAX_NO_REEXEC="1"),
                       capture_output=True, text=True, timeout=300)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(err) == 1 and err[0].startswith("error: "), r.stderr
    assert r.stdout.startswith("gtajax.train: starting"), r.stdout


def test_progress_lines(capsys, monkeypatch):
    """gtajax.progress in lines mode (what quiet=true and a pipe get), and evaluate's per-split
    lines: at the start, every LINE_EVERY seconds, at the end."""
    from gtajax import progress
    from gtajax.evaluate import report

    saved = progress.mode_setting()
    try:
        assert progress.configure(quiet=True) == "lines"
        assert progress.configure(quiet=False) == "lines"  # pytest's stderr is no terminal
        assert progress.configure(quiet=False, enabled=False) == "off"
        progress.set_mode("lines")
        with progress.task("kitchens", total=2, unit="kitchen") as t:
            t.advance("a built in 1.0s")
            t.advance("b from the cache in 0.1s")
        with progress.phase("compiling the update", done="compiled"):
            pass
        progress.say("hello")
        out = capsys.readouterr().out.splitlines()
        assert out[:3] == ["kitchens: 1/2 a built in 1.0s", "kitchens: 2/2 b from the cache in 0.1s",
                           "compiling the update …"], out
        assert out[3].startswith("compiling the update: compiled in ") and out[4] == "hello", out
        progress.set_mode("off")
        with progress.task("kitchens", total=1, unit="kitchen") as t:
            t.advance("x")
        progress.say("nothing")
        assert capsys.readouterr().out == ""

        clock = iter([0.0, 0.0, 1.0, 11.0, 12.0, 13.0])
        monkeypatch.setattr(report.time, "perf_counter", lambda: next(clock))
        update = report.split_progress(quiet=True)("both_seen teacher present")
        for k in (0, 10, 20, 30, 40):
            update(k, 40)
        assert capsys.readouterr().out.splitlines() == [
            "both_seen teacher present: 0/40 episodes (0s)", "both_seen teacher present: 20/40 episodes (11s)",
            "both_seen teacher present: 40/40 episodes (13s)"]
    finally:
        progress.set_mode(saved)


@pytest.mark.parametrize("module,args", [
    ("gtajax.replay", ["kitchen=nope"]), ("gtajax.view", ["kitchen=nope"]),
    ("gtajax.pretrain", ["resolution=7"]), ("experiments.tables", ["seeds=0"])])
def test_every_command_says_it_started_first(module, args):
    """Each key=value command prints ``<module>: starting`` first, at once, on stdout — and a bad
    value found later (here, after JAX loaded) is still one line on stderr with exit status 2.
    (``experiments.curves`` has none: it prints its table, which may be redirected, at once.)"""
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO, text=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1"))
    first = p.stdout.readline()
    t_first = time.perf_counter() - t0
    out, err = p.communicate(timeout=300)
    assert first.startswith(f"{module}: starting (pid "), (first, out, err)
    assert t_first < 10.0, f"first line after {t_first:.1f}s"  # generous for a loaded CI machine; ≈ 0.3 s
    err_lines = [ln for ln in err.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(err_lines) == 1 and err_lines[0].startswith("error: "), err
