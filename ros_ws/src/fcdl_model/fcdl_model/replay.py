"""Episode replay buffer with a per-episode train/eval split and n-step sequence sampling.

Storage layout (compact, spec-driven):

* an episode of ``T`` transitions occupies ``T + 1`` consecutive *rows*: row ``t`` holds the
  state ``s_t``, the action ``a_t`` (zeros on the terminal row ``t = T``), the packed
  ground-truth graph of transition ``t`` and the local-context flag of ``s_t``;
* categorical state/action variables are stored as class indices (``uint8``/``int16``),
  continuous ones as ``float32``; they are turned back into the flat encoding (one-hot for
  categorical) only when sampled;
* graphs are bit-packed (``np.packbits``), so a 10 x 11 graph costs 14 bytes.

Sampling is vectorised: valid start rows (start and the next ``n - 1`` rows are non-terminal
rows of one episode of the requested split) are computed once per ``(n_step, split)`` and
cached until the buffer changes. The train split keeps the ``max_sample_time`` cap of the
reference implementation: a row is used as a training start index at most that many times.

Capacity counts transitions. When adding would exceed it, the oldest whole episodes are
dropped (first in, first out).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec, Variable

from .base import SequenceBatch

SPLITS = ("train", "eval", "all")
_FORMAT_VERSION = 1


@dataclass
class SampleInfo:
    """Extra per-sample data returned next to a :class:`SequenceBatch`.

    ``local_graphs``: bool ``[B, H, N, N+M]`` ground truth of each transition (None when the
    buffer holds no graphs); ``local_context``: bool ``[B, H+1]`` context flag of each state
    (None when unknown); ``index``: int64 ``[B]`` start rows (for debugging / tests).
    """

    local_graphs: np.ndarray | None
    local_context: np.ndarray | None
    index: np.ndarray


@dataclass
class TransitionBatch:
    """One-step transitions: ``state [B, Ds]``, ``action [B, Da]``, ``next_state [B, Ds]``
    (float32 tensors, flat encoding), plus ``local_graph`` bool ``[B, N, N+M]`` (or None) and
    ``local_context`` bool ``[B]`` (context of the start state, or None)."""

    state: torch.Tensor
    action: torch.Tensor
    next_state: torch.Tensor
    local_graph: np.ndarray | None
    local_context: np.ndarray | None
    index: np.ndarray


class _Codec:
    """Converts between flat float encodings and compact per-variable storage."""

    def __init__(self, variables: tuple[Variable, ...]) -> None:
        self.variables = variables
        self.width = sum(v.width for v in variables)
        slices, start = [], 0
        for v in variables:
            slices.append(slice(start, start + v.width))
            start += v.width
        self.cat = [
            (k, s, v.n)
            for k, (v, s) in enumerate(zip(variables, slices))
            if v.kind == "categorical"
        ]
        self.cont = [
            (k, s) for k, (v, s) in enumerate(zip(variables, slices)) if v.kind == "continuous"
        ]
        max_n = max((n for _, _, n in self.cat), default=0)
        self.cat_dtype = np.uint8 if max_n <= 255 else np.int32
        self.cont_width = sum(s.stop - s.start for _, s in self.cont)
        # flat offsets of each categorical variable's block (for one-hot on sampling)
        self.cat_offsets = np.array([s.start for _, s, _ in self.cat], dtype=np.int64)
        self.cont_cols = (
            np.concatenate([np.arange(s.start, s.stop) for _, s in self.cont])
            if self.cont
            else np.zeros(0, dtype=np.int64)
        )

    def encode(self, flat: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
        """``flat [..., width]`` -> (class indices ``[..., Ncat]``, continuous ``[..., Dc]``)."""
        flat = np.asarray(flat, dtype=np.float32)
        if flat.shape[-1] != self.width:
            raise ValueError(f"{what}: last dim {flat.shape[-1]} != spec width {self.width}")
        lead = flat.shape[:-1]
        idx = np.zeros(lead + (len(self.cat),), dtype=self.cat_dtype)
        for c, (k, sl, _n) in enumerate(self.cat):
            block = flat[..., sl]
            hot = block.argmax(axis=-1)
            ok = np.isclose(block.sum(axis=-1), 1.0) & np.isclose(block.max(axis=-1), 1.0)
            if not np.all(ok):
                name = self.variables[k].name
                raise ValueError(f"{what}: variable {name!r} is not a clean one-hot encoding")
            idx[..., c] = hot
        cont = flat[..., self.cont_cols] if self.cont else np.zeros(lead + (0,), np.float32)
        return idx, cont.astype(np.float32, copy=False)

    def decode(self, idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`encode` (one-hot for categorical variables)."""
        lead = idx.shape[:-1]
        out = np.zeros(lead + (self.width,), dtype=np.float32)
        if self.cat:
            cols = idx.astype(np.int64) + self.cat_offsets
            np.put_along_axis(out, cols, 1.0, axis=-1)
        if self.cont:
            out[..., self.cont_cols] = cont
        return out


class EpisodeReplayBuffer:
    """Replay buffer of whole episodes (see module docstring).

    Args:
        spec: factored spec of the env (defines the flat encodings).
        capacity: maximum number of stored transitions (oldest episodes are evicted).
        train_fraction: probability that an added episode goes to the train split.
        max_sample_time: maximum number of uses of a row as a train-split start index
            (``None`` or ``0`` disables the cap).
        seed / rng: the buffer's own random stream (split draws and sampling).
        device: torch device of sampled tensors.
    """

    def __init__(
        self,
        spec: FactoredSpec,
        capacity: int = 1_000_000,
        train_fraction: float = 0.9,
        max_sample_time: int | None = 128,
        seed: int | None = None,
        rng: np.random.Generator | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        if not 0.0 <= train_fraction <= 1.0:
            raise ValueError("train_fraction must be in [0, 1]")
        if rng is not None and seed is not None:
            raise ValueError("give seed or rng, not both")
        self.spec = spec
        self.capacity = int(capacity)
        self.train_fraction = float(train_fraction)
        self.max_sample_time = int(max_sample_time) if max_sample_time else 0
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        self.device = torch.device(device)
        self._scodec = _Codec(spec.state)
        self._acodec = _Codec(spec.action)
        self._graph_shape = (spec.num_state, spec.num_state + spec.num_action)
        self._graph_bytes = (int(np.prod(self._graph_shape)) + 7) // 8
        self._rows = 0
        self._alloc(1024)
        self._has_graphs: bool | None = None
        self._has_context: bool | None = None
        self._num_episodes_added = 0
        self._cache: dict[tuple[int, str], np.ndarray] = {}

    # ------------------------------------------------------------------ storage
    def _alloc(self, rows: int) -> None:
        sc, ac = self._scodec, self._acodec
        self._s_idx = np.zeros((rows, len(sc.cat)), sc.cat_dtype)
        self._s_cont = np.zeros((rows, sc.cont_width), np.float32)
        self._a_idx = np.zeros((rows, len(ac.cat)), ac.cat_dtype)
        self._a_cont = np.zeros((rows, ac.cont_width), np.float32)
        self._graph = np.zeros((rows, self._graph_bytes), np.uint8)
        self._ctx = np.zeros(rows, bool)
        self._pos = np.zeros(rows, np.int32)  # position of the row inside its episode
        self._left = np.zeros(rows, np.int32)  # transitions left in the episode from this row
        self._train = np.zeros(rows, bool)
        self._episode = np.zeros(rows, np.int64)  # global id of the episode
        self._count = np.zeros(rows, np.int32)  # uses as a train start index

    _FIELDS = (
        "_s_idx", "_s_cont", "_a_idx", "_a_cont", "_graph", "_ctx", "_pos", "_left", "_train",
        "_episode", "_count",
    )  # fmt: skip

    def _grow(self, needed: int) -> None:
        cur = len(self._ctx)
        if needed <= cur:
            return
        new = max(needed, 2 * cur)
        for name in self._FIELDS:
            old = getattr(self, name)
            arr = np.zeros((new,) + old.shape[1:], old.dtype)
            arr[: self._rows] = old[: self._rows]
            setattr(self, name, arr)

    def _drop_front(self, rows: int) -> None:
        """Remove the first ``rows`` rows (whole episodes)."""
        keep = self._rows - rows
        for name in self._FIELDS:
            arr = getattr(self, name)
            arr[:keep] = arr[rows : self._rows]
        self._rows = keep

    @property
    def num_transitions(self) -> int:
        """Number of stored transitions."""
        return int(np.count_nonzero(self._left[: self._rows] > 0))

    @property
    def num_episodes(self) -> int:
        """Number of stored episodes."""
        return int(np.count_nonzero(self._pos[: self._rows] == 0))

    def __len__(self) -> int:
        return self.num_transitions

    def episode_split(self) -> np.ndarray:
        """bool ``[num_episodes]``: True for train-split episodes (storage order)."""
        starts = self._pos[: self._rows] == 0
        return self._train[: self._rows][starts].copy()

    def add_episodes(
        self,
        states: np.ndarray | torch.Tensor,
        actions: np.ndarray | torch.Tensor,
        local_graphs: np.ndarray | torch.Tensor | None = None,
        local_context: np.ndarray | torch.Tensor | None = None,
    ) -> None:
        """Add ``E`` whole episodes of ``T`` transitions.

        ``states [E, T+1, Ds]`` and ``actions [E, T, Da]`` in the flat encoding (clean
        one-hots for categorical variables); ``local_graphs`` bool ``[E, T, N, N+M]``;
        ``local_context`` bool ``[E, T+1]``. Whether graphs/contexts are given must be the same
        for every call.
        """
        states, actions = _np(states), _np(actions)
        if states.ndim != 3 or actions.ndim != 3:
            raise ValueError("states must be [E, T+1, Ds] and actions [E, T, Da]")
        E, T1, _ = states.shape
        T = T1 - 1
        if T < 1 or actions.shape[:2] != (E, T):
            raise ValueError(f"actions shape {actions.shape[:2]} does not match states {E, T1}")
        if self.capacity < T:
            raise ValueError(f"episode of {T} transitions exceeds capacity {self.capacity}")
        has_g, has_c = local_graphs is not None, local_context is not None
        if self._has_graphs is None:
            self._has_graphs, self._has_context = has_g, has_c
        elif (has_g, has_c) != (self._has_graphs, self._has_context):
            raise ValueError("local_graphs / local_context must be given consistently")
        s_idx, s_cont = self._scodec.encode(states, "states")
        a_idx, a_cont = self._acodec.encode(actions, "actions")
        if has_g:
            g = _np(local_graphs).astype(bool)
            if g.shape != (E, T) + self._graph_shape:
                raise ValueError(f"local_graphs must be {(E, T) + self._graph_shape}")
            packed = np.packbits(g.reshape(E, T, -1), axis=-1)
        if has_c:
            ctx = _np(local_context).astype(bool)
            if ctx.shape != (E, T1):
                raise ValueError(f"local_context must be {(E, T1)}")
        # evict oldest episodes to respect the capacity (in transitions)
        if self.capacity < E * T:  # keep only the newest episodes that fit
            keep = self.capacity // T
            sl = slice(E - keep, E)
            s_idx, s_cont, a_idx, a_cont = s_idx[sl], s_cont[sl], a_idx[sl], a_cont[sl]
            if has_g:
                packed = packed[sl]
            if has_c:
                ctx = ctx[sl]
            self._num_episodes_added += E - keep
            E = keep
        overflow = self.num_transitions + E * T - self.capacity
        if overflow > 0:
            starts = np.flatnonzero(self._pos[: self._rows] == 0)
            lens = self._left[starts]
            cum = np.cumsum(lens)
            n_drop = int(np.searchsorted(cum, overflow) + 1)
            drop_rows = int(starts[n_drop]) if n_drop < len(starts) else self._rows
            self._drop_front(drop_rows)
        new_rows = E * T1
        self._grow(self._rows + new_rows)
        r = slice(self._rows, self._rows + new_rows)
        self._s_idx[r] = s_idx.reshape(new_rows, -1)
        self._s_cont[r] = s_cont.reshape(new_rows, -1)
        a_idx_rows = np.zeros((E, T1, a_idx.shape[-1]), a_idx.dtype)
        a_idx_rows[:, :T] = a_idx
        a_cont_rows = np.zeros((E, T1, a_cont.shape[-1]), np.float32)
        a_cont_rows[:, :T] = a_cont
        self._a_idx[r] = a_idx_rows.reshape(new_rows, -1)
        self._a_cont[r] = a_cont_rows.reshape(new_rows, -1)
        if has_g:
            g_rows = np.zeros((E, T1, self._graph_bytes), np.uint8)
            g_rows[:, :T] = packed
            self._graph[r] = g_rows.reshape(new_rows, -1)
        self._ctx[r] = ctx.reshape(-1) if has_c else False
        pos = np.tile(np.arange(T1, dtype=np.int32), E)
        self._pos[r] = pos
        self._left[r] = T - pos
        is_train = self.rng.random(E) < self.train_fraction
        self._train[r] = np.repeat(is_train, T1)
        ep_ids = self._num_episodes_added + np.arange(E)
        self._episode[r] = np.repeat(ep_ids, T1)
        self._count[r] = 0
        self._num_episodes_added += E
        self._rows += new_rows
        self._cache.clear()

    # ------------------------------------------------------------------ sampling
    def _split_mask(self, split: str) -> np.ndarray:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if split == "all":
            return np.ones(self._rows, bool)
        tr = self._train[: self._rows]
        return tr if split == "train" else ~tr

    def valid_starts(self, n_step: int, split: str) -> np.ndarray:
        """Row indices from which an ``n_step`` sequence of ``split`` can start (cap ignored)."""
        if n_step < 1:
            raise ValueError("n_step must be >= 1")
        key = (n_step, split)
        if key not in self._cache:
            ok = (self._left[: self._rows] >= n_step) & self._split_mask(split)
            self._cache[key] = np.flatnonzero(ok)
        return self._cache[key]

    def _eligible(self, n_step: int, split: str, capped: bool) -> np.ndarray:
        starts = self.valid_starts(n_step, split)
        if not capped:
            return starts
        key = (n_step, "train_capped")
        cached = self._cache.get(key)
        if cached is None:
            cached = starts[self._count[starts] < self.max_sample_time]
            self._cache[key] = cached
        return cached

    def _draw(
        self, batch_size: int, n_step: int, split: str, rng: np.random.Generator
    ) -> np.ndarray:
        capped = split == "train" and self.max_sample_time > 0
        out = np.empty(0, np.int64)
        while len(out) < batch_size:
            pool = self._eligible(n_step, split, capped)
            if len(pool) == 0:
                what = "under the max_sample_time cap " if capped else ""
                raise RuntimeError(
                    f"no valid {n_step}-step start rows {what}in split {split!r} "
                    f"({self.num_episodes} episodes stored)"
                )
            need = batch_size - len(out)
            idx = pool[rng.integers(0, len(pool), size=need)]
            if capped:
                # accept a draw only while its row stays within the cap, counting repeats
                order = np.argsort(idx, kind="stable")
                sidx = idx[order]
                first = np.r_[True, sidx[1:] != sidx[:-1]]
                grp_start = np.maximum.accumulate(np.where(first, np.arange(len(sidx)), 0))
                rank = np.arange(len(sidx)) - grp_start
                accept_sorted = self._count[sidx] + rank < self.max_sample_time
                accept = np.empty_like(accept_sorted)
                accept[order] = accept_sorted
                idx = idx[accept]
                np.add.at(self._count, idx, 1)
                if np.any(self._count[idx] >= self.max_sample_time):
                    self._cache.pop((n_step, "train_capped"), None)
                    for key in [k for k in self._cache if k[1] == "train_capped"]:
                        del self._cache[key]
            out = np.concatenate([out, idx])
        return out

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a)).to(self.device)

    def _states(self, rows: np.ndarray) -> np.ndarray:
        return self._scodec.decode(self._s_idx[rows], self._s_cont[rows])

    def _actions(self, rows: np.ndarray) -> np.ndarray:
        return self._acodec.decode(self._a_idx[rows], self._a_cont[rows])

    def _graphs(self, rows: np.ndarray) -> np.ndarray:
        n = int(np.prod(self._graph_shape))
        bits = np.unpackbits(self._graph[rows], axis=-1, count=n).astype(bool)
        return bits.reshape(rows.shape + self._graph_shape)

    def sample_sequences(
        self,
        batch_size: int,
        n_step: int = 3,
        split: str = "train",
        rng: np.random.Generator | None = None,
        return_info: bool = False,
    ) -> SequenceBatch | tuple[SequenceBatch, SampleInfo]:
        """Sample ``batch_size`` ``n_step`` sequences that never cross an episode end.

        ``split``: "train", "eval" or "all". Train-split draws count toward
        ``max_sample_time``. ``rng`` overrides the buffer's own stream (evaluation uses its
        own Generator so it does not perturb the training stream). With ``return_info`` also
        returns a :class:`SampleInfo` (ground-truth graphs and contexts).
        """
        rng = self.rng if rng is None else rng
        start = self._draw(batch_size, n_step, split, rng)
        rows = start[:, None] + np.arange(n_step + 1)[None, :]  # [B, H+1]
        states = self._states(rows)
        actions = self._actions(rows[:, :-1])
        batch = SequenceBatch(
            state=self._tensor(states[:, 0]),
            actions=self._tensor(actions),
            next_states=self._tensor(states[:, 1:]),
        )
        if not return_info:
            return batch
        info = SampleInfo(
            local_graphs=self._graphs(rows[:, :-1]) if self._has_graphs else None,
            local_context=self._ctx[rows].copy() if self._has_context else None,
            index=start,
        )
        return batch, info

    def transition_classes(self, split: str = "all") -> tuple[np.ndarray, ...]:
        """Every stored transition of ``split`` as class indices (categorical variables):
        ``(states [T, Ns], actions [T, Ma], next_states [T, Ns])``, int64."""
        start = self.valid_starts(1, split)
        return (
            self._s_idx[start].astype(np.int64),
            self._a_idx[start].astype(np.int64),
            self._s_idx[start + 1].astype(np.int64),
        )

    def local_transition_starts(self) -> np.ndarray:
        """Rows ``t`` (both splits) whose states ``s_t`` and ``s_{t+1}`` are local-context."""
        key = (1, "local")
        if key not in self._cache:
            if not self._has_context:
                raise RuntimeError("buffer holds no local_context flags")
            starts = self.valid_starts(1, "all")
            ok = self._ctx[starts] & self._ctx[starts + 1]
            self._cache[key] = starts[ok]
        return self._cache[key]

    def sample_transitions(
        self,
        batch_size: int,
        local_context_only: bool = True,
        split: str = "all",
        rng: np.random.Generator | None = None,
    ) -> TransitionBatch:
        """Sample one-step transitions (with replacement; never counted toward the cap).

        With ``local_context_only`` (the OOD protocol) only transitions whose start and next
        state are both in the local context are drawn, from both splits.
        """
        rng = self.rng if rng is None else rng
        if local_context_only:
            pool = self.local_transition_starts()
            if split != "all":
                pool = pool[self._split_mask(split)[pool]]
        else:
            pool = self.valid_starts(1, split)
        if len(pool) == 0:
            raise RuntimeError(
                f"no transitions to sample (local-context only: {local_context_only})"
            )
        start = pool[rng.integers(0, len(pool), size=batch_size)]
        return TransitionBatch(
            state=self._tensor(self._states(start)),
            action=self._tensor(self._actions(start)),
            next_state=self._tensor(self._states(start + 1)),
            local_graph=self._graphs(start) if self._has_graphs else None,
            local_context=self._ctx[start].copy() if self._has_context else None,
            index=start,
        )

    # ------------------------------------------------------------------ persistence
    def state_arrays(self) -> dict[str, np.ndarray]:
        """All buffer state as plain numpy arrays (what :meth:`save` writes)."""
        meta = {
            "format_version": _FORMAT_VERSION,
            "spec": self.spec.to_dict(),
            "capacity": self.capacity,
            "train_fraction": self.train_fraction,
            "max_sample_time": self.max_sample_time,
            "has_graphs": self._has_graphs,
            "has_context": self._has_context,
            "num_episodes_added": self._num_episodes_added,
            "rng_state": _jsonable_rng_state(self.rng.bit_generator.state),
            "bit_generator": type(self.rng.bit_generator).__name__,
        }
        out = {"meta": np.array(json.dumps(meta))}
        for name in self._FIELDS:
            out[name.lstrip("_")] = getattr(self, name)[: self._rows]
        return out

    def save(self, path: str | Path) -> None:
        """Write the buffer (data, split, use counts, RNG state) to an ``.npz`` file."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **self.state_arrays())
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> EpisodeReplayBuffer:
        """Rebuild a buffer written by :meth:`save` (no pickle involved)."""
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format_version") != _FORMAT_VERSION:
                raise ValueError(f"unsupported replay format {meta.get('format_version')}")
            spec = FactoredSpec.from_dict(meta["spec"])
            bitgen = getattr(np.random, meta["bit_generator"])()
            bitgen.state = meta["rng_state"]
            buf = cls(
                spec,
                capacity=meta["capacity"],
                train_fraction=meta["train_fraction"],
                max_sample_time=meta["max_sample_time"],
                rng=np.random.Generator(bitgen),
                device=device,
            )
            rows = int(data["ctx"].shape[0])
            buf._grow(rows)
            for name in cls._FIELDS:
                getattr(buf, name)[:rows] = data[name.lstrip("_")]
        buf._rows = rows
        buf._has_graphs = meta["has_graphs"]
        buf._has_context = meta["has_context"]
        buf._num_episodes_added = meta["num_episodes_added"]
        return buf


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _jsonable_rng_state(state: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in state.items():
        if isinstance(v, dict):
            out[k] = _jsonable_rng_state(v)
        elif isinstance(v, np.ndarray):
            out[k] = v.tolist()
        elif isinstance(v, np.integer):
            out[k] = int(v)
        else:
            out[k] = v
    return out
