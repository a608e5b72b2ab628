"""Magnetic glue shared by the offline trainer and the MBRL loop: random-policy data of a
task, one-step prediction errors, and every Magnetic model metric of one evaluation (SHD by
event, prediction errors on the train and test tasks, code usage, the graphs used per event).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from . import metrics as M
from .replay import EpisodeReplayBuffer


def make_magnetic_env(task: str, backend: str) -> Any:
    """A Magnetic Gymnasium env (``fcdl_sim/Magnetic-v0``) of ``task`` on ``backend``."""
    import fcdl_sim

    return fcdl_sim.make("magnetic", task=task, backend=backend)


def collect_magnetic(
    task: str, backend: str, transitions: int, rng: np.random.Generator
) -> tuple[Any, dict[str, np.ndarray | None]]:
    """Random-policy episodes of a Magnetic task covering ``transitions`` steps: (spec, data)."""
    from .data import collect_random_episodes

    env = make_magnetic_env(task, backend)
    try:
        spec = env.unwrapped.spec_factored
        n_eps = math.ceil(transitions / env.unwrapped.horizon)
        data = collect_random_episodes(env, n_eps, rng, spec=spec)
    finally:
        env.close()
    return spec, data


def _subset(trans: Any, keep: np.ndarray) -> Any:
    """Rows ``keep`` (bool ``[B]``) of a :class:`~fcdl_model.replay.TransitionBatch`."""
    idx = torch.as_tensor(np.flatnonzero(keep), device=trans.state.device)
    return type(trans)(
        state=trans.state[idx],
        action=trans.action[idx],
        next_state=trans.next_state[idx],
        local_graph=None if trans.local_graph is None else trans.local_graph[keep],
        local_context=None if trans.local_context is None else trans.local_context[keep],
        index=trans.index[keep],
    )


def prediction_errors(model: Any, trans: Any, spec: Any) -> dict[str, Any]:
    """One-step prediction MSE (most likely next state) over the continuous dims: ``mse``
    (all of them), ``mse_per_variable`` (name -> MSE over its dims), ``accuracy`` of the
    categorical variables, and the same ``mse`` split by the start state's event (``local`` /
    ``global``: Magnetic magnetic / non-magnetic)."""
    with M.eval_mode(model):
        pred = M._np(model.predict(trans.state, trans.action).mode())
    true = M._np(trans.next_state)
    err2 = (pred - true) ** 2
    out: dict[str, Any] = {"n": int(len(true)), "mse_per_variable": {}}
    cont = []
    for var, sl in zip(spec.state, spec.state_slices()):
        if var.kind == "continuous":
            cont.extend(range(sl.start, sl.stop))
            out["mse_per_variable"][var.name] = float(err2[:, sl].mean())
    out["mse"] = float(err2[:, cont].mean()) if cont else None
    cat = M.categorical_indices(pred, spec) == M.categorical_indices(true, spec)
    out["accuracy"] = float(cat.mean()) if cat.size else None
    ctx = trans.local_context
    if ctx is not None and cont:
        for name, keep in (("local", ctx), ("global", ~ctx)):
            out[f"mse_{name}"] = float(err2[keep][:, cont].mean()) if keep.any() else None
    return out


def evaluate_magnetic(
    model: Any,
    buffer: EpisodeReplayBuffer,
    test_buffer: EpisodeReplayBuffer,
    cfg: Mapping[str, Any],
    seed: int,
    with_graphs: bool = True,
) -> dict[str, Any]:
    """All Magnetic metrics of one evaluation (fixed eval RNG, see the module docstring).

    ``shd`` is :func:`fcdl_model.metrics.graph_metrics` on transitions of both splits
    (``local`` = magnetic event, ``global`` = non-magnetic); ``shd_event`` repeats its
    ``all`` variant (every entry of the 5 x 6 graph; the self edges are on in both the truth
    and every model, so this is the off-diagonal SHD, action column included) by event.
    """
    ev = cfg["eval"]
    spec = buffer.spec
    rng = np.random.default_rng([seed, 2])
    out: dict[str, Any] = {}
    out["id"] = M.id_metrics(model, buffer, ev["id_batch"], ev["n_step"], "eval", rng)
    trans = buffer.sample_transitions(ev["shd_batch"], local_context_only=False, rng=rng)
    out["shd"] = shd = M.graph_metrics(model, trans, spec)
    out["shd_event"] = {
        "magnetic": shd["all"]["local"],
        "non_magnetic": shd["all"]["global"],
        "n_magnetic": shd["all"]["n_local"],
        "n": shd["n"],
    }
    held_out = buffer.sample_transitions(
        ev["shd_batch"], local_context_only=False, split="eval", rng=rng
    )
    out["train_task"] = prediction_errors(model, held_out, spec)
    test = test_buffer.sample_transitions(ev["shd_batch"], local_context_only=False, rng=rng)
    out["test_task"] = {
        "one_step": prediction_errors(model, test, spec),
        "multi_step": M.id_metrics(model, test_buffer, ev["id_batch"], ev["n_step"], "all", rng),
        "shd": M.graph_metrics(model, test, spec),
    }
    ctx = trans.local_context
    groups = {"magnetic": _subset(trans, ctx), "non-magnetic": _subset(trans, ~ctx), "test": test}
    id_batch = buffer.sample_sequences(ev["id_batch"], 1, "eval", rng=rng)
    usage_id = M.code_usage(model, id_batch.state, id_batch.actions[:, 0])
    if usage_id is None:
        out["code_usage"] = None
    else:
        usage: dict[str, Any] = {"id": usage_id.tolist()}
        for name, g in groups.items():
            if len(g.index):
                usage[name] = M.code_usage(model, g.state, g.action).tolist()
        out["code_usage"] = usage
    if with_graphs:
        graphs = M.code_graphs(model)
        out["code_graphs"] = None if graphs is None else graphs.astype(int).tolist()
        truth, used = {}, {}
        with M.eval_mode(model):
            for name, g in groups.items():
                if not len(g.index):
                    continue
                _, adj = model.local_graph(g.state, g.action)
                used[name] = M._np(adj).astype(float).mean(axis=0)
                if name != "test":
                    truth[name] = g.local_graph.astype(float).mean(axis=0)
        out["_true_graphs"] = {f"true: {k}": v for k, v in truth.items()}
        out["_event_graphs"] = {"truth": truth, "model": used}
    return out
