"""Choosing a regularisation weight without the evaluation's ground truth.

A paired **one-standard-error rule** (after Hastie, Tibshirani & Friedman, *The Elements of
Statistical Learning*, §7.10): every candidate value of a regularisation weight is trained on
the same seeds (a seed fixes the data, its held-out split and the initialisation); the value
with the lowest mean held-out loss is the best; each candidate's per-seed excess loss over the
best, ``d_s = loss(value, s) - loss(best, s)``, has a mean and a standard error (sample std /
√n); the choice is the *most regularised* candidate whose mean excess is at most its standard
error, i.e. not measurably worse than the best. Pairing by seed removes the seed-to-seed
spread of the held-out loss (different data), which is far larger than the differences between
candidates. The held-out loss is something every user has (a split of their own training
data); the true causal graph is not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class OneSEChoice:
    """Result of :func:`one_se_choice`."""

    chosen: float  # the most regularised value not measurably worse than the best
    best: float  # the value with the lowest mean held-out loss
    means: dict[float, float]  # mean held-out loss per value
    excess: dict[float, tuple[float, float]]  # (mean excess over the best, its standard error)


def one_se_choice(losses: Mapping[float, Mapping[int, float]]) -> OneSEChoice:
    """The paired one-SE choice over ``{value: {seed: held-out loss}}``; larger values are
    more regularised. Every candidate needs the same seeds, at least two, and finite losses."""
    if not losses:
        raise ValueError("no candidates")
    seeds = {frozenset(per_seed) for per_seed in losses.values()}
    if len(seeds) != 1:
        raise ValueError("every candidate needs the same seeds (the rule pairs them)")
    common = sorted(next(iter(seeds)))
    if len(common) < 2:
        raise ValueError(f"{len(common)} seed(s); the rule needs at least 2")
    for value, per_seed in losses.items():
        if not all(math.isfinite(float(x)) for x in per_seed.values()):
            raise ValueError(f"candidate {value}: non-finite held-out loss {dict(per_seed)}")
    means = {float(v): sum(float(x) for x in ps.values()) / len(ps) for v, ps in losses.items()}
    best = min(means, key=lambda v: (means[v], v))
    excess: dict[float, tuple[float, float]] = {}
    for value, per_seed in losses.items():
        d = [float(per_seed[s]) - float(losses[best][s]) for s in common]
        m = sum(d) / len(d)
        var = sum((x - m) ** 2 for x in d) / (len(d) - 1)
        excess[float(value)] = (m, math.sqrt(var / len(d)))
    chosen = max(v for v, (m, se) in excess.items() if m <= se)
    return OneSEChoice(chosen=chosen, best=best, means=means, excess=excess)
