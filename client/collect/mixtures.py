"""Mixtures of train collectors as policies of the offline data (preset `mixtures`).

Fifteen collectors give the value function and the decoder fifteen islands of policy
space. A mixture of two collectors acts with the weighted mean of their deterministic
actions (shared.policy.ActorMixture); between collectors trained on neighbouring variants
it is a policy for the variant between them. Each mixture is stored as a policy,
`<dataset>/mixture-<k>` (stats role "mixture", its members' variants and policy ids and
the weights), and rolled out in every train variant like a collector, so V learns values
between the islands, where pandr-c's mixture ascent runs.

The pairs and weights come from the run's seed alone: `mixtures` distinct pairs of train
variants (all pairs, cycled, when there are fewer), each with a weight of 0.25, 0.5 or
0.75 on its second member.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from client.collect.seeds import MIXTURE, derive_seed

WEIGHTS = (0.25, 0.5, 0.75)
# A mixture's index among the pair jobs' `policy_index` (collector variants are below it),
# so its episodes have reset seeds of their own.
INDEX_BASE = 1000


@dataclass(frozen=True)
class MixtureSpec:
    index: int  # k of `<dataset>/mixture-<k>`
    members: tuple[int, int]  # the train variants whose collectors it mixes
    weight: float  # on the second member; 1 - weight on the first

    @property
    def weights(self) -> tuple[float, float]:
        return (1.0 - self.weight, self.weight)

    @property
    def policy_index(self) -> int:
        return INDEX_BASE + self.index


def mixture_specs(train_variants: list[int], count: int, seed: int) -> list[MixtureSpec]:
    """`count` mixtures of two train collectors, drawn from the seed."""
    if count <= 0:
        return []
    pairs = list(itertools.combinations(sorted(train_variants), 2))
    if not pairs:
        raise ValueError("mixtures: need at least two train variants")
    rng = np.random.default_rng(derive_seed(seed, MIXTURE, count))
    order = np.concatenate([rng.permutation(len(pairs)) for _ in range(-(-count // len(pairs)))])[
        :count
    ]
    weights = rng.choice(len(WEIGHTS), size=count)
    return [MixtureSpec(k, pairs[int(order[k])], WEIGHTS[int(weights[k])]) for k in range(count)]
