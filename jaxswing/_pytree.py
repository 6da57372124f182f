"""Frozen dataclasses as pytrees: the containers of parameters and problems, so that a batch of
them can be `vmap`ped and none is a hidden global."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def pytree_dataclass(cls):
    """Frozen dataclass whose fields are all pytree leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])
    return cls


def stack_trees(trees, *, on_host=False):
    """Stack a sequence of pytrees of one structure into one pytree of float arrays with a
    leading axis. The leaves are gathered on the host: a device `stack` of many scalars is
    one small dispatch per leaf and tree, which took longer than solving a general pendulum
    problem. With `on_host`, they stay numpy arrays, for a batch that is split and laid out
    on the host anyway (`runtime.run_blocks`): a device round trip and a device gather per
    leaf less."""
    to_array = np.asarray if on_host else jnp.asarray
    return jax.tree_util.tree_map(
        lambda *xs: to_array(np.stack([np.asarray(x, float) for x in xs])), *trees
    )
