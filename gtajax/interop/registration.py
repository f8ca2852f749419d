"""The gymnasium registration of gtajax's environments: ids and entry points only (no JAX).

``import gtajax`` calls :func:`register_envs`, so ``gymnasium.make("gtajax/ObjectNav-v0", ...)``
and ``gymnasium.make_vec(...)`` work after it; the entry points name the adapter classes in
:mod:`gtajax.interop.gym`, which gymnasium imports (and with them JAX and the core env) only
when an environment is made.
"""

from __future__ import annotations

import gymnasium

ENV_ID = "gtajax/ObjectNav-v0"


def register_envs() -> None:
    """Register ``gtajax/ObjectNav-v0`` with gymnasium (idempotent; imports neither JAX nor kitchens)."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        ENV_ID,
        entry_point="gtajax.interop.gym:ObjectNavGymEnv",
        vector_entry_point="gtajax.interop.gym:ObjectNavVectorEnv",
    )
