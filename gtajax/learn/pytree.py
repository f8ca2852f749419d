"""Pytrees as named arrays and back: the names of a checkpoint's (and an encoder file's) arrays
(``"a/b/c"`` from dict keys, attribute names and sequence indices)."""
from __future__ import annotations

import jax
import numpy as np

from gtajax.learn.config import ConfigError


def flatten_tree(tree):
    """``{ "a/b/c": leaf }`` for a pytree (dict keys, attribute names, sequence indices): the
    names of a checkpoint's arrays."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        parts = []
        for k in path:
            if isinstance(k, jax.tree_util.DictKey):
                parts.append(str(k.key))
            elif isinstance(k, jax.tree_util.GetAttrKey):
                parts.append(k.name)
            elif isinstance(k, jax.tree_util.SequenceKey):
                parts.append(str(k.idx))
            else:
                parts.append(str(k))
        out["/".join(parts)] = leaf
    return out


def unflatten_tree(template, arrays: dict):
    """Rebuild a pytree like ``template`` (a training state, the policy's parameters) from
    :func:`flatten_tree`-named arrays; checks names, shapes and dtypes (``ConfigError``, one
    line)."""
    names = list(flatten_tree(template).keys())
    leaves, treedef = jax.tree_util.tree_flatten(template)
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ConfigError(f"checkpoint lacks {len(missing)} arrays (e.g. {missing[0]!r}): not a "
                          "checkpoint of this configuration")
    out = []
    for n, t in zip(names, leaves):
        a = arrays[n]
        if tuple(a.shape) != tuple(t.shape) or np.dtype(a.dtype) != np.dtype(t.dtype):
            raise ConfigError(f"checkpoint array {n!r} is {a.dtype}{list(a.shape)}, this "
                              f"configuration needs {np.dtype(t.dtype)}{list(t.shape)}")
        out.append(a)
    return jax.tree_util.tree_unflatten(treedef, out)
