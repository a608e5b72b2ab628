"""Train a dynamics model on a replay buffer: the one update loop of this project.

:class:`Trainer` owns the optimizer and the update counter of one model. One
:meth:`Trainer.update` is, in this order (what the MBRL loop and ``train_offline`` both do)::

    batch = buffer.sample_sequences(batch_size, n_step, "train", rng=rng)
    loss, logs = model.loss(batch)
    opt.zero_grad(set_to_none=True); loss.backward()
    clip_grad_norm_(model.trainable_parameters(), model.config.grad_clip_norm); opt.step()

with ``opt = model.make_optimizer()`` (Adam, ``model.config.lr``), followed every
``model.held_out_every`` updates by ``model.observe_held_out(<eval-split batch>)`` (CDL).
:meth:`Trainer.train` runs many updates with an evaluation callback, a progress bar and
optional checkpoints. ``rng=None`` samples from the buffer's own stream (seeded with the
buffer); a ``seed`` / ``rng`` gives the trainer its own stream, so two trainers with the same
seed on equal buffers see identical batches (``track_batches=True`` keeps a SHA-256 of them).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .base import DynamicsModel, SequenceBatch
from .replay import EpisodeReplayBuffer

EvalFn = Callable[["Trainer"], Mapping[str, Any] | None]
CheckpointFn = Callable[["Trainer"], None]

CHECKPOINT_FILE = "checkpoint.pt"
TRAIN_STATE_FILE = "train_state.pt"
REPLAY_FILE = "replay.npz"


class Trainer:
    """Gradient updates of ``model`` on sequences of ``buffer`` (see module docstring).

    Args:
        model: any :class:`~fcdl_model.base.DynamicsModel` (``fcdl_model.build_model``).
        buffer: the :class:`~fcdl_model.replay.EpisodeReplayBuffer` to sample from.
        batch_size / n_step: training batch (sequences of ``n_step`` transitions).
        held_out_batch_size / held_out_n_step: the eval-split batch given to models that ask
            for one (``model.held_out_every > 0``); ``held_out_n_step=None``: ``n_step``.
        optimizer: default ``model.make_optimizer()``.
        seed / rng: the trainer's own sampling stream (default: the buffer's).
        track_batches: keep :attr:`batch_digest`, a SHA-256 over every training batch.
    """

    def __init__(
        self,
        model: DynamicsModel,
        buffer: EpisodeReplayBuffer,
        *,
        batch_size: int = 256,
        n_step: int = 3,
        held_out_batch_size: int = 256,
        held_out_n_step: int | None = None,
        optimizer: torch.optim.Optimizer | None = None,
        seed: int | None = None,
        rng: np.random.Generator | None = None,
        track_batches: bool = False,
    ) -> None:
        for name, value in (("batch_size", batch_size), ("n_step", n_step)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value!r}")
        if held_out_n_step is not None and int(held_out_n_step) < 1:
            raise ValueError(f"held_out_n_step must be >= 1, got {held_out_n_step!r}")
        if seed is not None and rng is not None:
            raise ValueError("give seed or rng, not both")
        mismatch = buffer.spec.differences(model.spec)
        if mismatch:
            raise ValueError("model and buffer specs differ: " + "; ".join(mismatch))
        self.model = model
        self.buffer = buffer
        self.batch_size = int(batch_size)
        self.n_step = int(n_step)
        self.held_out_batch_size = int(held_out_batch_size)
        self.held_out_n_step = int(held_out_n_step) if held_out_n_step else self.n_step
        self.optimizer = optimizer if optimizer is not None else model.make_optimizer()
        self.params = model.trainable_parameters()
        self.rng = np.random.default_rng(seed) if seed is not None else rng
        self.step = 0
        self.timing = {"train_s": 0.0, "eval_s": 0.0, "checkpoint_s": 0.0}
        self.history: list[dict[str, Any]] = []
        self.last_logs: dict[str, float] = {}
        self._digest = hashlib.sha256() if track_batches else None

    # ------------------------------------------------------------------ one update
    @property
    def batch_digest(self) -> str:
        """Hex SHA-256 of every training batch so far (needs ``track_batches=True``)."""
        if self._digest is None:
            raise RuntimeError("batch_digest needs Trainer(..., track_batches=True)")
        return self._digest.hexdigest()

    def sample(self) -> SequenceBatch:
        """The next training batch (counts toward the buffer's ``max_sample_time`` cap)."""
        batch = self.buffer.sample_sequences(self.batch_size, self.n_step, "train", rng=self.rng)
        if self._digest is not None:
            for t in (batch.state, batch.actions, batch.next_states):
                self._digest.update(t.detach().cpu().numpy().tobytes())
        return batch

    def update(self) -> dict[str, float]:
        """One gradient update; returns the model's logs plus ``loss`` and ``grad_norm``."""
        if self.optimizer is None:
            raise RuntimeError(f"model {self.model.name!r} has no trainable parameters")
        model = self.model
        if not model.training:
            model.train()
        batch = self.sample()
        loss, logs = model.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.params, model.config.grad_clip_norm)
        self.optimizer.step()
        self.step += 1
        if model.held_out_every and self.step % model.held_out_every == 0:
            model.observe_held_out(  # CDL's CMI update on held-out sequences
                self.buffer.sample_sequences(
                    self.held_out_batch_size, self.held_out_n_step, "eval", rng=self.rng
                )
            )
        self.last_logs = {**logs, "loss": float(loss.detach()), "grad_norm": float(norm)}
        return self.last_logs

    def prepare(self, rng: np.random.Generator | None = None, fit_size: int = 20_000) -> None:
        """Before the first update: fit the model's input scaling on ``fit_size`` train
        transitions (models with ``normalize``) and show GRADER the buffer (``wants_data``)."""
        if getattr(self.model, "normalizing", False):
            rng = np.random.default_rng(0) if rng is None else rng
            fit = self.buffer.sample_transitions(fit_size, False, "train", rng)
            self.model.fit_normalization(fit.state, fit.action, fit.next_state)
        if self.model.wants_data:
            self.model.observe_data(self.buffer)

    # ------------------------------------------------------------------ many updates
    def train(
        self,
        updates: int,
        *,
        eval_every: int = 0,
        eval_fn: EvalFn | None = None,
        checkpoint_every: int = 0,
        checkpoint_dir: str | Path | None = None,
        checkpoint_fn: CheckpointFn | None = None,
        progress: bool = False,
        desc: str | None = None,
    ) -> list[dict[str, Any]]:
        """Run ``updates`` more updates; returns the evaluations of this call.

        ``eval_fn(trainer)`` runs every ``eval_every`` updates and after the last one; what it
        returns (a mapping, or None) is recorded with its ``step`` in :attr:`history` and its
        numeric top-level entries are shown on the progress bar. With ``checkpoint_dir`` (or
        ``checkpoint_fn(trainer)``) a checkpoint is written every ``checkpoint_every`` updates
        and at the end (``checkpoint_dir``: :meth:`save`).
        """
        from tqdm import tqdm

        if int(updates) < 0:
            raise ValueError(f"updates must be >= 0, got {updates!r}")
        if checkpoint_dir is not None and checkpoint_fn is not None:
            raise ValueError("give checkpoint_dir or checkpoint_fn, not both")
        if checkpoint_dir is not None:
            directory = Path(checkpoint_dir)

            def checkpoint_fn(trainer: Trainer) -> None:
                trainer.save(directory)

        end = self.step + int(updates)
        records: list[dict[str, Any]] = []
        bar = tqdm(
            total=end, initial=self.step, disable=not progress, desc=desc or self.model.name,
            dynamic_ncols=True, file=sys.stderr,
        )  # fmt: skip
        t0 = time.perf_counter()
        try:
            while self.step < end:
                self.update()
                bar.update(1)
                due = eval_every and self.step % eval_every == 0
                if eval_fn is not None and (due or self.step == end):
                    self.timing["train_s"] += time.perf_counter() - t0
                    records.append(self._evaluate(eval_fn, bar))
                    t0 = time.perf_counter()
                if (
                    checkpoint_fn is not None
                    and checkpoint_every
                    and self.step % checkpoint_every == 0
                    and self.step < end
                ):
                    self.timing["train_s"] += time.perf_counter() - t0
                    self._checkpoint(checkpoint_fn)
                    t0 = time.perf_counter()
            self.timing["train_s"] += time.perf_counter() - t0
        finally:
            bar.close()
        if checkpoint_fn is not None:
            self._checkpoint(checkpoint_fn)
        return records

    def _evaluate(self, eval_fn: EvalFn, bar: Any) -> dict[str, Any]:
        t = time.perf_counter()
        result = eval_fn(self)
        self.timing["eval_s"] += time.perf_counter() - t
        record = {"step": self.step, **(dict(result) if result else {})}
        self.history.append(record)
        shown = {
            k: round(float(v), 3)
            for k, v in record.items()
            if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool)
        }
        if shown:
            bar.set_postfix(shown)
        return record

    def _checkpoint(self, fn: CheckpointFn) -> None:
        t = time.perf_counter()
        fn(self)
        self.timing["checkpoint_s"] += time.perf_counter() - t

    # ------------------------------------------------------------------ files
    def save(self, directory: str | Path, with_buffer: bool = True) -> None:
        """Write ``checkpoint.pt`` (model), ``train_state.pt`` (optimizer, step, the trainer's
        own sampling stream) and, with ``with_buffer``, ``replay.npz`` into ``directory``."""
        from .checkpoint import save_checkpoint

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        save_checkpoint(directory / CHECKPOINT_FILE, self.model, extra={"step": self.step})
        state: dict[str, Any] = {
            "optimizer": self.optimizer.state_dict() if self.optimizer is not None else None,
            "step": self.step,
        }
        if self.rng is not None:
            state["rng"] = json.dumps(
                {
                    "bit_generator": type(self.rng.bit_generator).__name__,
                    "state": self.rng.bit_generator.state,
                }
            )
        tmp = directory / (TRAIN_STATE_FILE + ".tmp")
        torch.save(state, tmp)
        tmp.replace(directory / TRAIN_STATE_FILE)
        if with_buffer:
            self.buffer.save(directory / REPLAY_FILE)

    @classmethod
    def load(
        cls,
        directory: str | Path,
        buffer: EpisodeReplayBuffer | None = None,
        spec: Any = None,
        device: str | torch.device = "cpu",
        **kwargs: Any,
    ) -> Trainer:
        """Continue from :meth:`save`: the model (checked against ``spec`` when given), the
        optimizer state, the step, the trainer's stream and ``buffer`` (default: the saved
        ``replay.npz``). ``kwargs``: the other constructor arguments (batch size, ...)."""
        from .checkpoint import load_checkpoint

        directory = Path(directory)
        model, _extra = load_checkpoint(directory / CHECKPOINT_FILE, spec=spec, device=device)
        if buffer is None:
            buffer = EpisodeReplayBuffer.load(directory / REPLAY_FILE, device=device)
        state = torch.load(directory / TRAIN_STATE_FILE, map_location="cpu", weights_only=True)
        if "rng" in state and "rng" not in kwargs and "seed" not in kwargs:
            saved = json.loads(state["rng"])
            bitgen = getattr(np.random, saved["bit_generator"])()
            bitgen.state = saved["state"]
            kwargs["rng"] = np.random.Generator(bitgen)
        trainer = cls(model, buffer, **kwargs)
        if trainer.optimizer is not None and state.get("optimizer") is not None:
            trainer.optimizer.load_state_dict(state["optimizer"])
        trainer.step = int(state["step"])
        return trainer
