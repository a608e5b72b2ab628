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
    """x_j' = x_j + [a = j] + [x_{j-1} = 2]: the action and x_{j-1} are found and no other
    variable, earlier or later (every pair is tested in both directions)."""
    gen = torch.Generator().manual_seed(0)
    s = torch.randint(0, C, (4000, N), generator=gen)
    a = torch.randint(0, A, (4000,), generator=gen)
    s2 = toy_step(s, a)
    found = discover_edges(s.numpy(), a[:, None].numpy(), s2.numpy(), [C] * N, 0.01)
    for j in range(N):
        assert found[j, N], f"action -> x{j} missed"
        for i in range(N):
            assert found[j, i] == (i == j - 1), (j, i)


def test_discovery_recovers_a_planted_graph_without_the_order() -> None:
    """Planted graph against the index order (x3 -> x0, x2 -> x1, x0 -> x2), plus x4: an
    independent variable (redrawn every step, no children): every planted edge is found,
    no edge leaves x4, and nothing else is reported. The level is 0.001 here (GRADER: 0.01)
    so that the 25 tests of independent pairs have a ~2% chance of a false positive."""
    rng = np.random.default_rng(0)
    T, n = 6000, 3
    s = rng.integers(0, n, (T, 5))
    a = rng.integers(0, 3, (T, 1))  # the action bumps x0, x1 or x2
    s2 = s.copy()
    s2[:, 0] = (s[:, 0] + (s[:, 3] == 2) + (a[:, 0] == 0)) % n
    s2[:, 1] = (s[:, 1] + (s[:, 2] == 1) + (a[:, 0] == 1)) % n
    s2[:, 2] = (s[:, 2] + (s[:, 0] == 0) + (a[:, 0] == 2)) % n
    s2[:, 4] = rng.integers(0, n, T)
    found = discover_edges(s, a, s2, [n] * 5, 1e-3)
    planted = {(0, 3), (1, 2), (2, 0)} | {(j, 5) for j in range(3)}
    assert {(j, i) for j, i in planted if found[j, i]} == planted
    assert not found[:, 4].any()  # nothing from the independent variable
    extra = {(int(j), int(i)) for j, i in zip(*np.nonzero(found))} - planted
    assert not {e for e in extra if e[0] != 4}, extra  # no false edge into x0..x3


def test_a_later_discovery_tests_only_the_edges_not_yet_known() -> None:
    """``known`` entries are not tested (False in the result), every other entry is as
    without it; so the model's graph, known | found, is what a test of every entry gives."""
    gen = torch.Generator().manual_seed(0)
    s = torch.randint(0, C, (4000, N), generator=gen)
    a = torch.randint(0, A, (4000,), generator=gen)
    args = (s.numpy(), a[:, None].numpy(), toy_step(s, a).numpy(), [C] * N, 0.01)
    full = discover_edges(*args)
    known = np.zeros_like(full)
    known[1, 0] = known[2, 3] = known[0, N] = True  # two found edges and one not found
    part = discover_edges(*args, known=known)
    assert not (part & known).any()
    assert np.array_equal(part | known, full | known)


def test_gradients_reach_every_parameter_and_the_graph_sets_the_parents() -> None:
    from test_models_toydata import toy_batch

    model = build_model("grader", toy_spec(), SMALL["grader"], seed=0)
    model.loss(toy_batch(32, 3, torch.Generator().manual_seed(0)))[0].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing
    with torch.no_grad():
        model.edges.zero_()
        model.edges[:, :N] = torch.eye(N, dtype=torch.bool)
    idx, all_valid, valid, steps = model._parents()
    assert steps == 0 and not valid.any()  # only self edges: no GRU steps
    with torch.no_grad():
        model.edges[0, 1:3] = True  # node 0: two parents, node 1: one, the rest none
        model.edges[1, 2] = True
    idx, all_valid, valid, steps = model._parents()
    assert steps == 2 and all_valid == valid.all(0).tolist() == [False, False]
    assert valid[:2].tolist() == [[True, True], [True, False]]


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


def _loss_and_grads(model: torch.nn.Module, batch) -> tuple[float, list[torch.Tensor]]:  # noqa: ANN001
    model.zero_grad()
    model._gen = None  # the same sampling noise for every call
    loss, _ = model.loss(batch)
    loss.backward()
    return float(loss.detach()), [p.grad.clone() for p in model.parameters()]


def _double_batch(batch):  # noqa: ANN001, ANN202
    from fcdl_model import SequenceBatch

    return SequenceBatch(batch.state.double(), batch.actions.double(), batch.next_states.double())


def test_table_path_equals_dense_path_with_rollout_gradients(monkeypatch) -> None:  # noqa: ANN001
    """One-hot lookups of embeddings and input gates (with the zero-valued Jacobian terms
    for the straight-through samples of steps 2-3) give the dense GRUs' loss, every
    parameter gradient and the evaluation roll-out; without the Jacobian terms the
    gradients differ (so the terms matter)."""
    from fcdl_model.models import grader
    from test_models_toydata import toy_batch

    model = build_model("grader", toy_spec(), SMALL["grader"], seed=0).double()
    with torch.no_grad():  # a sparse graph: nodes with 0, 1 and several parents
        model.edges[1, 3:N] = False
        model.edges[2] = torch.eye(N + 1, dtype=torch.bool)[2]
    batch = _double_batch(toy_batch(8, 3, torch.Generator().manual_seed(0)))
    s, acts = batch.state, batch.actions
    table = _loss_and_grads(model, batch)
    table_roll = model.rollout(s, acts).states
    monkeypatch.setattr(grader, "exact_one_hot", lambda x: False)
    model.rollout_memo = None
    dense = _loss_and_grads(model, batch)
    assert torch.allclose(model.rollout(s, acts).states, table_roll)
    assert table[0] == pytest.approx(dense[0], abs=1e-12)
    for g1, g2 in zip(table[1], dense[1]):
        assert torch.allclose(g1, g2, atol=1e-12)
    monkeypatch.undo()
    real = model._tables

    def no_jacobian() -> dict:
        t = dict(real())
        for key in ("emb_jac", "gate_jac", "hidden_jac"):
            t[key] = t[key] * 0
        return t

    monkeypatch.setattr(model, "_tables", no_jacobian)
    wrong = _loss_and_grads(model, batch)
    assert wrong[0] == pytest.approx(dense[0], abs=1e-12)  # the terms are zero-valued
    assert not all(torch.allclose(g1, g2) for g1, g2 in zip(wrong[1], dense[1]))


def test_graph_counts_split_edges_into_missing_and_extra(repo_module) -> None:  # noqa: ANN001
    mod = repo_module("scripts/grader_discovery.py")
    true = np.array([[1, 0, 1], [1, 1, 1]], dtype=bool)  # N = 2 states, 1 action
    found = np.array([[1, 1, 0], [1, 1, 1]], dtype=bool)
    assert mod.graph_counts(found, true) == {"edges": 5, "missing": 1, "extra": 1,
                                             "max_parents": 2}  # fmt: skip


def test_docs_grader_discovery_table_equals_its_record(repo_module) -> None:  # noqa: ANN001
    import json

    from fcdl_planner import report

    mod = repo_module("scripts/grader_discovery.py")
    built = mod.markdown(json.loads(mod.RECORD.read_text()))
    doc = (mod.ROOT / "docs" / "results.md").read_text()
    assert report.current_section(doc, mod.SECTION) == built, (
        "docs/results.md is stale: run `python scripts/grader_discovery.py --tables-only "
        "--out docs/results.md`"
    )
