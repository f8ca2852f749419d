"""Session-scoped fixtures shared by all tests.

Compiling and building scenes dominates test time, so every kitchen/scene is built ONCE per
session and shared: use ``synthetic_scene_16`` / ``synthetic_scene_32`` for the small
hand-made kitchen, or the ``scenes`` factory (``scenes("kitchen_01", 16)``) for any kitchen
(name, path or ``Kitchen``) at any resolution, memoised for the session.  Built kitchens are
also kept in a per-session bank cache folder (``GTAJAX_BANK_CACHE``, below) that every test file,
xdist worker and subprocess shares.
"""

from __future__ import annotations

import os

import pytest

# The commands' default persistent compilation cache (gtajax.compile_cache, ~/.cache) stays off
# in tests, for every subprocess too: tests must not write to the home directory.  Tests that
# share compiles between processes name their own per-session folder (test_train's jax_cache).
os.environ["GTAJAX_COMPILE_CACHE"] = "0"

# Tests run tiny configs, so XLA's compile is most of their time, and LLVM's optimisation passes
# are a quarter of that (the 16-update TINY training of test_train: 44.7 s of CPU at the default
# level, 33.1 s at level 0, the same steps). Every test process and subprocess inherits this;
# the commands themselves keep XLA's default. Tests that set XLA_FLAGS append to it.
_TEST_XLA = "--xla_backend_optimization_level=0"
if _TEST_XLA not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _TEST_XLA).strip()

# The cache of built kitchens (gtajax.bank_cache, ~/.cache/gtajax/banks by default) points at one
# temporary folder per test session instead, shared by the xdist workers and every subprocess
# (they inherit the environment), so each kitchen is built once per session and resolution
# across all test files.  The process that made the folder removes it at the end.
_BANKS_OWNER = "GTAJAX_TEST_BANK_CACHE"
if os.environ.get(_BANKS_OWNER) and os.environ.get("GTAJAX_BANK_CACHE") == os.environ[_BANKS_OWNER]:
    _made_banks = None  # a worker of a session whose controller made the folder
else:
    import tempfile

    _made_banks = tempfile.mkdtemp(prefix="gtajax-test-banks-")
    os.environ["GTAJAX_BANK_CACHE"] = os.environ[_BANKS_OWNER] = _made_banks


def pytest_unconfigure(config):
    if _made_banks is not None:
        import shutil

        shutil.rmtree(_made_banks, ignore_errors=True)

from gtajax.world.materials import BUILTIN_MATERIALS
from gtajax.world.spec import Box, KitchenSpec

# A 3 m × 3 m test kitchen.  Geometry chosen so the tests can reason about it by hand:
# - the start cell (4, 4) (camera at x = z = 1.125) faces +z, and the table's only slot row is
#   at z = 2.125, exactly 1.0 m in front of it (slot x = 1.125 is on the camera's axis);
# - looking −x from the start, the nearest surface on the optical axis is the outer wall at
#   x = 0, 1.125 m away (nothing else is in that half of the room above the counter);
# - an interior wall stub, a shelf and a stool give occlusion and non-receptacle geometry.
SYNTHETIC_SPEC = KitchenSpec(
    name="synthetic_3x3",
    split="train",
    size=(3.0, 3.0),
    height=2.5,
    boxes=(
        Box("cabinet/wood", (0.0, 0.0, 0.0), (3.0, 0.86, 0.6)),
        Box("counter/granite", (0.0, 0.86, 0.0), (3.0, 0.9, 0.6), receptacle=True),
        Box("table", (0.75, 0.7, 1.95), (1.5, 0.75, 2.3), receptacle=True),
        Box("table", (0.75, 0.0, 1.95), (0.8, 0.7, 2.0)),
        Box("table", (1.45, 0.0, 2.25), (1.5, 0.7, 2.3)),
        Box("shelf", (2.6, 0.0, 1.0), (3.0, 1.2, 2.0), receptacle=True),
        Box("wall/blue", (2.0, 0.0, 2.5), (2.1, 2.5, 3.0)),
        Box("stool", (2.2, 0.0, 0.9), (2.45, 0.6, 1.15)),
        Box("fridge", (0.0, 0.0, 2.4), (0.6, 1.85, 3.0)),
    ),
    start=(1.125, 1.125, 0.0),
    materials=dict(BUILTIN_MATERIALS),
    source="<tests/conftest.py synthetic_3x3>",
)


def builtin_names() -> list[str]:
    """Names of the built-in kitchens present right now (they may still be being written)."""
    try:
        from gtajax.world.kitchen_file import builtin_kitchen_names

        return list(builtin_kitchen_names())
    except Exception:  # noqa: BLE001 - the module or the data may not exist yet
        return []


@pytest.fixture(scope="session")
def synthetic_spec() -> KitchenSpec:
    return SYNTHETIC_SPEC


@pytest.fixture(scope="session")
def synthetic_kitchen(synthetic_spec):
    from gtajax.world.kitchen import build_kitchen

    return build_kitchen(synthetic_spec)


@pytest.fixture(scope="session")
def scenes():
    """Factory ``scenes(kitchen, resolution)`` → Scene, built once per session and memoised.

    ``kitchen`` is a built-in name, a file path or a ``Kitchen``; unloadable kitchens raise.
    """
    from gtajax.bank_cache import cached_scene
    from gtajax.world.kitchen import Kitchen, load_kitchen

    memo: dict = {}

    def get(kitchen, resolution: int = 16):
        k = kitchen if isinstance(kitchen, Kitchen) else load_kitchen(kitchen)
        key = (id(k), resolution)
        if key not in memo:
            # from the session's bank cache (bit-identical to build_scene): shared across files
            memo[key] = (k, cached_scene(k, resolution))  # keep k alive so id() stays unique
        return memo[key][1]

    return get


@pytest.fixture(scope="session")
def synthetic_scene_16(scenes, synthetic_kitchen):
    return scenes(synthetic_kitchen, 16)


@pytest.fixture(scope="session")
def synthetic_scene_32(scenes, synthetic_kitchen):
    return scenes(synthetic_kitchen, 32)


# ------------------------------------------------------------------------------------------------
# Environment fixtures (tests/test_env.py).  Compiling the jitted step dominates those tests, so
# every env is made once per session; all of them share one kitchen bank (``env_params``): pass
# it to their functions, never call ``default_params`` on the others (it would build a second
# bank).  η is part of the params, so ``env_params._replace(teacher=...)`` changes it without a
# recompile.
# ------------------------------------------------------------------------------------------------
ENV_KITCHENS = ("kitchen_06", "kitchen_11", "kitchen_15")  # small: 2 training + 1 test kitchen
ENV_RESOLUTION = 16
ENV_TEACHER = 0.25


@pytest.fixture(scope="session")
def env_factory():
    """Factory ``env_factory(feedback)`` → ``ObjectNavEnv`` over ``ENV_KITCHENS`` at 16 px, η = 0.25,
    memoised (so each env's ``step_batch`` / ``reset_batch`` compiles once per batch shape)."""
    from gtajax.env.core import EnvConfig, ObjectNavEnv

    memo: dict = {}

    def get(feedback: str = "segmentation"):
        if feedback not in memo:
            memo[feedback] = ObjectNavEnv(
                EnvConfig(kitchens=ENV_KITCHENS, resolution=ENV_RESOLUTION, teacher=ENV_TEACHER, feedback=feedback)
            )
        return memo[feedback]

    return get


@pytest.fixture(scope="session")
def env_params(env_factory):
    """The shared ``EnvParams`` (bank of ``ENV_KITCHENS`` at 16 px, η = 0.25), built once."""
    return env_factory("segmentation").default_params()


@pytest.fixture(scope="session")
def env_scenes(env_factory, env_params):
    """The ``Scene`` s of the shared bank, in bank order."""
    return env_factory("segmentation").scenes


@pytest.fixture
def archive_config():
    """``archive_config(tables, a, method, seed, **override)``: write the archived config.yaml of
    the run that the tables' arguments ``a`` would train (keys overridden), as the tables keep it
    beside an archived evaluation report."""

    def write(tables, a, method, seed, **override):
        import yaml

        path = tables._archived_config(a, method, seed)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            yaml.safe_dump({**tables._wanted_identity(a, method, seed), **override}, f)

    return write
