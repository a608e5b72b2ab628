"""Replay buffers filled in one call: from episode arrays or from random-policy episodes.

``make_buffer(spec, episodes)`` wraps :class:`~fcdl_model.replay.EpisodeReplayBuffer` and
``add_episodes``; ``random_buffer(env, num_episodes, seed)`` collects uniform-random episodes
(:func:`fcdl_model.data.collect_random_episodes`) first. The buffer's seed fixes both its
train/eval split and its sampling stream: equal data and equal seed give equal batches.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec

from .replay import EpisodeReplayBuffer

EPISODE_KEYS = ("states", "actions", "local_graphs", "local_context")


def make_buffer(
    spec: FactoredSpec,
    episodes: Mapping[str, Any] | None = None,
    *,
    seed: int | None = None,
    capacity: int = 1_000_000,
    train_fraction: float = 0.9,
    max_sample_time: int | None = 128,
    device: str | torch.device = "cpu",
) -> EpisodeReplayBuffer:
    """A buffer for ``spec``, filled with ``episodes`` when given.

    ``episodes``: the keyword arguments of
    :meth:`~fcdl_model.replay.EpisodeReplayBuffer.add_episodes` — ``states [E, T+1, Ds]``,
    ``actions [E, T, Da]`` (flat encoding) and optionally ``local_graphs [E, T, N, N+M]``,
    ``local_context [E, T+1]`` (what :func:`~fcdl_model.data.collect_random_episodes`
    returns). Unknown keys are refused.
    """
    buffer = EpisodeReplayBuffer(
        spec, capacity, train_fraction, max_sample_time, seed=seed, device=device
    )
    if episodes is not None:
        unknown = sorted(set(episodes) - set(EPISODE_KEYS))
        if unknown:
            raise ValueError(f"episodes: unknown keys {unknown} (known: {list(EPISODE_KEYS)})")
        if "states" not in episodes or "actions" not in episodes:
            raise ValueError("episodes needs 'states' and 'actions'")
        buffer.add_episodes(**episodes)
    return buffer


def random_buffer(
    env: Any, num_episodes: int, seed: int, spec: FactoredSpec | None = None, **kwargs: Any
) -> EpisodeReplayBuffer:
    """Collect ``num_episodes`` uniform-random episodes of ``env`` into a new buffer.

    ``env``: a vectorised env (``fcdl_sim.make_vec``) or a single Gymnasium env (batched as
    one copy). Env resets and actions come from ``numpy.random.default_rng([seed, 1])``; the
    buffer is seeded with ``seed``. ``kwargs`` go to :func:`make_buffer`.
    """
    from fcdl_sim.api import factored_spec

    from .data import collect_random_episodes

    spec = factored_spec(env) if spec is None else spec
    data = collect_random_episodes(env, num_episodes, np.random.default_rng([seed, 1]), spec)
    return make_buffer(spec, data, seed=seed, **kwargs)
