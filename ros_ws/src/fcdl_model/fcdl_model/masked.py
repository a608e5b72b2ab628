"""The shared masked per-variable network block (FCDL, NCD, Oracle, Modular).

Structure (spec §1.1, §1.6): one feature layer per input variable
``phi_i = ReLU(x_i W_i + b_i)`` (or the raw input when ``feature_dim`` is None), then one
head per next-state variable j whose first layer sees the concatenation of the input
features, each whole feature multiplied by the mask entry ``A[j, i]``, followed by
generative layers and a per-variable output layer. Optionally an unmasked linear
"dense consumer" (no bias) of the concatenated features (the VQ encoder's / NCD auxiliary
net's first layer) and per-head label inputs (code labeling).

Speed, without changing results (up to float rounding):

* The head's first layer is a sum over input blocks, ``h_j = sum_i A[j,i] phi_i W_ji``.
* For a categorical input given exactly one-hot, ``phi_i W_ji`` takes one of ``n_i`` values:
  the block computes the table ``T_i = ReLU(W_i + b_i) [W_i1 .. W_iN | W_i^dense]`` once
  per call and the forward is ``x_i T_i`` (a lookup written as a small matmul); masking a
  whole input feature equals masking the one-hot input, so all heads are one batched
  matmul of masked one-hot inputs (``[N, B, sum n_i] @ [N, sum n_i, H]``).
* Parameter gradients through the table are exact. When the one-hot input itself needs a
  gradient (straight-through samples in training roll-outs), a zero-valued correction term
  built from the per-class Jacobian ``W_i diag(ReLU'(pre_c)) W_cat`` gives the exact input
  gradient of the dense computation.
* Inputs that are not exactly one-hot (noisy sensors, continuous variables) take the dense
  path (features, then per-input projections).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as Fn
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from . import table_cache
from .base import exact_one_hot


def uniform_(t: Tensor, bound: float, gen: torch.Generator) -> Tensor:
    """In-place U(-bound, bound) from an explicit generator."""
    with torch.no_grad():
        t.uniform_(-bound, bound, generator=gen)
    return t


@dataclass
class Features:
    """Result of :meth:`MaskedBlock.features` (consumed by :meth:`MaskedBlock.heads`)."""

    # linear terms: (inputs [B, g, c], table [g, c, O], group index)
    terms: list[tuple[Tensor, Tensor, int]]
    # lookup terms: exactly one-hot inputs without input gradient, as
    # (class index [B, g], table [g, c, O], group index); summed with embedding_bag
    lookups: list[tuple[Tensor, Tensor, int]]
    # gradient-only terms of one-hot inputs that need an input gradient:
    # (d [B, g, n] = x - sg(x) (exactly zero), one-hot [B, g, n], Jacobian [g, n*n, O], group)
    grad_terms: list[tuple[Tensor, Tensor, Tensor, int]]
    # dense terms: (head projections [B, g, N, H], group index)
    dense: list[tuple[Tensor, int]]
    # dense-consumer pre-activation [B, E] (None without a dense consumer)
    consumer: Tensor | None
    batch: int


class _OneHotInputGrad(torch.autograd.Function):
    """Zero-valued term whose gradient w.r.t. ``d`` is the exact input gradient of the
    masked first head layer at one-hot inputs.

    Forward: zeros ``[N, B, H]``. Backward: ``dL/dd[b,i,k] = sum_j m[j,b,i]
    sum_h g[j,b,h] J[j, (i, c_b, k), h]`` with ``J[j, (i, c, k)] = W_i[k] diag(ReLU'(pre_ic))
    W_ji`` (c_b = the sample's class). The mask gets no gradient: the term is identically
    zero whatever the mask.
    """

    @staticmethod
    def forward(ctx, d: Tensor, onehot: Tensor, m: Tensor, jh: Tensor) -> Tensor:  # noqa: ANN001
        ctx.save_for_backward(onehot, m, jh)
        return d.new_zeros(jh.shape[0], d.shape[0], jh.shape[2])

    @staticmethod
    def backward(ctx, grad: Tensor):  # noqa: ANN001, ANN205
        onehot, m, jh = ctx.saved_tensors
        N, B = grad.shape[0], grad.shape[1]
        g, n = onehot.shape[1], onehot.shape[2]
        t = torch.bmm(grad, jh.transpose(1, 2)).view(N, B, g, n, n)  # [N, B, g, c, k]
        cls = onehot.argmax(-1)[None, :, :, None, None].expand(N, B, g, 1, n)
        t = t.gather(3, cls).squeeze(3)  # the sample's class c
        return (t * m[..., None]).sum(0), None, None, None


class MaskedBlock(nn.Module):
    """Per-input features -> masked per-variable heads, built from a ``FactoredSpec``.

    ``head_dims[0]`` is the width of the masked first ("sa") layer, the rest are the
    generative layers. ``dense_out`` > 0 adds the unmasked dense consumer. ``label_dim`` > 0
    adds label inputs to every head's first layer (``[B, L]`` shared or ``[B, N, L]`` per
    head).
    """

    def __init__(
        self,
        spec: FactoredSpec,
        *,
        feature_dim: int | None,
        head_dims: Sequence[int],
        generator: torch.Generator,
        dense_out: int = 0,
        label_dim: int = 0,
        learn_std: bool = False,
        log_std_min: float = -10.0,
        log_std_max: float = -5.0,
    ) -> None:
        super().__init__()
        if not head_dims:
            raise ValueError("head_dims must not be empty")
        self.spec = spec
        self.N = spec.num_state
        variables = list(spec.state) + list(spec.action)
        self.Nin = len(variables)
        self.feature_dim = feature_dim
        self.H1 = int(head_dims[0])
        self.E = int(dense_out)
        self.label_dim = int(label_dim)
        self.learn_std = bool(learn_std)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        gen = generator

        # ---- group inputs by (kind, width), in order of first appearance
        starts, s = [], 0
        for v in variables:
            starts.append(s)
            s += v.width
        keys: list[tuple[str, int]] = []
        members: dict[tuple[str, int], list[int]] = {}
        for i, v in enumerate(variables):
            k = (v.kind, v.width)
            if k not in members:
                keys.append(k)
                members[k] = []
            members[k].append(i)
        self.group_kinds = [k[0] for k in keys]
        self.group_widths = [k[1] for k in keys]
        self.group_sizes = [len(members[k]) for k in keys]
        self.group_has_state = [any(i < self.N for i in members[k]) for k in keys]
        # contiguous input positions -> slices instead of index_select on masks
        self.group_slices = [
            (members[k][0], members[k][-1] + 1)
            if members[k] == list(range(members[k][0], members[k][-1] + 1))
            else None
            for k in keys
        ]
        self.feat_w = nn.ParameterList()
        self.feat_b = nn.ParameterList()
        self.sa_w = nn.ParameterList()
        fin_total = 0
        for gi, k in enumerate(keys):
            pos = members[k]
            w = k[1]
            cols = torch.tensor([starts[i] + c for i in pos for c in range(w)], dtype=torch.long)
            self.register_buffer(f"_cols{gi}", cols, persistent=False)
            self.register_buffer(
                f"_pos{gi}", torch.tensor(pos, dtype=torch.long), persistent=False
            )
            g = len(pos)
            fin = w if feature_dim is None else int(feature_dim)
            fin_total += g * fin
            if feature_dim is not None:
                F = int(feature_dim)
                self.feat_w.append(
                    uniform_(nn.Parameter(torch.empty(g, w, F)), math.sqrt(6 / F), gen)
                )
                self.feat_b.append(
                    uniform_(nn.Parameter(torch.empty(g, F)), 1 / math.sqrt(F), gen)
                )
            # one parameter per group holds the head first-layer blocks [.., :N*H1] and the
            # dense consumer's blocks [.., N*H1:] (initialised with their own bounds below)
            self.sa_w.append(nn.Parameter(torch.empty(g, fin, self.N * self.H1 + self.E)))
            uniform_(self.sa_w[gi].data[..., : self.N * self.H1], math.sqrt(6 / self.H1), gen)
        if self.E > 0:
            bound = math.sqrt(1.5 / fin_total)
            for gi in range(len(keys)):
                uniform_(self.sa_w[gi].data[..., self.N * self.H1 :], bound, gen)
        self.sa_b = uniform_(
            nn.Parameter(torch.empty(self.N, self.H1)), 1 / math.sqrt(self.H1), gen
        )
        if self.label_dim > 0:
            self.label_w = uniform_(
                nn.Parameter(torch.empty(self.N, self.label_dim, self.H1)),
                math.sqrt(6 / self.H1),
                gen,
            )
        else:
            self.label_w = None
        self._cache: dict | None = None
        self.gen_w = nn.ParameterList()
        self.gen_b = nn.ParameterList()
        dims = [int(d) for d in head_dims]
        for a, b in zip(dims[:-1], dims[1:]):
            self.gen_w.append(
                uniform_(nn.Parameter(torch.empty(self.N, a, b)), math.sqrt(6 / b), gen)
            )
            self.gen_b.append(
                uniform_(nn.Parameter(torch.empty(self.N, b)), 1 / math.sqrt(b), gen)
            )
        Hl = dims[-1]
        # ---- output layers grouped by output width
        out_w: dict[int, list[int]] = {}
        self.out_width = []
        for j, v in enumerate(spec.state):
            o = v.n if v.kind == "categorical" else v.dim * (2 if learn_std else 1)
            self.out_width.append(o)
            out_w.setdefault(o, []).append(j)
        self.out_groups = list(out_w.items())
        self.out_w_p = nn.ParameterList()
        self.out_b_p = nn.ParameterList()
        self._head_slot: list[tuple[int, int]] = [(0, 0)] * self.N
        for k, (o, heads) in enumerate(self.out_groups):
            g = len(heads)
            self.out_w_p.append(
                uniform_(nn.Parameter(torch.empty(g, Hl, o)), math.sqrt(6 / (Hl * o)), gen)
            )
            self.out_b_p.append(uniform_(nn.Parameter(torch.empty(g, o)), 1 / math.sqrt(Hl), gen))
            self.register_buffer(
                f"_heads{k}", torch.tensor(heads, dtype=torch.long), persistent=False
            )
            for slot, j in enumerate(heads):
                self._head_slot[j] = (k, slot)

    # ------------------------------------------------------------------ forward
    def features(self, inputs: Tensor, force_dense: bool = False) -> Features:
        """Per-input features and first-layer projections of flat inputs ``[B, Ds+Da]``.

        ``force_dense`` disables the table path (used by tests to check equivalence).
        """
        B = inputs.shape[0]
        NH = self.N * self.H1
        terms: list[tuple[Tensor, Tensor, int]] = []
        grad_terms: list[tuple[Tensor, Tensor, Tensor, int]] = []
        lookups: list[tuple[Tensor, Tensor, int]] = []
        dense: list[tuple[Tensor, int]] = []
        cache = self._cache
        consumer: Tensor | None = None
        for gi, (kind, w, g) in enumerate(
            zip(self.group_kinds, self.group_widths, self.group_sizes)
        ):
            cols = getattr(self, f"_cols{gi}")
            x = inputs.index_select(1, cols).view(B, g, w)
            wcat = self.sa_w[gi]
            if self.feature_dim is None:
                # identity features: the first layer is linear in x, exact for any input;
                # a one-hot input without gradient is a plain row lookup
                if (
                    kind == "categorical"
                    and not force_dense
                    and not x.requires_grad
                    and exact_one_hot(x)
                ):
                    lookups.append((x.argmax(-1), wcat, gi))
                else:
                    terms.append((x, wcat, gi))
                continue
            fw, fb = self.feat_w[gi], self.feat_b[gi]
            if kind == "categorical" and not force_dense and exact_one_hot(x):
                if cache is not None and ("table", gi) in cache:
                    table = cache[("table", gi)]
                else:
                    pre = fw + fb[:, None, :]  # [g, n, F]: pre-activation of every class
                    table = torch.bmm(torch.relu(pre), wcat)  # [g, n, O]
                    if cache is not None:
                        cache[("table", gi)] = table
                xv = x.detach()
                lookups.append((xv.argmax(-1), table, gi))
                if x.requires_grad and self.group_has_state[gi]:
                    if cache is not None and ("jac", gi) in cache:
                        jac = cache[("jac", gi)]
                    else:
                        with torch.no_grad():
                            pre = fw + fb[:, None, :]
                            r = (pre > 0).to(pre.dtype)  # [g, c, F]
                            jin = (fw[:, None, :, :] * r[:, :, None, :]).reshape(g, w * w, -1)
                            jac = torch.bmm(jin, wcat)  # [g, c*k, O]
                        if cache is not None:
                            cache[("jac", gi)] = jac
                    d = x - xv  # exactly zero; carries the input gradient
                    grad_terms.append((d, xv, jac, gi))
                    if self.E > 0:
                        q = (xv[..., :, None] * d[..., None, :]).reshape(B, g * w * w)
                        part = q @ jac[..., NH:].reshape(g * w * w, self.E)
                        consumer = part if consumer is None else consumer + part
            else:
                feat = torch.relu(torch.einsum("bgw,gwf->bgf", x, fw) + fb)
                proj = torch.einsum("bgf,gfo->bgo", feat, wcat)
                dense.append((proj[..., :NH].reshape(B, g, self.N, self.H1), gi))
                if self.E > 0:
                    part = proj[..., NH:].sum(1)
                    consumer = part if consumer is None else consumer + part
        if self.E > 0:
            for x, table, _ in terms:
                part = x.reshape(B, -1) @ table[..., NH:].reshape(-1, self.E)
                consumer = part if consumer is None else consumer + part
            if lookups:
                part = self._lookup_sum(lookups, None, B, NH, self.E)
                consumer = part if consumer is None else consumer + part
        return Features(terms, lookups, grad_terms, dense, consumer, B)

    def _lookup_sum(
        self,
        lookups: list[tuple[Tensor, Tensor, int]],
        weights: Tensor | None,
        B: int,
        start: int,
        width: int,
        bags: int = 1,
    ) -> Tensor:
        """Sum over inputs of the table rows of their classes, columns ``start ..
        start + width`` viewed as ``bags`` blocks (heads) of ``width / bags``:
        ``out[bag, b] = sum_i weights[bag, b, i] * table_i[class_bi, bag block]``.
        Returns ``[B, width]`` for one bag, else ``[bags, B, width / bags]``."""
        key = ("lookup", start, width, bags, tuple(gi for _, _, gi in lookups))
        cache = self._cache
        prepared = None if cache is None else cache.get(key)
        if prepared is None:  # row offsets and the stacked table (fixed while tables are)
            offs, rows, offset = [], [], 0
            for cls, table, _ in lookups:
                g, c = table.shape[0], table.shape[1]
                offs.append(offset + c * torch.arange(g, device=cls.device))
                rows.append(table[..., start : start + width].reshape(g * c, bags, -1))
                offset += g * c
            tab = rows[0] if len(rows) == 1 else torch.cat(rows, dim=0)  # [C, bags, w]
            if bags == 1:
                tab = tab[:, 0]
            else:
                tab = tab.permute(1, 0, 2).reshape(bags * offset, -1)
                offs = [
                    o[None] + offset * torch.arange(bags, device=o.device)[:, None] for o in offs
                ]
            prepared = (offs, tab)
            if cache is not None:
                cache[key] = prepared
        offs, tab = prepared
        if bags == 1:
            idx = [cls + o for (cls, _, _), o in zip(lookups, offs)]
            ix = idx[0] if len(idx) == 1 else torch.cat(idx, dim=1)  # [B, G]
            return Fn.embedding_bag(ix, tab, mode="sum", per_sample_weights=None)
        idx = [cls[None] + o[:, None, :] for (cls, _, _), o in zip(lookups, offs)]
        ixb = idx[0] if len(idx) == 1 else torch.cat(idx, dim=2)  # [bags, B, G]
        w = None if weights is None else weights.reshape(bags * B, -1)
        out = Fn.embedding_bag(ixb.reshape(bags * B, -1), tab, mode="sum", per_sample_weights=w)
        return out.view(bags, B, -1)

    def shared_tables(self, key: tuple | None = None) -> contextlib.AbstractContextManager[None]:
        """Compute the lookup tables once for several calls with unchanged parameters: the
        steps of one training call (gradients from every step flow through them), or every
        evaluation call until the weights change (:mod:`fcdl_model.table_cache`)."""
        return table_cache.shared_tables(self, key)

    def _group_cols(self, mask: Tensor, gi: int) -> Tensor:
        """Mask columns of group ``gi`` (last dim)."""
        sl = self.group_slices[gi]
        if sl is not None:
            return mask[..., sl[0] : sl[1]]
        return mask.index_select(-1, getattr(self, f"_pos{gi}"))

    def _linear_terms(
        self,
        terms: list[tuple[Tensor, Tensor, int]],
        mask: Tensor | None,
        mask_t: Tensor | None,
        bias: Tensor | None,
    ) -> Tensor:
        """Sum of masked table products of the terms, ``[N, B, H]`` (+ bias)."""
        N, H1 = self.N, self.H1
        NH = N * H1
        xs, ths = [], []
        B = terms[0][0].shape[0]
        for x, table, gi in terms:
            g, c = x.shape[1], x.shape[2]
            th = table[..., :NH].reshape(g * c, N, H1)  # [g*c, N, H]
            if mask_t is not None:
                m = self._group_cols(mask_t, gi)  # [N, B, g]
                xs.append((x[None] * m[..., None]).reshape(N, B, g * c))
                ths.append(th.permute(1, 0, 2))
            else:
                if mask is not None:  # shared mask [N, Nin]: mask the table rows
                    m = self._group_cols(mask, gi)  # [N, g]
                    th = th * m.t().repeat_interleave(c, 0)[:, :, None]
                xs.append(x.reshape(B, g * c))
                ths.append(th)
        if mask_t is not None:
            xcat = xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)
            tcat = ths[0] if len(ths) == 1 else torch.cat(ths, dim=1)
            if bias is None:
                return torch.bmm(xcat, tcat)
            return torch.baddbmm(bias, xcat, tcat)
        xcat = xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)
        tcat = ths[0] if len(ths) == 1 else torch.cat(ths, dim=0)
        out = (xcat @ tcat.reshape(-1, NH)).reshape(B, N, H1).permute(1, 0, 2)
        return out if bias is None else out + bias

    def heads(
        self, feats: Features, mask: Tensor | None = None, label: Tensor | None = None
    ) -> list[tuple[Tensor, ...]]:
        """Per-variable distribution parameters given a mask.

        ``mask``: None (all inputs), ``[N, N+M]`` (shared) or ``[B, N, N+M]`` (per sample),
        float or bool; whole input features are multiplied by it.
        """
        N, H1, B = self.N, self.H1, feats.batch
        if mask is not None and mask.dtype == torch.bool:
            mask = mask.float()
        mask_t = None if mask is None or mask.dim() == 2 else mask.permute(1, 0, 2)  # [N,B,Nin]
        bias = self.sa_b[:, None, :]
        h: Tensor | None = None
        if feats.terms:
            h = self._linear_terms(feats.terms, mask, mask_t, bias)
        if feats.lookups:
            weights = None
            if mask is not None:
                parts = []
                for _, _table, gi in feats.lookups:
                    if mask_t is not None:
                        parts.append(self._group_cols(mask_t, gi))  # [N, B, g]
                    else:
                        parts.append(self._group_cols(mask, gi)[:, None, :].expand(N, B, -1))
                weights = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
                weights = weights.contiguous()
            lk = self._lookup_sum(feats.lookups, weights, B, 0, N * H1, bags=N)
            # in place on fresh results (neither is saved for backward by its producer)
            h = lk.add_(bias) if h is None else h.add_(lk)
        fresh = h is not None
        if h is None:
            h = bias.expand(N, B, H1)
        for d, onehot, jac, gi in feats.grad_terms:
            g, n = d.shape[1], d.shape[2]
            if mask_t is not None:
                m = self._group_cols(mask_t, gi)  # [N, B, g]
            elif mask is not None:
                m = self._group_cols(mask, gi)[:, None, :]
            else:
                m = d.new_ones(N, 1, g)
            jh = jac[..., : N * H1].reshape(g * n * n, N, H1).permute(1, 0, 2)
            h = h + _OneHotInputGrad.apply(d, onehot, m.detach(), jh)
        for proj, gi in feats.dense:
            if mask is None:
                part = proj.sum(1).permute(1, 0, 2)
            elif mask_t is None:
                part = torch.einsum("jg,bgjh->jbh", self._group_cols(mask, gi), proj)
            else:
                part = torch.einsum("jbg,bgjh->jbh", self._group_cols(mask_t, gi), proj)
            h = h + part
        if self.label_w is not None:
            if label is None:
                raise ValueError("this block expects label inputs")
            if label.dim() == 2:
                h = h + torch.matmul(label, self.label_w)
            else:
                h = h + torch.einsum("bjl,jlh->jbh", label, self.label_w)
            fresh = True
        h = torch.relu_(h) if fresh or feats.grad_terms or feats.dense else torch.relu(h)
        for w, b in zip(self.gen_w, self.gen_b):
            h = torch.relu_(torch.baddbmm(b[:, None, :], h, w))
        outs = []
        for k, (_, heads) in enumerate(self.out_groups):
            hk = h if len(heads) == N else h.index_select(0, getattr(self, f"_heads{k}"))
            # computed transposed ([g, o, B] = W^T h^T): much faster for small o
            outs.append(
                torch.baddbmm(
                    self.out_b_p[k][:, :, None],
                    self.out_w_p[k].transpose(1, 2),
                    hk.transpose(1, 2),
                )
            )
        params: list[tuple[Tensor, ...]] = []
        for j, var in enumerate(self.spec.state):
            k, slot = self._head_slot[j]
            y = outs[k][slot].t()
            if var.kind == "categorical":
                params.append((y,))
            elif self.learn_std:
                mean, log_std = y[:, : var.dim], y[:, var.dim :]
                params.append((mean, torch.exp(log_std.clamp(self.log_std_min, self.log_std_max))))
            else:
                params.append((y, torch.ones_like(y)))
        return params
