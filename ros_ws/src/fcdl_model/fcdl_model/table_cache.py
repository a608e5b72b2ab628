"""Lookup tables of a module, reused across calls while its weights are unchanged.

Training calls (gradient enabled or training mode) share tables across the steps of one
call only. Evaluation calls (eval mode, no gradient: planner roll-outs, the model node's
services) keep them between calls under a key that changes whenever the weights may have:
any optimizer step anywhere (a global post-step hook; fused Adam does not bump tensor
version counters), an in-place write to a parameter or buffer (its version counter, e.g.
``load_state_dict`` or a codebook EMA update) or a move to other storage (``data_ptr``).
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator
from typing import Any

import torch
from torch import nn
from torch.optim.optimizer import register_optimizer_step_post_hook

_optimizer_steps = 0


def _count_step(*_: Any) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_step)


def weights_key(module: nn.Module) -> tuple:
    """A key that differs whenever ``module``'s parameters or buffers may have changed."""
    tensors = itertools.chain.from_iterable(
        itertools.chain(m._parameters.values(), m._buffers.values()) for m in module.modules()
    )
    return (
        _optimizer_steps,
        tuple((t.data_ptr(), t._version, t.dtype) for t in tensors if t is not None),
    )


@contextlib.contextmanager
def shared_tables(module: nn.Module, key: tuple | None = None) -> Iterator[None]:
    """Set ``module._cache`` to the dict its forward stores tables in, for the duration.

    ``key``: a :func:`weights_key` already computed for an enclosing module (which covers
    ``module``'s tensors), so that one call computes it once."""
    if module.training or torch.is_grad_enabled():
        module._eval_tables = None
        module._cache = {}
    else:
        key = weights_key(module) if key is None else key
        kept = getattr(module, "_eval_tables", None)
        if kept is None or kept[0] != key:
            kept = (key, {})
            module._eval_tables = kept
        module._cache = kept[1]
    try:
        yield
    finally:
        module._cache = None
