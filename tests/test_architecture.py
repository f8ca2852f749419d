"""The import graph tells the truth (docs/design.md §7): layers import only downwards, and the
only function-local imports are a command's one deferred load of its implementation (after its
first line, so that ``--help`` and the start line come before JAX) and optional dependencies.

Static (``ast``): no JAX, no compile — it reads every module of the package.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "gtajax"

# Lowest first. A module may import its own layer and the ones below, never one above.
LAYERS = [
    ("infrastructure", ("gtajax.atomic", "gtajax.cli", "gtajax.progress", "gtajax.compile_cache", "gtajax.runlock",
                        "gtajax.checkpoint")),
    ("world", ("gtajax.world",)),
    ("render", ("gtajax.render",)),
    ("scene", ("gtajax.uncertainty", "gtajax.metrics", "gtajax.scene", "gtajax.bank_cache")),
    ("env", ("gtajax.env",)),
    ("learn", ("gtajax.learn",)),
    ("run", ("gtajax.run", "gtajax.train", "gtajax.pretrain")),
    ("interop", ("gtajax.interop",)),
    ("evaluate", ("gtajax.evaluate",)),
    ("replay", ("gtajax.replay",)),
    ("commands", ("gtajax.view",)),
]

# (module, imported module) pairs allowed inside a function, each with its reason.
DEFERRED = {
    # a command's implementation, loaded after its first line (JAX takes seconds to import)
    ("gtajax.train", "gtajax.run.loop"): "the training run",
    ("gtajax.evaluate.__main__", "gtajax.evaluate.command"): "the evaluation (JAX)",
    ("gtajax.replay.__main__", "gtajax.replay.curves"): "the curves mode (rerun, no JAX)",
    ("gtajax.replay.__main__", "gtajax.replay.command"): "the episodes mode (JAX, rerun)",
    ("gtajax.replay.__main__", "gtajax.replay.record"): "the episodes mode (JAX, rerun)",
    ("gtajax.interop.thor_check", "gtajax.interop.thor_figures"): "the kitchens' figures (JAX)",
    ("gtajax.view", "jax"): "the view's body",
    ("gtajax.view", "numpy"): "the view's body",
    ("gtajax.view", "PIL"): "the view's body",
    ("gtajax.view", "gtajax.render.frame"): "the view's body",
    ("gtajax.view", "gtajax.scene"): "the view's body",
    ("gtajax.view", "gtajax.world.placement"): "the view's body",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, ast.Module]:
    return {_module_name(p): ast.parse(p.read_text(), str(p)) for p in sorted(PKG.rglob("*.py"))}


def _targets(node, module: str, is_package: bool, known: set[str]) -> list[str]:
    """The modules an import statement loads (``from gtajax import x`` names gtajax.x)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = module.split(".") if is_package else module.split(".")[:-1]
        base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else []))
    subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
    return subs or [base]


def _imports(trees: dict[str, ast.Module]):
    """``(module, target, local)`` for every import of the package."""
    known = set(trees)
    out = []
    for name, tree in trees.items():
        is_pkg = (PKG.parent / Path(*name.split("."))).is_dir()
        local_nodes = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                       for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
        for n in ast.walk(tree):
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                for t in _targets(n, name, is_pkg, known):
                    out.append((name, t, id(n) in local_nodes))
    return out


def _layer(module: str) -> int | None:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > best[1]):
                best = (i, len(p))
    return None if best is None else best[0]


@pytest.fixture(scope="module")
def imports():
    return _imports(_modules())


def test_every_module_has_a_layer():
    missing = [m for m in _modules() if m != "gtajax" and _layer(m) is None]
    assert not missing, f"modules outside LAYERS: {missing}"


def test_no_import_points_up(imports):
    """No back arrows: world never imports render, render never the scene, env never learn, …"""
    up = [f"{m} ({LAYERS[_layer(m)][0]}) imports {t} ({LAYERS[_layer(t)][0]})"
          for m, t, _ in imports if m != "gtajax" and t.startswith("gtajax.") and _layer(t) is not None
          and _layer(t) > _layer(m)]
    assert not up, "\n".join(up)


def test_function_local_imports_are_the_documented_deferred_ones(imports):
    hidden = sorted({f"{m} imports {t} inside a function" for m, t, local in imports
                     if local and (m, t) not in DEFERRED})
    assert not hidden, "\n".join(hidden)
    stale = sorted(set(DEFERRED) - {(m, t) for m, t, local in imports if local})
    assert not stale, f"DEFERRED names imports that no longer exist: {stale}"


@pytest.mark.parametrize("module", ["gtajax", "gtajax.train", "gtajax.evaluate", "gtajax.evaluate.__main__",
                                    "gtajax.evaluate.report", "gtajax.replay", "gtajax.learn.config",
                                    "gtajax.run.folder", "experiments.tables"])
def test_commands_and_configs_import_without_jax(module):
    """What a command reads before its first line loads no JAX (nor rerun): ``--help`` and the
    start line come at once (issue 25)."""
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "print(sorted(m for m in ('jax', 'rerun', 'gtajax.env.core') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", (module, r.stdout)


def test_the_checker_sees_a_back_arrow_and_a_hidden_import():
    """The rules above can fail: a world module importing the env at the top, and a function
    importing jax, are both caught."""
    tree = ast.parse("from gtajax.env import core\n\ndef f():\n    import jax\n")
    found = _imports({"gtajax.world.fake": tree, "gtajax.env.core": ast.parse("")})
    assert ("gtajax.world.fake", "gtajax.env.core", False) in found
    assert ("gtajax.world.fake", "jax", True) in found
    assert _layer("gtajax.env.core") > _layer("gtajax.world.fake")
