"""Held-out measurements of a trained model: env and policy identification by nearest
centroid, a comparable CLUB estimate of I(z_e; z_pi), the value's R^2 and its ranking of
policies within a variant.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from server.learning.mi import GaussianCLUB, club_mle_loss, club_upper_bound


def nearest_centroid(embeddings: torch.Tensor, centroids: torch.Tensor) -> torch.Tensor:
    """(N, d), (C, d) -> (N,) index of the nearest centroid (Euclidean)."""
    return torch.cdist(embeddings, centroids).argmin(dim=1)


def identification_accuracy(
    embeddings: torch.Tensor, labels: torch.Tensor, centroids: torch.Tensor
) -> float:
    """Share of embeddings whose nearest centroid is their own label's.

    env_id_accuracy: z_e of one held-out K-step context against the per-variant mean z_e
    of training episodes; policy_id_accuracy: the same for z_pi and collector policies.
    """
    if embeddings.shape[0] == 0:
        return float("nan")
    return float((nearest_centroid(embeddings, centroids) == labels).float().mean())


def _standardiser(reference: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    mean = reference.mean(dim=0)
    std = reference.std(dim=0).clamp_min(1e-6)
    return lambda x: (x - mean) / std


def club_mi(
    train_z_e: torch.Tensor,
    train_z_pi: torch.Tensor,
    test_z_e: torch.Tensor,
    test_z_pi: torch.Tensor,
    steps: int,
    seed: int,
    batch: int = 256,
    lr: float = 0.005,
) -> float:
    """CLUB estimate (Eq. 3) of I(z_e; z_pi) on held-out joint pairs, with a fresh q fitted
    by Eq. 4 on training pairs. Embeddings are standardised with the training statistics
    first, so algorithms with differently scaled (or L2-normalised) embeddings compare."""
    if test_z_e.shape[0] < 2 or train_z_e.shape[0] < 2:
        return float("nan")
    scale_e, scale_pi = _standardiser(train_z_e), _standardiser(train_z_pi)
    x_train, y_train = scale_e(train_z_e), scale_pi(train_z_pi)
    generator = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        q = GaussianCLUB(train_z_e.shape[1], train_z_pi.shape[1])
    optimiser = torch.optim.Adam(q.parameters(), lr=lr, fused=True)
    for _ in range(steps):
        rows = torch.randint(0, x_train.shape[0], (batch,), generator=generator)
        optimiser.zero_grad(set_to_none=True)
        club_mle_loss(q, x_train[rows], y_train[rows]).backward()
        optimiser.step()
    with torch.no_grad():
        return float(club_upper_bound(q, scale_e(test_z_e), scale_pi(test_z_pi)))


def r_squared(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """1 - SS_res / SS_tot (NaN with fewer than two targets or constant targets)."""
    if target.shape[0] < 2:
        return float("nan")
    total = (target - target.mean()).pow(2).sum()
    if float(total) == 0.0:
        return float("nan")
    return float(1.0 - (predicted - target).pow(2).sum() / total)


def _ranks(values: torch.Tensor) -> torch.Tensor:
    """Average ranks (ties share the mean of their positions), float64."""
    order = torch.argsort(values, stable=True)
    ranks = torch.empty_like(values, dtype=torch.float64)
    ranks[order] = torch.arange(values.numel(), dtype=torch.float64)
    unique, inverse = torch.unique(values, return_inverse=True)
    sums = torch.zeros(unique.numel(), dtype=torch.float64).index_add_(0, inverse, ranks)
    counts = torch.bincount(inverse, minlength=unique.numel()).to(torch.float64)
    return (sums / counts)[inverse]


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman rank correlation of two 1-d tensors (nan if either is constant)."""
    ra, rb = _ranks(a.double()), _ranks(b.double())
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denominator = float(ra.norm() * rb.norm())
    return float((ra * rb).sum()) / denominator if denominator > 0 else float("nan")


def within_variant_spearman(
    predicted: torch.Tensor,
    realised: torch.Tensor,
    variants: torch.Tensor,
    policies: torch.Tensor,
    min_policies: int = 3,
) -> float:
    """Mean over variants of the Spearman correlation between the predicted and realised
    mean return of each policy in that variant: how well V orders policies where it
    matters for adaptation. Variants with fewer than `min_policies` policies are skipped."""
    scores = []
    for variant in torch.unique(variants):
        rows = variants == variant
        labels, inverse = torch.unique(policies[rows], return_inverse=True)
        if labels.numel() < min_policies:
            continue
        counts = torch.bincount(inverse, minlength=labels.numel()).double()

        def means(
            x: torch.Tensor,
            rows: torch.Tensor = rows,
            inverse: torch.Tensor = inverse,
            counts: torch.Tensor = counts,
        ) -> torch.Tensor:
            return (
                torch.zeros(counts.numel(), dtype=torch.float64).index_add_(
                    0, inverse, x[rows].double()
                )
                / counts
            )

        score = spearman(means(predicted), means(realised))
        if score == score:
            scores.append(score)
    return float(sum(scores) / len(scores)) if scores else float("nan")
