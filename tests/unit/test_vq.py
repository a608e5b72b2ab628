"""EMA codebook: hand-computed arithmetic, straight-through, revival, k-means init."""

from __future__ import annotations

import torch
from fcdl_model import build_model
from fcdl_model.vq import EMACodebook
from fcdl_sim.chemical import chemical_spec

torch.set_num_threads(1)


def _book(K: int, D: int, **kw) -> EMACodebook:  # noqa: ANN003
    return EMACodebook(K, D, torch.Generator().manual_seed(0), **kw)


def test_ema_arithmetic_hand_computed() -> None:
    """K = 2, D = 2, decay 0.5, eps 0.1, two updates (numbers worked out by hand).

    Start: e0 = (0, 0), e1 = (10, 10), m = E, N = 0.
    Update 1, h = (1,1), (3,1): both -> code 0; n = (2, 0 -> 1); N = (1, 0.5);
      m0 = 0.5 * (4, 2) = (2, 1), m1 = 0.5 * (10, 10) = (5, 5); n_tot = 1.5;
      N~ = (N + 0.1) / 1.7 * 1.5 = (33/34, 9/17); e0 = (68/33, 34/33), e1 = 85/9 (both dims).
    Update 2, h = (9,9) -> code 1, (2,1) -> code 0; n = (1, 1); N = (1, 0.75);
      m0 = (2, 1), m1 = 0.5 * (5, 5) + 0.5 * (9, 9) = (7, 7); n_tot = 1.75;
      N~ = (N + 0.1) / 1.95 * 1.75 = (77/78, 119/156); e0 = (156/77, 78/77), e1 = 1092/119.
    The second call returns the codes from before its update and the commitment
    mean((h - e)^2) = (2 (9 - 85/9)^2 + (2 - 68/33)^2 + (1 - 34/33)^2) / 4 = 3917/39204.
    """
    book = _book(2, 2, decay=0.5, eps=0.1).double()
    book.embed.copy_(torch.tensor([[0.0, 10.0], [0.0, 10.0]], dtype=torch.double))
    book.embed_sum.copy_(book.embed)
    book.train()
    _, z1, _ = book(torch.tensor([[1.0, 1.0], [3.0, 1.0]], dtype=torch.double))
    assert z1.tolist() == [0, 0]
    assert torch.allclose(book.cluster_size, torch.tensor([1.0, 0.5], dtype=torch.double))
    assert torch.allclose(
        book.embed, torch.tensor([[68 / 33, 85 / 9], [34 / 33, 85 / 9]], dtype=torch.double)
    )
    h2 = torch.tensor([[9.0, 9.0], [2.0, 1.0]], dtype=torch.double, requires_grad=True)
    q, z2, commit = book(h2)
    assert z2.tolist() == [1, 0]
    assert torch.allclose(
        q, torch.tensor([[85 / 9, 85 / 9], [68 / 33, 34 / 33]], dtype=torch.double)
    )
    assert abs(float(commit.detach()) - 3917 / 39204) < 1e-12
    assert torch.allclose(book.cluster_size, torch.tensor([1.0, 0.75], dtype=torch.double))
    assert torch.allclose(
        book.embed_sum, torch.tensor([[2.0, 7.0], [1.0, 7.0]], dtype=torch.double)
    )
    assert torch.allclose(
        book.embed,
        torch.tensor([[156 / 77, 1092 / 119], [78 / 77, 1092 / 119]], dtype=torch.double),
    )
    # straight-through: the gradient of the quantized output reaches h unchanged
    q.sum().backward()
    assert torch.equal(h2.grad, torch.ones_like(h2))


def test_eval_mode_freezes_codebook_and_dead_codes_shrink() -> None:
    book = _book(3, 2, decay=0.9)
    h = torch.tensor([[5.0, 5.0]]).repeat(8, 1)
    book.embed.copy_(torch.tensor([[5.0, -3.0, 2.0], [5.0, -3.0, -4.0]]))
    book.embed_sum.copy_(book.embed)
    book.eval()
    before = book.embed.clone()
    book(h)
    assert torch.equal(book.embed, before)
    book.train()
    for _ in range(200):
        book(h)
    # release behaviour: unused codes decay toward the origin, no reset
    assert float(book.embed[:, 1:].norm()) < 0.05 * float(before[:, 1:].norm())
    assert torch.allclose(book.embed[:, 0], torch.tensor([5.0, 5.0]), atol=1e-3)
    assert int(book.num_revived) == 0


def _clusters(gen: torch.Generator, per: int = 64) -> tuple[torch.Tensor, torch.Tensor]:
    centers = torch.tensor([[30.0, 30.0], [30.0, 40.0], [40.0, 30.0], [40.0, 40.0]])
    pts = centers.repeat_interleave(per, 0) + 0.3 * torch.randn(4 * per, 2, generator=gen)
    return centers, pts


def _used_codes(book: EMACodebook, pts: torch.Tensor) -> int:
    return int(torch.unique(book.assign(pts)).numel())


def test_dead_codes_are_revived() -> None:
    """All data starts on one code; without revival the others stay dead, with revival
    they are re-seeded on data and end up covering the clusters."""
    gen = torch.Generator().manual_seed(0)
    centers, pts = _clusters(gen)
    results = {}
    for threshold in (0.0, 0.05):
        book = _book(4, 2, decay=0.9, revive_threshold=threshold, revive_warmup=10)
        init = torch.tensor([[35.0, -100.0, -100.0, 100.0], [35.0, -100.0, 100.0, -100.0]])
        book.embed.copy_(init)
        book.embed_sum.copy_(init)
        book.train()
        for _ in range(300):
            book(pts[torch.randperm(pts.shape[0], generator=gen)[:128]], gen)
        results[threshold] = book
    assert _used_codes(results[0.0], pts) == 1
    assert int(results[0.0].num_revived) == 0
    revived = results[0.05]
    assert int(revived.num_revived) >= 3
    assert _used_codes(revived, pts) == 4
    dist = torch.cdist(centers, revived.embed.t())
    assert float(dist.min(1).values.max()) < 1.0  # every cluster has a code on it


def test_kmeans_init_places_codes_on_clusters() -> None:
    gen = torch.Generator().manual_seed(1)
    centers, pts = _clusters(gen)
    book = _book(4, 2, kmeans_init=True)
    assert not bool(book.initialized)
    book.train()
    book(pts, gen)
    assert bool(book.initialized)
    dist = torch.cdist(centers, book.embed.t())
    assert float(dist.min(1).values.max()) < 0.2
    assert _used_codes(book, pts) == 4
    after_first = book.embed.clone()
    book(pts, gen)  # no second k-means run: a normal EMA step moves codes only slightly
    assert float((book.embed - after_first).abs().max()) < 0.1


def test_fcdl_with_revival_and_kmeans_trains() -> None:
    spec = chemical_spec()
    cfg = {
        "feature_dim": 16,
        "head_dims": [16],
        "vq_encode_dims": [16],
        "revive_threshold": 0.01,
        "revive_warmup": 1,
        "kmeans_init": True,
    }
    model = build_model("fcdl", spec, cfg)
    gen = torch.Generator().manual_seed(0)
    idx = torch.randint(0, 5, (32, 10), generator=gen)
    s = torch.nn.functional.one_hot(idx, 5).float().reshape(32, 50)
    a = torch.nn.functional.one_hot(torch.randint(0, 50, (32, 3), generator=gen), 50).float()
    from fcdl_model import SequenceBatch

    batch = SequenceBatch(s, a, s[:, None].repeat(1, 3, 1))
    opt = model.make_optimizer()
    logs = model.train_step(batch, opt)
    assert bool(model.codebook.initialized)
    assert int(model.codebook.num_updates) == 3  # one EMA update per roll-out step
    assert logs["codes_used"] >= 2


def test_ema_arithmetic_asymmetric_decay() -> None:
    """Decay 0.9 (where g and 1 - g differ), K = 2, D = 1, eps 0.1, one update.

    Start: e = (0, 10), m = E, N = 0, usage 0. Batch h = 1, 3 -> both code 0;
    n = (2, 0 -> 1); N = 0.9 * 0 + 0.1 * n = (0.2, 0.1); m = 0.9 * (0, 10) + 0.1 * (4, 0)
    = (0.4, 9); n_tot = 0.3; N~ = (N + 0.1) / 0.5 * 0.3 = (0.18, 0.12); e = (20/9, 75).
    usage = 0.1 * (2, 0) / 2 = (0.1, 0), bias-corrected by 1 - 0.9 -> (1, 0).
    """
    book = _book(2, 1, decay=0.9, eps=0.1).double()
    book.embed.copy_(torch.tensor([[0.0, 10.0]], dtype=torch.double))
    book.embed_sum.copy_(book.embed)
    book.train()
    _, z, _ = book(torch.tensor([[1.0], [3.0]], dtype=torch.double))
    assert z.tolist() == [0, 0]
    d = torch.double
    assert torch.allclose(book.cluster_size, torch.tensor([0.2, 0.1], dtype=d))
    assert torch.allclose(book.embed_sum, torch.tensor([[0.4, 9.0]], dtype=d))
    assert torch.allclose(book.embed, torch.tensor([[20 / 9, 75.0]], dtype=d))
    assert torch.allclose(book.usage, torch.tensor([0.1, 0.0], dtype=d))
    assert torch.allclose(book.usage_fraction(), torch.tensor([1.0, 0.0], dtype=d))
