"""gtajax: Good Time to Ask in JAX."""

from gtajax.interop.registration import register_envs as _register_envs  # gymnasium only; no JAX

_register_envs()  # gymnasium.make("gtajax/ObjectNav-v0", ...) after `import gtajax`
