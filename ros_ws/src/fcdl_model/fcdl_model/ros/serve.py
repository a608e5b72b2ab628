"""Validation and evaluation of /predict and /rollout requests, without ROS.

``model_node`` answers its services with these functions, and in-process runs (tests,
benchmarks) call them directly, so both paths compute bit-identical results. Every rejected
request raises :class:`RequestError` whose text names the field.

Checks: sizes against the spec and the declared batch size / horizon, and against the
request limit ``max_rows`` (sample-steps per request, model_node's ``max_request_rows``);
finite states of magnitude at most ``MAX_ABS_STATE`` (noisy one-hots are legitimate: any
moderate value is accepted; larger values overflow the model's float32 arithmetic); finite
actions, categorical action blocks exact one-hots (an in-range class), continuous actions
within their bounds. An answer whose numbers are not all finite is refused
(:class:`RequestError`), never sent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec

#: Default largest number of sample-steps (B x H) one request may carry: the default-size
#: FCDL answers it in ~0.5 s on one core (benchmarks/results/request_limit.json), well under
#: cem_node's 2 s service_timeout, so one request cannot block the model node for long.
MAX_ROWS = 1 << 12
MAX_HORIZON = 64
#: Largest state magnitude accepted: noisy sensors give values of a few hundred at most.
MAX_ABS_STATE = 1e6


class RequestError(ValueError):
    """A malformed request (the message names the problem)."""


class LimitError(RequestError):
    """A request over the node's size limits (the message names the limit)."""


def _floats(
    values: Sequence[float] | np.ndarray, field: str, max_abs: float | None = None
) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float32).ravel()
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise RequestError(f"{field}: non-finite value (NaN/inf) at index {bad}")
    if max_abs is not None and arr.size and float(np.abs(arr).max()) > max_abs:
        bad = int(np.flatnonzero(np.abs(arr) > max_abs)[0])
        raise RequestError(
            f"{field}: value {float(arr[bad]):.3g} at index {bad} exceeds the magnitude limit "
            f"{max_abs:g} (overflows the model)"
        )
    return arr


def check_rows(batch_size: int, horizon: int, max_rows: int = MAX_ROWS) -> None:
    """Raise :class:`LimitError` when ``batch_size`` / ``horizon`` exceed the limits."""
    B, H = int(batch_size), int(horizon)
    if H > MAX_HORIZON:
        raise LimitError(f"horizon: {H} exceeds the limit {MAX_HORIZON}")
    rows = B * H
    if rows > max_rows:
        raise LimitError(
            f"batch_size x horizon = {B} x {H} = {rows} exceeds the limit of {max_rows} "
            "sample-steps per request (model_node max_request_rows)"
        )


def check_finite_answer(values: np.ndarray, what: str) -> None:
    """Raise :class:`RequestError` when a computed answer holds NaN/inf."""
    if not np.all(np.isfinite(values)):
        raise RequestError(f"{what}: the model produced non-finite values for these inputs")


def check_actions(spec: FactoredSpec, actions: np.ndarray, field: str = "actions") -> None:
    """``actions [..., Da]``: categorical blocks exact one-hots, continuous within bounds."""
    for var, sl in zip(spec.action, spec.action_slices()):
        block = actions[..., sl]
        if var.kind == "categorical":
            binary = np.all((block == 0.0) | (block == 1.0))
            if not binary or not np.all(block.sum(-1) == 1.0):
                raise RequestError(
                    f"{field} ({var.name}): not a one-hot over {var.n} classes "
                    "(action class out of range or not a class)"
                )
        else:
            if var.low is not None and np.any(block < np.asarray(var.low) - 1e-4):
                raise RequestError(f"{field} ({var.name}): below the lower bound {var.low}")
            if var.high is not None and np.any(block > np.asarray(var.high) + 1e-4):
                raise RequestError(f"{field} ({var.name}): above the upper bound {var.high}")


def parse_predict(
    spec: FactoredSpec,
    batch_size: int,
    states: Sequence[float],
    actions: Sequence[float],
    max_rows: int = MAX_ROWS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validated ``states [B, Ds]``, ``actions [B, Da]`` of a Predict request."""
    B, Ds, Da = int(batch_size), spec.state_width, spec.action_width
    if B < 1:
        raise RequestError(f"batch_size: {B} must be >= 1")
    check_rows(B, 1, max_rows)
    if len(states) != B * Ds:
        raise RequestError(f"states: {len(states)} floats, expected batch_size x {Ds} = {B * Ds}")
    if len(actions) != B * Da:
        raise RequestError(
            f"actions: {len(actions)} floats, expected batch_size x {Da} = {B * Da}"
        )
    s = _floats(states, "states", MAX_ABS_STATE).reshape(B, Ds)
    a = _floats(actions, "actions").reshape(B, Da)
    check_actions(spec, a)
    return torch.from_numpy(s.copy()), torch.from_numpy(a.copy())


def parse_rollout(
    spec: FactoredSpec,
    batch_size: int,
    horizon: int,
    states: Sequence[float],
    actions: Sequence[float],
    max_rows: int = MAX_ROWS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validated ``states [1|B, Ds]``, ``actions [B, H, Da]`` of a Rollout request."""
    B, H, Ds, Da = int(batch_size), int(horizon), spec.state_width, spec.action_width
    if B < 1:
        raise RequestError(f"batch_size: {B} must be >= 1")
    if H < 1:
        raise RequestError(f"horizon: {H} must be >= 1")
    check_rows(B, H, max_rows)
    if len(states) not in (Ds, B * Ds):
        raise RequestError(
            f"states: {len(states)} floats, expected {Ds} (one shared state) or "
            f"batch_size x {Ds} = {B * Ds}"
        )
    if len(actions) != B * H * Da:
        raise RequestError(
            f"actions: {len(actions)} floats, expected batch_size x horizon x {Da} = {B * H * Da}"
        )
    s = _floats(states, "states", MAX_ABS_STATE).reshape(-1, Ds)
    a = _floats(actions, "actions").reshape(B, H, Da)
    check_actions(spec, a)
    return torch.from_numpy(s.copy()), torch.from_numpy(a.copy())


@dataclass
class PredictAnswer:
    """Flat arrays of a Predict response."""

    param_width: int
    params: np.ndarray  # float32 [B * P]
    mode: np.ndarray  # float32 [B * Ds]
    codes: np.ndarray  # int32 [B]
    adjacency: np.ndarray  # bool [B * N * (N+M)]


@dataclass
class RolloutAnswer:
    """Flat arrays of a Rollout response (codes/adjacency empty unless requested)."""

    states: np.ndarray  # float32 [B * H * Ds]
    codes: np.ndarray  # int32 [B * H] or empty
    adjacency: np.ndarray  # bool [B * H * N * (N+M)] or empty


def _codes(codes: torch.Tensor | None, shape: tuple[int, ...]) -> np.ndarray:
    if codes is None:
        return np.full(shape, -1, dtype=np.int32).ravel()
    return codes.detach().cpu().numpy().astype(np.int32).ravel()


def predict(model, states: torch.Tensor, actions: torch.Tensor) -> PredictAnswer:
    """Answer a validated Predict request with a ``DynamicsModel``."""
    dev = model.device
    pred = model.predict(states.to(dev), actions.to(dev))
    params = pred.flat_params().detach().cpu().numpy().astype(np.float32)
    check_finite_answer(params, "params")
    B = states.shape[0]
    adj = pred.adjacency
    if adj is None:
        _, adj = model.local_graph(states.to(dev), actions.to(dev))
    return PredictAnswer(
        param_width=int(params.shape[1]),
        params=params.ravel(),
        mode=pred.mode().detach().cpu().numpy().astype(np.float32).ravel(),
        codes=_codes(pred.codes, (B,)),
        adjacency=adj.detach().cpu().numpy().astype(bool).ravel(),
    )


def rollout(
    model, states: torch.Tensor, actions: torch.Tensor, return_graphs: bool = False
) -> RolloutAnswer:
    """Answer a validated Rollout request with a ``DynamicsModel``."""
    dev = model.device
    res = model.rollout(states.to(dev), actions.to(dev), return_graphs=return_graphs)
    out = res.states.detach().cpu().numpy().astype(np.float32).ravel()
    check_finite_answer(out, "states")
    if not return_graphs:
        return RolloutAnswer(out, np.zeros(0, np.int32), np.zeros(0, bool))
    B, H = actions.shape[:2]
    adj = res.adjacency
    adj_np = (
        adj.detach().cpu().numpy().astype(bool).ravel()
        if adj is not None
        else np.zeros(0, dtype=bool)
    )
    return RolloutAnswer(out, _codes(res.codes, (B, H)), adj_np)
