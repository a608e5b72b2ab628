"""Edge masks: the evaluation threshold (p > 0.5, strict) and its use by FCDL's eval masks."""

from __future__ import annotations

import torch
from fcdl_model import build_model
from fcdl_model.graph import threshold_mask
from fcdl_sim.chemical import chemical_spec

torch.set_num_threads(1)


def test_threshold_mask_is_strictly_above_one_half() -> None:
    logits = torch.tensor([-5.0, -1e-3, 0.0, 1e-3, 5.0])  # sigmoid: ~0, <0.5, 0.5, >0.5, ~1
    assert threshold_mask(logits).tolist() == [0.0, 0.0, 0.0, 1.0, 1.0]
    assert threshold_mask(logits).dtype == logits.dtype


def test_fcdl_eval_masks_follow_decoded_probabilities() -> None:
    """The eval adjacency of every code is exactly ``sigmoid(logits) > 0.5`` of its decoded
    logits; at initialisation some learned edges are below one half and some above, so a wrong
    threshold (e.g. 0) changes the masks."""
    spec = chemical_spec("train")
    model = build_model("fcdl", spec, None, "cpu", 0)
    probs, adjacency = model.code_graphs()
    learned = model.edges.num_learned
    assert learned > 0
    assert bool((probs < 0.5).any()) and bool((probs > 0.5).any())
    model.eval()
    with torch.no_grad():
        masks = model._code_masks()
    assert torch.equal(masks > 0.5, probs > 0.5)
    assert torch.equal(adjacency, probs > 0.5)
    # the eval step uses them: a batch's adjacency is its code's mask
    state = torch.zeros(4, spec.state_width)
    state[:, ::5] = 1.0
    action = torch.zeros(4, spec.action_width)
    action[:, 0] = 1.0
    codes, graphs = model.local_graph(state, action)
    assert torch.equal(graphs, (probs > 0.5)[codes])
