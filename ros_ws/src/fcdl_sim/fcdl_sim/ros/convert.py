"""Conversions between fcdl_msgs messages and the flat numpy encoding of the cores.

Everything here validates what it reads: :class:`MessageError` names the offending field,
so nodes can log and drop malformed messages or answer service requests with
``success = false``.
"""

from __future__ import annotations

import array
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from fcdl_msgs.msg import (
    Action,
    EnvSpec,
    FactoredState,
    LocalCausalGraph,
    VariableSpec,
)

from fcdl_sim.spec import FactoredSpec, Variable


class MessageError(ValueError):
    """A message or request that does not fit the spec (the text names the field)."""


# ----------------------------------------------------------------------------- arrays
_TYPECODES = {np.float32: "f", np.float64: "d", np.int32: "i", np.uint32: "I",
              np.int64: "q", np.uint64: "Q", np.uint8: "B", np.int8: "b"}  # fmt: skip


def as_array(values: Sequence | np.ndarray, dtype: type = np.float32) -> array.array:
    """A numpy-convertible sequence as ``array.array`` (the fast path of rclpy's setters)."""
    out = array.array(_TYPECODES[dtype])
    out.frombytes(np.ascontiguousarray(values, dtype=dtype).tobytes())
    return out


def as_numpy(values: Sequence | np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """A message sequence field (``array.array``, list, ndarray) as a numpy array (copy)."""
    if isinstance(values, array.array) and values.typecode == _TYPECODES.get(dtype):
        return np.frombuffer(values, dtype=dtype).copy()
    return np.asarray(values, dtype=dtype).ravel()


# ----------------------------------------------------------------------------- spec
def variable_to_msg(var: Variable) -> VariableSpec:
    """One :class:`Variable` as a ``VariableSpec`` message."""
    msg = VariableSpec()
    msg.name = var.name
    if var.kind == "categorical":
        msg.kind = VariableSpec.CATEGORICAL
        msg.n = int(var.n)
        msg.dim = 0
    else:
        msg.kind = VariableSpec.CONTINUOUS
        msg.n = 0
        msg.dim = int(var.dim)
        msg.low = [float(x) for x in var.low] if var.low is not None else []
        msg.high = [float(x) for x in var.high] if var.high is not None else []
    return msg


def variable_from_msg(msg: VariableSpec) -> Variable:
    """Inverse of :func:`variable_to_msg`."""
    if msg.kind == VariableSpec.CATEGORICAL:
        return Variable(msg.name, "categorical", n=int(msg.n))
    if msg.kind == VariableSpec.CONTINUOUS:
        low = tuple(float(x) for x in msg.low) if len(msg.low) else None
        high = tuple(float(x) for x in msg.high) if len(msg.high) else None
        return Variable(msg.name, "continuous", dim=int(msg.dim), low=low, high=high)
    raise MessageError(f"variable {msg.name!r}: unknown kind {msg.kind}")


def spec_to_msg(spec: FactoredSpec, goal_width: int, rule: str = "") -> EnvSpec:
    """The ``EnvSpec`` message of a factored spec (header left for the caller)."""
    msg = EnvSpec()
    msg.env = spec.env
    msg.task = spec.task
    msg.rule = rule
    msg.state = [variable_to_msg(v) for v in spec.state]
    msg.action = [variable_to_msg(v) for v in spec.action]
    msg.state_width = spec.state_width
    msg.action_width = spec.action_width
    msg.goal_width = int(goal_width)
    graph = spec.global_graph_array()
    msg.global_graph = [] if graph is None else [bool(x) for x in graph.reshape(-1)]
    return msg


def spec_from_msg(msg: EnvSpec) -> FactoredSpec:
    """The factored spec carried by an ``EnvSpec`` message (global graph included if sent)."""
    try:
        state = tuple(variable_from_msg(v) for v in msg.state)
        action = tuple(variable_from_msg(v) for v in msg.action)
        graph = None
        if len(msg.global_graph):
            cols = len(state) + len(action)
            if len(msg.global_graph) != len(state) * cols:
                raise ValueError(f"global_graph must have {len(state) * cols} entries")
            flat = [bool(x) for x in msg.global_graph]
            graph = tuple(tuple(flat[r * cols : (r + 1) * cols]) for r in range(len(state)))
        spec = FactoredSpec(state, action, task=msg.task, env=msg.env, global_graph=graph)
    except ValueError as exc:
        raise MessageError(f"env_spec: {exc}") from exc
    if spec.state_width != msg.state_width or spec.action_width != msg.action_width:
        raise MessageError("env_spec: state_width/action_width disagree with the variables")
    return spec


# ----------------------------------------------------------------------------- state
@dataclass
class StateRecord:
    """A decoded ``FactoredState``."""

    episode: int
    step: int
    state: np.ndarray  # float32 [Ds]
    goal: np.ndarray  # float32 [G]
    match: np.ndarray  # int64 [|O|]
    reward: float
    terminated: bool
    truncated: bool
    success: bool

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def state_to_msg(rec: StateRecord) -> FactoredState:
    """A ``FactoredState`` message (header left for the caller)."""
    msg = FactoredState()
    msg.episode = int(rec.episode)
    msg.step = int(rec.step)
    msg.state = as_array(np.ravel(rec.state), np.float32)
    msg.goal = as_array(np.ravel(rec.goal), np.float32)
    msg.match = as_array(np.ravel(rec.match), np.uint32)
    msg.reward = float(rec.reward)
    msg.terminated = bool(rec.terminated)
    msg.truncated = bool(rec.truncated)
    msg.success = bool(rec.success)
    return msg


def state_from_msg(
    msg: FactoredState, spec: FactoredSpec, goal_width: int | None = None
) -> StateRecord:
    """Decode and validate a ``FactoredState`` against the spec."""
    state = as_numpy(msg.state, np.float32)
    if state.shape != (spec.state_width,):
        raise MessageError(f"state: {state.size} floats, expected {spec.state_width}")
    if not np.all(np.isfinite(state)):
        raise MessageError("state: contains NaN or inf")
    goal = as_numpy(msg.goal, np.float32)
    if goal_width is not None and goal.shape != (goal_width,):
        raise MessageError(f"goal: {goal.size} floats, expected {goal_width}")
    if not np.all(np.isfinite(goal)):
        raise MessageError("goal: contains NaN or inf")
    match = np.asarray(msg.match, dtype=np.int64)
    if match.size and (match.min() < 0 or match.max() >= spec.num_state):
        raise MessageError(f"match: indices must lie in [0, {spec.num_state})")
    return StateRecord(
        episode=int(msg.episode),
        step=int(msg.step),
        state=state,
        goal=goal,
        match=match,
        reward=float(msg.reward),
        terminated=bool(msg.terminated),
        truncated=bool(msg.truncated),
        success=bool(msg.success),
    )


# ----------------------------------------------------------------------------- action
def action_to_msg(action: np.ndarray, spec: FactoredSpec, episode: int, step: int) -> Action:
    """Flat action ``[Da]`` -> ``Action`` (argmax class per categorical variable)."""
    flat = np.asarray(action, dtype=np.float32).ravel()
    if flat.shape != (spec.action_width,):
        raise MessageError(f"action: {flat.size} floats, expected {spec.action_width}")
    msg = Action()
    msg.episode = int(episode)
    msg.step = int(step)
    discrete: list[int] = []
    continuous: list[np.ndarray] = []
    for var, sl in zip(spec.action, spec.action_slices()):
        if var.kind == "categorical":
            discrete.append(int(np.argmax(flat[sl])))
        else:
            continuous.append(flat[sl])
    msg.discrete = as_array(np.asarray(discrete, dtype=np.int64), np.int64)
    msg.continuous = as_array(
        np.concatenate(continuous) if continuous else np.zeros(0), np.float32
    )
    return msg


def action_from_msg(msg: Action, spec: FactoredSpec) -> np.ndarray:
    """``Action`` -> validated flat action ``[Da]`` (one-hot for categorical variables)."""
    cats = [v for v in spec.action if v.kind == "categorical"]
    conts = [v for v in spec.action if v.kind == "continuous"]
    discrete = as_numpy(msg.discrete, np.int64)
    continuous = as_numpy(msg.continuous, np.float32)
    if discrete.shape != (len(cats),):
        raise MessageError(f"action.discrete: {discrete.size} entries, expected {len(cats)}")
    cont_width = sum(v.dim for v in conts)
    if continuous.shape != (cont_width,):
        raise MessageError(f"action.continuous: {continuous.size} floats, expected {cont_width}")
    if not np.all(np.isfinite(continuous)):
        raise MessageError("action.continuous: contains NaN or inf")
    out = np.zeros(spec.action_width, dtype=np.float32)
    di = ci = 0
    for var, sl in zip(spec.action, spec.action_slices()):
        if var.kind == "categorical":
            k = int(discrete[di])
            if not 0 <= k < var.n:
                raise MessageError(f"action.discrete[{di}] ({var.name}): {k} not in [0, {var.n})")
            out[sl.start + k] = 1.0
            di += 1
        else:
            out[sl] = continuous[ci : ci + var.dim]
            ci += var.dim
    return out


# ----------------------------------------------------------------------------- LCG
def lcg_to_msg(
    spec: FactoredSpec,
    episode: int,
    step: int,
    model: str,
    code: int,
    codebook_size: int,
    adjacency: np.ndarray,
    edge_probabilities: np.ndarray | None = None,
    code_histogram: Sequence[int] | np.ndarray | None = None,
) -> LocalCausalGraph:
    """A ``LocalCausalGraph`` message (header left for the caller)."""
    n, m = spec.num_state, spec.num_action
    adj = np.asarray(adjacency, dtype=bool)
    if adj.shape != (n, n + m):
        raise MessageError(f"adjacency: shape {adj.shape}, expected {(n, n + m)}")
    msg = LocalCausalGraph()
    msg.episode = int(episode)
    msg.step = int(step)
    msg.model = model
    msg.code = int(code)
    msg.codebook_size = int(codebook_size)
    msg.input_names = spec.input_names
    msg.output_names = spec.state_names
    msg.adjacency = [bool(x) for x in adj.ravel()]
    if edge_probabilities is not None:
        msg.edge_probabilities = as_array(np.ravel(edge_probabilities), np.float32)
    if code_histogram is not None:
        msg.code_histogram = as_array(np.ravel(code_histogram), np.uint64)
    return msg


def lcg_adjacency(msg: object) -> np.ndarray:
    """Adjacency ``[N, N+M]`` of a (rclpy or mcap_ros2-decoded) ``LocalCausalGraph``."""
    n = len(msg.output_names)  # type: ignore[attr-defined]
    cols = len(msg.input_names)  # type: ignore[attr-defined]
    return np.asarray(list(msg.adjacency), dtype=bool).reshape(n, cols)  # type: ignore[attr-defined]


def is_clean_state(spec: FactoredSpec, state: np.ndarray) -> bool:
    """Whether a flat state is a clean encoding: every categorical block an exact one-hot,
    every value finite (a noisy-sensor reading is not: online learning skips it)."""
    state = np.asarray(state)
    if state.shape != (spec.state_width,) or not np.all(np.isfinite(state)):
        return False
    for var, sl in zip(spec.state, spec.state_slices()):
        block = state[sl]
        if var.kind == "categorical" and not (
            np.all((block == 0.0) | (block == 1.0)) and block.sum() == 1.0
        ):
            return False
    return True
