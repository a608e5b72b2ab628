"""Tasks of the Chemical environment: reset distributions, targets, match sets, reward.

* ``train``: root ~ U{0..4}; nodes 1..9 by ancestral sampling through the mechanisms (under the
  rule and the root's context); target = initial colours after 10 random interventions on nodes
  1..9 (each propagated as in a step). Match set = all nodes; no noisy nodes.
* ``test1/2/3`` (n = 2/4/6 noisy nodes 1..n): root = 0, nodes 1..9 ~ U{0..4} independently;
  target keeps some nodes and shifts the others by +1 mod 5 (:func:`changed_nodes`);
  match set = {0} U {n+1..9}.

Custom noise (``noisy_nodes=`` of the envs) follows the paper's rule for the chosen nodes:
noisy nodes are never scored, so the match set is every node that is not noisy (the target
table of the task is unchanged). A choice that leaves no node to score is refused.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .constants import (
    NUM_COLORS,
    NUM_NODES,
    NUM_TARGET_INTERVENTIONS,
    check_rule,
    check_task,
)
from .dynamics import NUM_UNIFORMS, transition
from .mechanisms import Mechanisms
from .noise import noisy_nodes_mask

_NUM_NOISY = {"train": 0, "test1": 2, "test2": 4, "test3": 6}
# full_chain: the last node whose target equals its initial colour (hard-coded in the source)
_CHAIN_LAST_KEPT = {"test1": 5, "test2": 6, "test3": 7}


def default_noisy_nodes(task: str) -> tuple[int, ...]:
    """Noisy nodes of a task: () for train, (1..n) for test1/2/3 with n = 2/4/6."""
    return tuple(range(1, _NUM_NOISY[check_task(task)] + 1))


def match_set(task: str, noisy_nodes: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
    """Bool ``[10]``: nodes that count for reward/success — every node that is not noisy.

    ``noisy_nodes=None``: the task's own noisy nodes (all nodes for train, {0} U {n+1..9} for
    test1/2/3). Given noisy nodes (indices or a bool mask ``[10]``): their complement, for any
    task. Raises ``ValueError`` when every node is noisy (nothing left to score).
    """
    task = check_task(task)
    nodes = default_noisy_nodes(task) if noisy_nodes is None else noisy_nodes
    m = ~noisy_nodes_mask(nodes)
    if not m.any():
        raise ValueError(
            f"noisy_nodes {sorted(int(i) for i in np.flatnonzero(~m))} leave no node to score "
            "(the match set would be empty)"
        )
    return m


def changed_nodes(rule: str, task: str) -> np.ndarray:
    """Bool ``[10]``: test-task nodes whose target is ``(c_i + 1) mod 5`` (others keep c_i)."""
    rule, task = check_rule(rule), check_task(task)
    if task == "train":
        raise ValueError("task 'train' has sampled targets, not a change table")
    first = _NUM_NOISY[task] + 1 if rule == "full_fork" else _CHAIN_LAST_KEPT[task] + 1
    out = np.zeros(NUM_NODES, dtype=bool)
    out[first:] = True
    return out


def test_target(initial: np.ndarray, rule: str, task: str) -> np.ndarray:
    """Target colours ``[B, 10]`` of a test task for initial colours ``[B, 10]``."""
    initial = np.asarray(initial, dtype=np.int64)
    return np.where(changed_nodes(rule, task), (initial + 1) % NUM_COLORS, initial)


def sample_reset(
    rngs: Sequence[np.random.Generator], mechanisms: Mechanisms, rule: str, task: str
) -> tuple[np.ndarray, np.ndarray]:
    """Initial colours and targets ``(int64 [E, 10], int64 [E, 10])``, one Generator per env.

    Draws per env (in this order) — train: ``integers(5)`` root, ``random(9)`` ancestral
    sampling, ``integers(1, 10, 10)`` target nodes, ``integers(0, 5, 10)`` target colours,
    ``random((10, 9))`` target propagation; test: ``integers(0, 5, 9)`` nodes 1..9.
    """
    rule, task = check_rule(rule), check_task(task)
    e = len(rngs)
    if task != "train":
        colors = np.zeros((e, NUM_NODES), dtype=np.int64)
        for i, g in enumerate(rngs):
            colors[i, 1:] = g.integers(0, NUM_COLORS, NUM_NODES - 1)
        return colors, test_target(colors, rule, task)
    k = NUM_TARGET_INTERVENTIONS
    root = np.empty(e, dtype=np.int64)
    u0 = np.empty((e, NUM_UNIFORMS))
    t_nodes = np.empty((e, k), dtype=np.int64)
    t_colors = np.empty((e, k), dtype=np.int64)
    t_u = np.empty((e, k, NUM_UNIFORMS))
    for i, g in enumerate(rngs):
        root[i] = g.integers(0, NUM_COLORS)
        u0[i] = g.random(NUM_UNIFORMS)
        t_nodes[i] = g.integers(1, NUM_NODES, k)
        t_colors[i] = g.integers(0, NUM_COLORS, k)
        t_u[i] = g.random((k, NUM_UNIFORMS))
    # Ancestral sampling == intervening on the root with its colour (every node downstream of
    # the root is resampled in order, with the rule's mechanism parents for the root's context).
    zeros = np.zeros((e, NUM_NODES), dtype=np.int64)
    colors = transition(zeros, root, mechanisms, rule, u0).next_colors
    goal = colors.copy()
    for t in range(k):
        goal = transition(
            goal, t_nodes[:, t] * NUM_COLORS + t_colors[:, t], mechanisms, rule, t_u[:, t]
        ).next_colors
    return colors, goal


def reward_and_match(
    colors: np.ndarray, goal: np.ndarray, match_mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense reward, per-node match and success for ``colors``/``goal`` ``[..., 10]``.

    ``match = colors == goal`` (all nodes); ``reward = mean(match over the match set)``;
    ``success = all(match over the match set)``. Returns (float32 [...], bool [..., 10],
    bool [...]).
    """
    match = np.asarray(colors) == np.asarray(goal)
    match_mask = np.asarray(match_mask, dtype=bool)
    hits = (match & match_mask).sum(axis=-1)
    n = int(match_mask.sum())
    reward = (hits / n).astype(np.float32)
    return reward, match, hits == n
