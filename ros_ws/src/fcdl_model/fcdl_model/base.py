"""Model protocol shared by every dynamics model: batches, predictions, roll-outs.

All tensors use the project's flat encoding (see ``fcdl_sim.spec``): a state is a float
vector of width ``spec.state_width``, an action one of width ``spec.action_width``.
Graphs are bool ``[N, N+M]`` (row = next-state variable, column = input: states, then
actions).

A concrete model implements :meth:`DynamicsModel._step` (one prediction step on a batch of
flat inputs); the base class turns it into the multi-step training loss, batched
prediction, open-loop roll-outs and local-graph queries.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
import torch.nn.functional as Fn
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from .rollout_memo import RolloutMemo, first_rows


@dataclass
class SequenceBatch:
    """A batch of n-step sequences from single episodes.

    ``state`` ``[B, Ds]`` is s_t; ``actions`` ``[B, H, Da]`` are a_t .. a_{t+H-1};
    ``next_states`` ``[B, H, Ds]`` are s_{t+1} .. s_{t+H}.
    """

    state: Tensor
    actions: Tensor
    next_states: Tensor

    @property
    def batch_size(self) -> int:
        return int(self.state.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[1])

    def to(self, device: torch.device | str) -> SequenceBatch:
        """Copy to ``device`` (float32)."""
        return SequenceBatch(
            self.state.to(device, torch.float32),
            self.actions.to(device, torch.float32),
            self.next_states.to(device, torch.float32),
        )

    def validate(self, spec: FactoredSpec) -> None:
        """Raise ``ValueError`` when the shapes do not match ``spec``."""
        B, H = self.state.shape[0], self.actions.shape[1] if self.actions.dim() == 3 else -1
        want = {
            "state": (B, spec.state_width),
            "actions": (B, H, spec.action_width),
            "next_states": (B, H, spec.state_width),
        }
        for key, shape in want.items():
            got = tuple(getattr(self, key).shape)
            if got != shape or H < 1:
                raise ValueError(f"SequenceBatch.{key}: shape {got}, expected {shape}")


@dataclass
class Prediction:
    """Per-variable distribution parameters of one prediction step.

    ``params[j]`` is ``(logits [B, n],)`` for a categorical state variable and
    ``(mean [B, dim], std [B, dim])`` for a continuous one. ``codes`` ``[B]`` (long, -1
    without codes) and ``adjacency`` ``[B, N, N+M]`` (bool) are the event code and graph the
    model used, when it reports them.
    """

    spec: FactoredSpec
    params: list[tuple[Tensor, ...]]
    codes: Tensor | None = None
    adjacency: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.params[0][0].shape[0])

    @property
    def param_width(self) -> int:
        """Width P of :meth:`flat_params`."""
        return param_width(self.spec)

    def mode(self) -> Tensor:
        """Most likely next state, flat ``[B, Ds]`` (one-hot argmax / Gaussian mean)."""
        n = {v.n if v.kind == "categorical" else -1 for v in self.spec.state}
        if len(n) == 1 and -1 not in n and len(self.params) > 1:  # all categorical, one n
            logits = torch.stack([p[0] for p in self.params], dim=1)  # [B, N, n]
            hot = Fn.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
            return hot.reshape(logits.shape[0], -1)
        parts = []
        for var, p in zip(self.spec.state, self.params):
            if var.kind == "categorical":
                parts.append(Fn.one_hot(p[0].argmax(-1), var.n).to(p[0].dtype))
            else:
                parts.append(p[0])
        return torch.cat(parts, dim=-1)

    def flat_params(self) -> Tensor:
        """``[B, P]``: per state variable, n logits or dim means followed by dim stds."""
        return torch.cat([t for p in self.params for t in p], dim=-1)

    def nll(self, target: Tensor) -> Tensor:
        """Negative log-likelihood ``[B, N]`` of a flat target state ``[B, Ds]``."""
        return variable_nll(self.spec, self.params, target)

    def correct(self, target: Tensor) -> Tensor:
        """Bool ``[B, N_cat]``: argmax equals the target class, categorical variables only."""
        out = []
        for var, sl, p in zip(self.spec.state, self.spec.state_slices(), self.params):
            if var.kind == "categorical":
                out.append(p[0].argmax(-1) == target[:, sl].argmax(-1))
        if not out:
            return torch.zeros(target.shape[0], 0, dtype=torch.bool, device=target.device)
        return torch.stack(out, dim=-1)


@dataclass
class RolloutResult:
    """Open-loop roll-out: ``states [B, H, Ds]``; ``codes [B, H]`` and ``adjacency
    [B, H, N, N+M]`` when graphs were requested (codes -1 for models without codes)."""

    states: Tensor
    codes: Tensor | None = None
    adjacency: Tensor | None = None


@dataclass
class StepOutput:
    """What a model's one-step forward returns (internal)."""

    params: list[tuple[Tensor, ...]]
    # name -> (coefficient, scalar tensor) added to the loss with that coefficient
    aux: dict[str, tuple[float, Tensor]] = field(default_factory=dict)
    codes: Tensor | None = None  # [B] long
    adjacency: Tensor | None = None  # [B, N, N+M] bool


def param_width(spec: FactoredSpec) -> int:
    """Width P of the flat distribution parameters of a spec's state."""
    return sum(v.n if v.kind == "categorical" else 2 * v.dim for v in spec.state)


def variable_nll(spec: FactoredSpec, params: list[tuple[Tensor, ...]], target: Tensor) -> Tensor:
    """Per-variable NLL ``[B, N]``.

    Categorical: cross-entropy of the target's argmax class. Continuous: the Gaussian NLL
    summed over the variable's dims; when every state variable is continuous and the std
    is fixed, the squared error (no 1/2, no constant) as in the reference code.
    """
    all_cont = all(v.kind == "continuous" for v in spec.state)
    cols = []
    for var, sl, p in zip(spec.state, spec.state_slices(), params):
        tgt = target[:, sl]
        if var.kind == "categorical":
            cols.append(Fn.cross_entropy(p[0], tgt.argmax(-1), reduction="none"))
        else:
            mean, std = p
            if all_cont and not std.requires_grad:
                cols.append(((mean - tgt) ** 2).sum(-1))
            else:
                z = (tgt - mean) / std
                nll = 0.5 * z**2 + torch.log(std) + 0.9189385332046727
                cols.append(nll.sum(-1))
    return torch.stack(cols, dim=-1)


def exact_one_hot(x: Tensor) -> bool:
    """True when every row of ``x [..., n]`` is exactly a one-hot vector."""
    if x.numel() == 0:
        return True
    binary = bool(((x == 0) | (x == 1)).all())
    return binary and bool((x.sum(-1) == 1).all())


class DynamicsModel(nn.Module):
    """Base class of all dynamics models (the model protocol).

    Subclasses set ``name`` and implement :meth:`_step`. Sampling noise (Gumbel noise of
    masks and roll-outs) comes from the model's own ``torch.Generator`` (seeded), never
    from the global RNG.
    """

    name: ClassVar[str] = ""
    has_codes: ClassVar[bool] = False
    #: every this many updates the training loop passes a held-out batch to
    #: :meth:`observe_held_out` (0: never; CDL's CMI updates)
    held_out_every: int = 0
    #: whether the training loop passes the replay buffer to :meth:`observe_data` after
    #: adding episodes (GRADER's discovery)
    wants_data: ClassVar[bool] = False

    def __init__(self, spec: FactoredSpec, config: Any, seed: int = 0) -> None:
        super().__init__()
        self.spec = spec
        self.config = config
        self.seed = int(seed)
        self.N = spec.num_state
        self.M = spec.num_action
        self.Nin = self.N + self.M
        self._gen: torch.Generator | None = None
        self._gen_device: torch.device | None = None
        # saved with the weights so that a resumed training run draws the same noise
        self.register_buffer("_rng_state", torch.zeros(0, dtype=torch.uint8))
        self._row_keys: RowKeys | None = None  # built on first use, on the inputs' device
        # next states of rows seen by earlier roll-outs; None turns the memo off
        self.rollout_memo: RolloutMemo | None = RolloutMemo()
        # module lists cached on first use (the structure does not change after __init__)
        self._table_modules: list[nn.Module] | None = None
        self._all_modules: list[nn.Module] | None = None
        self._cont_state = [
            sl for v, sl in zip(spec.state, spec.state_slices()) if v.kind == "continuous"
        ]
        self.normalizing = bool(getattr(config, "normalize", False)) and bool(self._cont_state)
        if self.normalizing:  # identity until fit_normalization; saved with the weights
            width = spec.state_width + spec.action_width
            self.register_buffer("_in_shift", torch.zeros(width))
            self.register_buffer("_in_scale", torch.ones(width))
            self.register_buffer("_delta_scale", torch.ones(spec.state_width))

    # ------------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def generator(self) -> torch.Generator:
        """The model's sampling generator, on the model's device."""
        dev = self.device
        if self._gen is None or self._gen_device != dev:
            gen = torch.Generator(device=dev)
            if self._rng_state.numel() > 0 and dev.type == "cpu":
                gen.set_state(self._rng_state.cpu())
            else:
                gen.manual_seed(self.seed * 1_000_003 + 17)
            self._gen, self._gen_device = gen, dev
        return self._gen

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # noqa: D102
        if (
            self._gen is not None
            and self._gen_device is not None
            and self._gen_device.type == "cpu"
        ):
            self._rng_state = self._gen.get_state().clone()
        return super().state_dict(*args, **kwargs)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001
        key = prefix + "_rng_state"
        if key in state_dict:
            self._rng_state = torch.empty_like(state_dict[key])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._gen = None

    @contextlib.contextmanager
    def _evaluating(self) -> Iterator[None]:
        """Eval mode and no gradient for the duration; each module's mode is restored."""
        if self._all_modules is None:
            self._all_modules = list(self.modules())
        modes = [m.training for m in self._all_modules]
        if any(modes):
            self.eval()
        try:
            with torch.no_grad():
                yield
        finally:
            if any(modes):
                for m, mode in zip(self._all_modules, modes):
                    m.training = mode

    def _inputs(self, state: Tensor, action: Tensor) -> Tensor:
        return torch.cat([state, action], dim=-1)

    # ------------------------------------------------------------------ normalisation
    @torch.no_grad()
    def fit_normalization(
        self, states: Tensor, actions: Tensor, next_states: Tensor, min_rel: float = 1e-2
    ) -> None:
        """Set the continuous-variable scaling from one-step data (flat ``[B, Ds]``,
        ``[B, Da]``, ``[B, Ds]``); a no-op unless ``config.normalize``.

        Continuous input columns are standardised (mean, std); each continuous head
        predicts ``(s' - s) / delta_scale`` with ``delta_scale`` the per-dimension std of
        the change, floored at ``min_rel`` times the input std (so that a variable that
        never moves still gets a finite scale). Categorical columns stay unscaled.
        """
        if not self.normalizing:
            return
        inputs = self._inputs(states, actions).float()
        shift = torch.zeros_like(self._in_shift)
        scale = torch.ones_like(self._in_scale)
        delta = torch.ones_like(self._delta_scale)
        variables = list(self.spec.state) + list(self.spec.action)
        slices = self.spec.state_slices() + [
            slice(s.start + self.spec.state_width, s.stop + self.spec.state_width)
            for s in self.spec.action_slices()
        ]
        for var, sl in zip(variables, slices):
            if var.kind == "continuous":
                col = inputs[:, sl]
                shift[sl] = col.mean(0)
                scale[sl] = col.std(0).clamp_min(1e-6)
        for sl in self._cont_state:
            change = (next_states[:, sl] - states[:, sl]).float()
            delta[sl] = change.std(0).clamp_min(1e-12).maximum(min_rel * scale[sl])
        self._in_shift.copy_(shift.to(self._in_shift.device))
        self._in_scale.copy_(scale.to(self._in_scale.device))
        self._delta_scale.copy_(delta.to(self._delta_scale.device))

    def _model_inputs(self, inputs: Tensor) -> Tensor:
        """Flat inputs as :meth:`_step` sees them (standardised when normalising)."""
        if not self.normalizing:
            return inputs
        return (inputs - self._in_shift) / self._in_scale

    def _forward(self, inputs: Tensor, train: bool) -> StepOutput:
        """:meth:`_step` in data units: normalised inputs in, continuous heads' change
        predictions turned back into next-state means and stds (when normalising)."""
        if not self.normalizing:
            return self._step(inputs, train)
        out = self._step(self._model_inputs(inputs), train)
        params = list(out.params)
        k = 0
        for j, var in enumerate(self.spec.state):
            if var.kind == "continuous":
                sl = self._cont_state[k]
                k += 1
                mean, std = params[j]
                d = self._delta_scale[sl]
                params[j] = (inputs[:, sl] + d * mean, d * std)
        out.params = params
        return out

    # ------------------------------------------------------------------ subclass API
    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        """One prediction step on flat inputs ``[B, Ds + Da]`` (state then action); when
        ``normalizing``, inputs are standardised and continuous heads predict scaled
        changes (see :meth:`_forward`)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ protocol
    def loss(self, batch: SequenceBatch) -> tuple[Tensor, dict[str, float]]:
        """Training loss of an n-step open-loop roll-out (spec §2) and scalar logs.

        Puts the model in training mode. Step 1 uses the true s_t; later steps use the
        model's own hard Gumbel-softmax samples (straight-through) of its predictions.
        Per step: mean NLL over batch and variables plus the model's weighted terms; the
        total is averaged over the steps.
        """
        batch.validate(self.spec)
        self.train()
        H = batch.horizon
        state = batch.state
        pred_sum = torch.zeros((), device=state.device)
        aux_sum: dict[str, Tensor] = {}
        coefs: dict[str, float] = {}
        correct = torch.zeros((), device=state.device)
        count = 0
        codes = []
        with self._shared_tables():
            for t in range(H):
                out = self._forward(self._inputs(state, batch.actions[:, t]), train=True)
                target = batch.next_states[:, t]
                pred_sum = pred_sum + variable_nll(self.spec, out.params, target).mean()
                for key, (coef, value) in out.aux.items():
                    aux_sum[key] = aux_sum[key] + value if key in aux_sum else value
                    coefs[key] = coef
                with torch.no_grad():
                    ok = Prediction(self.spec, out.params).correct(target)
                    correct = correct + ok.sum()
                    count += ok.numel()
                if out.codes is not None:
                    codes.append(out.codes)
                if t < H - 1:
                    state = self._sample_next(out.params)
                    if not getattr(self.config, "rollout_grad", True):
                        state = state.detach()
        total = pred_sum / H
        logs: dict[str, float] = {"pred_loss": float(pred_sum.detach()) / H}
        for key, value in aux_sum.items():
            total = total + coefs[key] * value / H
            logs[key] = float(value.detach()) / H
        logs["loss"] = float(total.detach())
        if count:
            logs["accuracy"] = float(correct) / count
        if codes and self.has_codes:
            used = torch.bincount(torch.cat(codes))
            logs["codes_used"] = float((used > 0).sum())
        return total, logs

    def _shared_tables(self, key: tuple | None = None) -> contextlib.ExitStack:
        """Let every module with lookup tables reuse them across the steps of one call (and,
        in evaluation, across calls: :mod:`fcdl_model.table_cache`). ``key``: the
        weights key when the caller computed it already."""
        from .table_cache import weights_key

        if self._table_modules is None:
            self._table_modules = [m for m in self.modules() if hasattr(m, "shared_tables")]
        evaluating = not self.training and not torch.is_grad_enabled()
        if not evaluating:
            key = None
        elif self._table_modules and key is None:
            key = weights_key(self)  # once per call, for every module below
        stack = contextlib.ExitStack()
        for mod in self._table_modules:
            stack.enter_context(mod.shared_tables(key))
        return stack

    def _sample_next(self, params: list[tuple[Tensor, ...]]) -> Tensor:
        """Training-mode roll-out input: straight-through hard Gumbel-softmax samples for
        categorical variables (value exactly one-hot), mean or reparameterised sample for
        continuous ones."""
        gen = self.generator()
        tau = float(getattr(self.config, "rollout_tau", 1.0))
        parts = []
        for var, p in zip(self.spec.state, params):
            if var.kind == "categorical":
                logits = p[0]
                u = torch.rand(logits.shape, generator=gen, device=logits.device)
                g = -torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7)))
                soft = torch.softmax((logits + g) / tau, dim=-1)
                hard = Fn.one_hot(soft.argmax(-1), var.n).to(soft.dtype)
                parts.append(hard + (soft - soft.detach()))
            else:
                mean, std = p
                if getattr(self.config, "learn_std", False):
                    eps = torch.randn(mean.shape, generator=gen, device=mean.device)
                    parts.append(mean + std * eps)
                else:
                    parts.append(mean)
        return torch.cat(parts, dim=-1)

    def predict(self, state: Tensor, action: Tensor) -> Prediction:
        """One-step prediction in eval mode (no gradient) with the code/graph used."""
        with self._evaluating(), self._shared_tables():
            out = self._forward(self._inputs(state, action), train=False)
            return self._to_prediction(out, state.shape[0], state.device)

    def _to_prediction(self, out: StepOutput, B: int, device: torch.device) -> Prediction:
        codes = out.codes
        if codes is None:
            codes = torch.full((B,), -1, dtype=torch.long, device=device)
        adj = out.adjacency
        if adj is None:
            adj = self.default_graph(B, device)
        return Prediction(self.spec, out.params, codes, adj)

    def default_graph(self, B: int, device: torch.device) -> Tensor:
        """Graph reported by models without a sample-specific graph: dense (all inputs)."""
        return torch.ones(B, self.N, self.Nin, dtype=torch.bool, device=device)

    def local_graph(self, state: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """``(codes [B] long (-1 without codes), adjacency bool [B, N, N+M])`` in eval mode."""
        pred = self.predict(state, action)
        return pred.codes, pred.adjacency

    def rollout(
        self, state: Tensor, actions: Tensor, return_graphs: bool = False
    ) -> RolloutResult:
        """Open-loop roll-out in eval mode, feeding the most likely values back.

        ``state`` is ``[B, Ds]`` or ``[1, Ds]`` (shared start); ``actions`` ``[B, H, Da]``.
        When every variable is categorical, identical (state, action) rows are computed
        once, and without graphs the next states of rows seen in earlier calls under the
        same weights come from the roll-out memo (:mod:`fcdl_model.rollout_memo`); both
        are exact in eval mode, where every row is processed independently.
        """
        from .table_cache import weights_key

        B, H = actions.shape[0], actions.shape[1]
        if state.dim() == 1:
            state = state[None]
        if state.shape[0] == 1 and B != 1:
            state = state.expand(B, -1)
        if state.shape[0] != B:
            raise ValueError(f"rollout: {state.shape[0]} start states for {B} action sequences")
        states, codes, adjs = [], [], []
        with self._evaluating():
            key = weights_key(self)  # once per call: tables and memo
            memo = None if return_graphs else self.rollout_memo
            if memo is not None:  # rows of other dtypes or devices are other rows
                memo.sync((key, state.dtype, state.device))
            with self._shared_tables(key):
                cur = state
                for t in range(H):
                    inputs = self._inputs(cur, actions[:, t])
                    nxt = None if memo is None else self._memo_step(inputs, memo)
                    if nxt is None:
                        out, inverse = self._step_unique(inputs)
                        nxt = Prediction(self.spec, out.params).mode()
                        if inverse is not None:
                            nxt = nxt[inverse]
                        if return_graphs:
                            p = self._to_prediction(out, int(out.params[0][0].shape[0]),
                                                    nxt.device)  # fmt: skip
                            c, a = p.codes, p.adjacency
                            if inverse is not None:
                                c, a = c[inverse], a[inverse]
                            codes.append(c)
                            adjs.append(a)
                    states.append(nxt)
                    cur = nxt
        res = RolloutResult(torch.stack(states, dim=1))
        if return_graphs:
            res.codes = torch.stack(codes, dim=1)
            res.adjacency = torch.stack(adjs, dim=1)
        return res

    def _keys(self, inputs: Tensor) -> Tensor | None:
        """Integer key per row of all-categorical exact one-hot inputs, else None."""
        keyer = self._row_keys
        if keyer is None or (keyer.ok and keyer.block.device != inputs.device):
            keyer = self._row_keys = RowKeys(self.spec, inputs.device)
        return keyer(inputs)

    def _memo_step(self, inputs: Tensor, memo: RolloutMemo) -> Tensor | None:
        """Most likely next states, computed only for rows unknown to ``memo``; None when
        the rows have no keys or are too many for the memo."""
        key = self._keys(inputs)
        if key is None:
            return None
        uniq, inverse = torch.unique(key, return_inverse=True)
        if uniq.shape[0] > memo.capacity:
            return None
        slots, miss = memo.lookup(uniq)
        if miss:
            first = first_rows(inverse, uniq.shape[0])
            pick = torch.tensor(miss, device=inputs.device)
            out = self._forward(inputs[first[pick]], train=False)
            new = memo.store(uniq[pick], Prediction(self.spec, out.params).mode())
            for i, s in zip(miss, new):
                slots[i] = s
        return memo.values(torch.tensor(slots, device=inputs.device)[inverse])

    def _step_unique(self, inputs: Tensor) -> tuple[StepOutput, Tensor | None]:
        """Eval step on the distinct rows of ``inputs``; returns the inverse index."""
        B = inputs.shape[0]
        if B < 2:
            return self._forward(inputs, train=False), None
        key = self._keys(inputs)
        if key is not None:
            uniq, inverse = torch.unique(key, return_inverse=True)
            if uniq.shape[0] == B:
                return self._forward(inputs, train=False), None
            rows = inputs[first_rows(inverse, uniq.shape[0])]
        elif self._cont_state or any(v.kind == "continuous" for v in self.spec.action):
            return self._forward(inputs, train=False), None  # continuous rows rarely repeat
        else:
            rows, inverse = torch.unique(inputs, dim=0, return_inverse=True)
            if rows.shape[0] == B:
                return self._forward(inputs, train=False), None
        return self._forward(rows, train=False), inverse

    # ------------------------------------------------------------------ training helper
    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimizer updates (those that require a gradient)."""
        return [p for p in self.parameters() if p.requires_grad]

    def make_optimizer(self) -> torch.optim.Optimizer | None:
        """Adam with the configured learning rate (spec §3.4), None without trainable
        parameters. The ``foreach`` kernels: bit-identical to the per-parameter loop and ~40 %
        faster per step on CPU (fused Adam is faster still but rounds differently)."""
        params = self.trainable_parameters()
        if not params:
            return None
        return torch.optim.Adam(params, lr=float(self.config.lr), foreach=True)

    def observe_held_out(self, batch: SequenceBatch) -> None:
        """Take a batch of held-out (eval-split) sequences; see :attr:`held_out_every`."""

    def observe_data(self, buffer: Any) -> None:
        """See the replay buffer after new episodes arrived; see :attr:`wants_data`."""

    def train_step(
        self, batch: SequenceBatch, optimizer: torch.optim.Optimizer
    ) -> dict[str, float]:
        """One gradient update: loss, backward, global-norm clip, optimizer step."""
        optimizer.zero_grad(set_to_none=True)
        loss, logs = self.loss(batch)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(
            self.trainable_parameters(), float(self.config.grad_clip_norm)
        )
        optimizer.step()
        logs["grad_norm"] = float(norm)
        return logs


class RowKeys:
    """Integer key per row of all-categorical flat inputs (state then action), computed with
    a few whole-batch ops: ``None`` when a variable is continuous, the key space exceeds
    int64, or a row is not exactly one-hot in every block."""

    def __init__(self, spec: FactoredSpec, device: torch.device) -> None:
        variables = list(spec.state) + list(spec.action)
        self.ok = all(v.kind == "categorical" for v in variables)
        total = 1
        for v in variables:
            total *= v.n if v.kind == "categorical" else 1
        self.ok = self.ok and total < 2**62
        if not self.ok:
            return
        width = sum(v.n for v in variables)
        block = torch.zeros(width, len(variables))
        cls = torch.zeros(width)
        mult = torch.ones(len(variables), dtype=torch.long)
        start = 0
        for k, v in enumerate(variables):
            block[start : start + v.n, k] = 1.0
            cls[start : start + v.n] = torch.arange(v.n, dtype=torch.float32)
            start += v.n
        for k in range(len(variables) - 2, -1, -1):  # mixed radix, first variable most significant
            mult[k] = mult[k + 1] * variables[k + 1].n
        self.block = block.to(device)
        self.cls_block = (cls[:, None] * block).to(device)
        self.mult = mult.to(device)

    def __call__(self, inputs: Tensor) -> Tensor | None:
        if not self.ok or not bool(((inputs == 0) | (inputs == 1)).all()):
            return None
        x = inputs.float()
        if not bool((x @ self.block == 1).all()):
            return None
        idx = (x @ self.cls_block).round_().long()  # the class of every block
        return (idx * self.mult).sum(-1)
