"""Vectorised Chemical environment: E env copies stepped in one numpy call.

Every copy owns its numpy Generator (reset sampling, targets, transition uniforms, sensor
noise). The batched math is shared, so a batch of E copies gives bit-identical trajectories to
E single envs seeded alike: :class:`~fcdl_sim.chemical.env.ChemicalEnv` is the E = 1 case of
this class. No auto-reset: all episodes last ``max_steps`` steps and the caller resets.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from ..spec import FactoredSpec
from .constants import (
    EPISODE_LENGTH,
    NUM_ACTIONS,
    NUM_COLORS,
    NUM_NODES,
    check_actions,
    check_rule,
    check_task,
)
from .dynamics import draw_uniforms, transition
from .factored import chemical_spec
from .ground_truth import graph_tables
from .mechanisms import Mechanisms
from .noise import noisy_nodes_mask, noisy_one_hot
from .tasks import default_noisy_nodes, match_set, reward_and_match, sample_reset

MechanismsArg = Mechanisms | str | os.PathLike | None
OBS_BOUND_SIGMAS = 100.0
INFO_KEYS = (
    "colors",
    "local_graph",
    "mechanism_mask",
    "match",
    "success",
    "local_context",
    "transition_local_context",
    "intervened_node",
    "resampled",
    "step",
)


def resolve_mechanisms(mechanisms: MechanismsArg, mechanism_seed: int | None) -> Mechanisms:
    """A :class:`Mechanisms` object, a path to a saved ``.npz``, or networks from a seed.

    With neither given, seed 0 is used. Giving both is an error.
    """
    if mechanisms is not None and mechanism_seed is not None:
        raise ValueError("give either mechanisms= or mechanism_seed=, not both")
    if isinstance(mechanisms, Mechanisms):
        return mechanisms
    if isinstance(mechanisms, (str, os.PathLike)):
        return Mechanisms.load(mechanisms)
    if mechanisms is not None:
        raise ValueError(
            f"mechanisms must be a Mechanisms object or a path, got {type(mechanisms).__name__}"
        )
    return Mechanisms.from_seed(0 if mechanism_seed is None else int(mechanism_seed))


def observation_space(noisy: bool, noise_scale: float = 100.0) -> spaces.Dict:
    """Observation space of one env: ``state`` float32 [10, 5], ``goal`` int64 [10].

    Clean states lie in [0, 1]. Noisy nodes hold N(0, sigma^2) values, so with noisy nodes the
    Box is ``[-B, B]`` with ``B = max(1, 100 * sigma)`` (a 100-sigma draw never happens).
    """
    bound = max(1.0, OBS_BOUND_SIGMAS * float(noise_scale))
    low, high = (-bound, bound) if noisy else (0.0, 1.0)
    return spaces.Dict(
        {
            "state": spaces.Box(low, high, shape=(NUM_NODES, NUM_COLORS), dtype=np.float32),
            "goal": spaces.MultiDiscrete(np.full(NUM_NODES, NUM_COLORS), dtype=np.int64),
        }
    )


class ChemicalVecEnv:
    """``num_envs`` Chemical envs sharing one set of mechanism networks.

    ``reset(seed=int | list[int] | None) -> (obs, info)``;
    ``step(actions int [E]) -> (obs, reward [E], terminated [E], truncated [E], info)``;
    ``obs = {"state": float32 [E, 10, 5], "goal": int64 [E, 10]}``; ``info`` holds batched
    arrays (keys :data:`INFO_KEYS`). ``reset(seed=s)`` seeds copy i with ``s + i``.
    """

    def __init__(
        self,
        num_envs: int,
        rule: str = "full_fork",
        task: str = "train",
        noise_scale: float = 100.0,
        noisy_nodes: Sequence[int] | None = None,
        mechanisms: MechanismsArg = None,
        mechanism_seed: int | None = None,
        max_steps: int = EPISODE_LENGTH,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs!r}")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        if not np.isfinite(noise_scale) or noise_scale < 0:
            raise ValueError(f"noise_scale must be finite and >= 0, got {noise_scale!r}")
        self.num_envs = int(num_envs)
        self.rule = check_rule(rule)
        self.task = check_task(task)
        self.noise_scale = float(noise_scale)
        self.max_steps = int(max_steps)
        self.mechanisms = resolve_mechanisms(mechanisms, mechanism_seed)
        nodes = default_noisy_nodes(self.task) if noisy_nodes is None else noisy_nodes
        self.noisy_mask = noisy_nodes_mask(nodes)
        self.noisy_nodes = tuple(int(i) for i in np.flatnonzero(self.noisy_mask))
        self.match_mask = match_set(self.task, self.noisy_mask)
        self.spec_factored: FactoredSpec = chemical_spec(self.task)
        self.single_observation_space = observation_space(
            len(self.noisy_nodes) > 0, self.noise_scale
        )
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.action_space = spaces.MultiDiscrete(np.full(self.num_envs, NUM_ACTIONS))
        self._graph_table, self._mask_table = graph_tables(self.rule)
        self.rngs: list[np.random.Generator] | None = None
        self.colors = np.zeros((self.num_envs, NUM_NODES), dtype=np.int64)
        self.goal = np.zeros((self.num_envs, NUM_NODES), dtype=np.int64)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = True

    # ------------------------------------------------------------------ api
    def reset(
        self, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reset all copies. ``seed``: int (copy i gets ``seed + i``), E ints, or None (keep
        the generators; fresh OS entropy if never seeded)."""
        if options:
            raise ValueError(f"ChemicalVecEnv.reset takes no options, got {options!r}")
        if seed is not None:
            seeds = self._seeds(seed)
            rngs = [np.random.default_rng(s) for s in seeds]
        elif self.rngs is None:
            rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        else:
            rngs = self.rngs
        return self.reset_with_rngs(rngs)

    def reset_with_rngs(
        self, rngs: Sequence[np.random.Generator]
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Reset all copies using the given Generators (one per copy; kept for later steps)."""
        rngs = list(rngs)
        if len(rngs) != self.num_envs or not all(isinstance(g, np.random.Generator) for g in rngs):
            raise ValueError(f"need {self.num_envs} numpy Generators")
        self.rngs = rngs
        self.colors, self.goal = sample_reset(rngs, self.mechanisms, self.rule, self.task)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = False
        e = self.num_envs
        local = self.colors[:, 0] == 0
        info = self._info(
            graph=np.zeros((e, NUM_NODES, NUM_NODES + 1), dtype=bool),
            mech=np.zeros((e, NUM_NODES, NUM_NODES + 1), dtype=bool),
            transition_local=local,
            node=np.full(e, -1, dtype=np.int64),
            resampled=np.zeros((e, NUM_NODES), dtype=bool),
        )
        return self._observe(), info

    def step(
        self, actions: Any
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Step every copy with ``actions`` (int ``[E]`` in 0..49)."""
        if self._needs_reset or self.rngs is None:
            raise RuntimeError("ChemicalVecEnv.step called before reset() or after truncation")
        actions = check_actions(actions, (self.num_envs,))
        uniforms = draw_uniforms(self.rngs, self.num_envs)
        tr = transition(self.colors, actions, self.mechanisms, self.rule, uniforms)
        self.colors = tr.next_colors
        self.steps = self.steps + 1
        truncated = self.steps >= self.max_steps
        self._needs_reset = bool(truncated.any())
        key = (tr.local.astype(np.intp), tr.node)
        info = self._info(
            graph=self._graph_table[key],
            mech=self._mask_table[key],
            transition_local=tr.local,
            node=tr.node,
            resampled=tr.resampled,
        )
        obs = self._observe()
        reward = self._reward
        terminated = np.zeros(self.num_envs, dtype=bool)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Nothing to release (kept for Gymnasium-like symmetry)."""

    # ------------------------------------------------------------------ helpers
    def _seeds(self, seed: int | Sequence[int]) -> list[int]:
        if isinstance(seed, (int, np.integer)):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = [int(s) for s in seed]
        if len(seeds) != self.num_envs:
            raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
        return seeds

    def _observe(self) -> dict[str, np.ndarray]:
        state = noisy_one_hot(self.colors, self.noisy_mask, self.noise_scale, self.rngs)
        return {"state": state, "goal": self.goal.copy()}

    def _info(
        self,
        graph: np.ndarray,
        mech: np.ndarray,
        transition_local: np.ndarray,
        node: np.ndarray,
        resampled: np.ndarray,
    ) -> dict[str, np.ndarray]:
        reward, match, success = reward_and_match(self.colors, self.goal, self.match_mask)
        self._reward = reward
        return {
            "colors": self.colors.copy(),
            "local_graph": graph,
            "mechanism_mask": mech,
            "match": match,
            "success": success,
            "local_context": self.colors[:, 0] == 0,
            "transition_local_context": np.asarray(transition_local, dtype=bool),
            "intervened_node": node,
            "resampled": resampled,
            "step": self.steps.copy(),
        }
