"""GRADER baseline: chi-square test, discovery on the toy dynamics, graph use."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fcdl_model import ConfigError, build_model
from fcdl_model.models.grader import chi_square_p_value, discover_edges
from fcdl_sim.chemical import chemical_spec
from test_models_toydata import SMALL, A, C, N, mixed_spec, toy_spec, toy_step

torch.set_num_threads(1)


def _labels(table: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    x, y = [], []
    for i, row in enumerate(table):
        for j, count in enumerate(row):
            x += [i] * count
            y += [j] * count
    return np.array(x), np.array(y)


def test_chi_square_p_value_matches_reference_values() -> None:
    # Pearson's statistic without continuity correction: 0.7937 (dof 1), 8.5126 (dof 2)
    assert chi_square_p_value(*_labels([[10, 20], [30, 40]])) == pytest.approx(0.372998, 1e-5)
    assert chi_square_p_value(*_labels([[12, 5, 9], [7, 14, 3]])) == pytest.approx(0.0141749, 1e-5)
    assert chi_square_p_value(np.zeros(10), np.arange(10)) == 1.0  # a constant variable


def test_discovery_finds_the_toy_parents() -> None:
    """x_j' = x_j + [a = j] + [x_{j-1} = 2]: the action and x_{j-1} are found, no other
    earlier variable is."""
    gen = torch.Generator().manual_seed(0)
    s = torch.randint(0, C, (4000, N), generator=gen)
    a = torch.randint(0, A, (4000,), generator=gen)
    s2 = toy_step(s, a)
    found = discover_edges(s.numpy(), a[:, None].numpy(), s2.numpy(), [C] * N, 0.01)
    for j in range(N):
        assert found[j, N], f"action -> x{j} missed"
        for i in range(j):
            assert found[j, i] == (i == j - 1), (j, i)
        assert not found[j, j:N].any()  # self and later variables are never tested


def test_graph_masks_predictions_and_needs_categorical_specs() -> None:
    model = build_model("grader", toy_spec(), SMALL["grader"], seed=0)
    with torch.no_grad():
        model.edges[3, 0] = False
    s = torch.nn.functional.one_hot(torch.randint(0, C, (8, N)), C).float().reshape(8, -1)
    a = torch.nn.functional.one_hot(torch.randint(0, A, (8,)), A).float()
    other = s.clone()
    other[:, 0:3] = other[:, 0:3].roll(1, dims=1)  # x0 changes class
    assert torch.equal(model.predict(s, a).params[3][0], model.predict(other, a).params[3][0])
    assert not model.local_graph(s, a)[1][:, 3, 0].any()
    with pytest.raises(ConfigError, match="all-categorical"):
        build_model("grader", mixed_spec())
    with pytest.raises(ConfigError, match="p_value"):
        build_model("grader", chemical_spec(), {"p_value": 1.5})
