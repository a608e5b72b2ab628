"""CDL's own dynamics network (spec cdl_baseline.md §1.1), written for this framework.

For every next-state variable j and every input i (state variables, then action variables)
a separate feature network ``f_ji``: ``Linear(w_i -> F0) -> ReLU -> Linear -> ... -> F_last``
(ReLU between layers, none after the last). Head j aggregates the features of the inputs
its mask allows by an element-wise max (excluded inputs count as -inf), then generative
layers (ReLU after each) and a per-variable output layer. Weights ~ U(+-sqrt(6/out)),
biases ~ U(+-1/sqrt(out)) (CDL's initialisation: Kaiming-uniform on ``[in, out]`` tensors).

Speed without changing results: a categorical input given exactly one-hot takes one of
n_i values, so ``f_ji`` of every class is a table computed once per call (or, in
evaluation, once per weights: :mod:`fcdl_model.table_cache`) and looked up. When such a
state input needs a gradient (straight-through samples of training roll-outs; actions
never do), a zero-valued
term ``(x - sg(x)) J[c]`` with the per-class Jacobian ``J[c, k] = df_ji/dx_k`` at class c
(forward-mode through the feature layers) supplies the exact input gradient.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from .. import table_cache
from ..base import exact_one_hot
from ..masked import uniform_


def _layer(
    shape_in: tuple[int, ...], n_out: int, gen: torch.Generator
) -> tuple[nn.Parameter, nn.Parameter]:
    """Weight ``[*shape_in, n_out]`` and bias ``[*shape_in[:-1], 1, n_out]`` (CDL init)."""
    w = uniform_(nn.Parameter(torch.empty(*shape_in, n_out)), math.sqrt(6 / n_out), gen)
    b = uniform_(nn.Parameter(torch.empty(*shape_in[:-1], 1, n_out)), 1 / math.sqrt(n_out), gen)
    return w, b


class CDLNetwork(nn.Module):
    """Per-(output, input) feature networks, masked element-wise max, generative heads."""

    def __init__(
        self,
        spec: FactoredSpec,
        feature_dims: Sequence[int],
        generative_dims: Sequence[int],
        generator: torch.Generator,
        learn_std: bool = False,
    ) -> None:
        super().__init__()
        gen = generator
        self.spec = spec
        self.N = spec.num_state
        variables = list(spec.state) + list(spec.action)
        self.variables = variables
        self.Nin = len(variables)
        self.learn_std = bool(learn_std)
        fd = [int(d) for d in feature_dims]
        gd = [int(d) for d in generative_dims]
        self.F = fd[-1]
        starts, s = [], 0
        for v in variables:
            starts.append(s)
            s += v.width
        self.slices = [slice(a, a + v.width) for a, v in zip(starts, variables)]
        # first feature layer: one per input, stacked over the heads j: [N, w_i, F0]
        self.w1, self.b1 = nn.ParameterList(), nn.ParameterList()
        for v in variables:
            w, b = _layer((self.N, v.width), fd[0], gen)
            self.w1.append(w)
            self.b1.append(b)
        # later feature layers: one per (head j, input i) pair, drawn as one
        # [N, Nin, F_{k-1}, F_k] tensor and kept per input i ([N, F_{k-1}, F_k]): a slice
        # of one parameter would cost its backward a zero-filled full-size gradient per input
        self.fw, self.fb = nn.ModuleList(), nn.ModuleList()
        for a, b_ in zip(fd[:-1], fd[1:]):
            w, b = _layer((self.N, self.Nin, a), b_, gen)
            self.fw.append(
                nn.ParameterList(nn.Parameter(w.data[:, i].clone()) for i in range(self.Nin))
            )
            self.fb.append(
                nn.ParameterList(nn.Parameter(b.data[:, i].clone()) for i in range(self.Nin))
            )
        # generative layers per head: [N, G_{k-1}, G_k]
        self.gw, self.gb = nn.ParameterList(), nn.ParameterList()
        prev = fd[-1]
        for d in gd:
            w, b = _layer((self.N, prev), d, gen)
            self.gw.append(w)
            self.gb.append(b)
            prev = d
        self.out_width = [
            v.n if v.kind == "categorical" else v.dim * (2 if learn_std else 1) for v in spec.state
        ]
        self.ow, self.ob = nn.ParameterList(), nn.ParameterList()
        for o in self.out_width:
            w, b = _layer((prev,), o, gen)
            self.ow.append(w)
            self.ob.append(nn.Parameter(b.data.reshape(o)))
        self._cache: dict | None = None

    # ------------------------------------------------------------------ tables
    def shared_tables(self, key: tuple | None = None) -> contextlib.AbstractContextManager[None]:
        """Reuse the per-class feature tables within a call (evaluation: across calls)."""
        return table_cache.shared_tables(self, key)

    def _deep(self, h: Tensor, i: int) -> Tensor:
        """Feature layers 2.. of input i for every head: ``h [N, R, F0] -> [N, R, F]``."""
        for k, (w, b) in enumerate(zip(self.fw, self.fb)):
            h = torch.baddbmm(b[i], h, w[i])
            if k < len(self.fw) - 1:
                h = torch.relu(h)
        return h

    def _table(self, i: int, with_jacobian: bool) -> tuple[Tensor, Tensor | None]:
        """Feature of every class of categorical input i, ``[n, N, F]``, and (on request,
        detached) the per-class Jacobian ``[n, n, N*F]`` (class c, input component k)."""
        cache = self._cache
        key = ("t", i)
        if cache is not None and key in cache and (not with_jacobian or cache[key][1] is not None):
            return cache[key]
        w1, b1 = self.w1[i], self.b1[i]  # [N, n, F0], [N, 1, F0]
        pre = w1 + b1
        # [n, N, F], contiguous: the lookups gather whole rows (2.5x faster than from the view)
        table = self._deep(torch.relu(pre), i).transpose(0, 1).contiguous()
        jac = None
        if with_jacobian:
            with torch.no_grad():
                n, N = w1.shape[1], self.N
                # tangent of layer 1 at class c along component k: relu'(pre_c) * w1[k]
                t = (pre > 0)[:, :, None, :] * w1[:, None, :, :]  # [N, c, k, F0]
                t = t.reshape(N, n * n, -1)
                h = torch.relu(pre)
                for k, (w, b) in enumerate(zip(self.fw, self.fb)):
                    pre_k = torch.baddbmm(b[i], h, w[i])
                    t = torch.bmm(t, w[i])
                    if k < len(self.fw) - 1:
                        on = pre_k > 0
                        h = pre_k * on
                        t = t * on.repeat_interleave(n, dim=1)
                jac = t.reshape(N, n, n, -1).permute(1, 2, 0, 3).reshape(n, n, -1)
        if cache is not None:
            cache[key] = (table, jac)
        return table, jac

    # ------------------------------------------------------------------ forward
    def features(self, inputs: Tensor, force_dense: bool = False) -> list[Tensor]:
        """Features of every (head j, input i) pair: one ``[B, N, F]`` tensor per input i."""
        B = inputs.shape[0]
        feats = []
        for i, (v, sl) in enumerate(zip(self.variables, self.slices)):
            x = inputs[:, sl]
            if v.kind == "categorical" and not force_dense and exact_one_hot(x):
                # only state inputs carry gradient: an action slice of a concatenation
                # that requires grad has nowhere to send it (the Jacobian term of the
                # 50-way action was a third of an update, and exactly zero in value)
                needs_grad = i < self.N and x.requires_grad and torch.is_grad_enabled()
                table, jac = self._table(i, needs_grad)
                cls = x.detach().argmax(-1)
                f = table.index_select(0, cls)  # [B, N, F]
                if needs_grad:
                    hot = x.detach()
                    d = x - hot  # exactly zero; carries the input gradient
                    outer = (hot[:, :, None] * d[:, None, :]).reshape(B, -1)
                    # the term added inside the matmul, in place on the fresh lookup
                    f.view(B, -1).addmm_(outer, jac.reshape(-1, jac.shape[-1]))
                feats.append(f)
            else:
                h = torch.relu(torch.baddbmm(self.b1[i], x[None].expand(self.N, -1, -1),
                                             self.w1[i]))  # fmt: skip
                feats.append(self._deep(h, i).transpose(0, 1))
        return feats

    def heads(self, feats: Sequence[Tensor], mask: Tensor) -> list[Tensor]:
        """Per-variable raw outputs from the pair features (one ``[B, N, F]`` per input) and
        a mask ``[N, Nin]`` or ``[B, N, Nin]`` (bool or 0/1): element-wise max over the
        allowed inputs, generative layers, output layer."""
        allowed = mask > 0.5 if mask.dtype != torch.bool else mask
        if allowed.dim() == 2:
            allowed = allowed[None]
        h = masked_max(allowed, feats).transpose(0, 1)  # [N, B, F]
        for w, b in zip(self.gw, self.gb):
            h = torch.relu(torch.baddbmm(b, h, w))
        # unbind, not h[j]: one stacking backward instead of a zero-filled [N, B, G] per head
        return [torch.addmm(b, x, w) for x, w, b in zip(h.unbind(0), self.ow, self.ob)]


class _MaskedMax(torch.autograd.Function):
    """Element-wise max over the inputs each head may use; the gradient goes to the input
    that attained the max. A running in-place max over the per-input ``[B, N, F]`` tensors
    (exactly ``amax`` of the stacked ``-inf``-filled features), and in backward each input's
    gradient where it equals the max (``amax``'s gradient where nothing ties; with ties every
    tied input gets it). Cheaper than stacking into ``[B, Nin, N, F]`` or tracking the
    arg-max in forward (one pass per unmasked input instead of four).

    Masks are applied as float factors and offsets (``f + 0`` or ``-inf``; the gradient times
    ``1.0`` or ``0.0``): the same values as ``masked_fill`` / ``where`` on bool masks (up to
    the sign of a zero gradient), which measured several times slower on the project's
    2-core CPU."""

    @staticmethod
    def forward(ctx, allowed: Tensor, *feats: Tensor) -> Tensor:  # noqa: ANN001
        best = None
        keeps: list[Tensor | None] = []
        for i, f in enumerate(feats):
            keep = allowed[..., i, None]  # [B|1, N, 1]
            if bool(keep.all()):
                keeps.append(None)
                cand = f
            else:
                keeps.append(keep.to(f.dtype))
                cand = f + torch.zeros_like(keeps[-1]).masked_fill_(~keep, float("-inf"))
            if best is None:
                best = cand.clone() if cand is f else cand  # never an input as the output
            else:
                torch.maximum(best, cand, out=best)
        ctx.keeps = keeps
        ctx.save_for_backward(best, *feats)
        return best

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        best, *feats = ctx.saved_tensors
        out: list[Tensor | None] = [None]
        grad = grad.contiguous()  # one copy instead of a strided read per input
        for i, f in enumerate(feats):
            if not ctx.needs_input_grad[i + 1]:
                out.append(None)
                continue
            hit = torch.eq(f, best, out=torch.empty_like(f))  # 1.0 where f attains the max
            if ctx.keeps[i] is not None:
                hit.mul_(ctx.keeps[i])
            out.append(hit.mul_(grad))
        return tuple(out)


def masked_max(allowed: Tensor, feats: Sequence[Tensor]) -> Tensor:
    """``max`` over the inputs ``allowed [B|1, N, Nin]`` permits of ``feats`` (one
    ``[B, N, F]`` per input), ``[B, N, F]``; every head must allow at least one input."""
    if not 0 < len(feats) < 256:
        raise ValueError(f"1 to 255 inputs, got {len(feats)}")
    return _MaskedMax.apply(allowed, *feats)
