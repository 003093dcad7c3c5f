"""Seeds derived from the run's seed, so that every unit's data is fixed by (seed, unit).

Whichever executor runs a unit, and in whatever order, it draws the same numbers.
"""

from __future__ import annotations

import numpy as np

# Streams: one per use, so no two uses ever share a seed.
COLLECTOR = 1
PAIR_EPISODE = 2
EVAL_EPISODE = 3
RANDOM_EPISODE = 4
MIXTURE = 5  # which collectors a preset's mixtures mix, and with what weights


def derive_seed(seed: int, stream: int, *parts: int) -> int:
    """A 31-bit seed from the run seed, a stream tag and the unit's coordinates."""
    entropy = [int(seed), int(stream), *(int(p) for p in parts)]
    if min(entropy) < 0:
        raise ValueError(f"seed: every part must be >= 0, got {entropy}")
    return int(np.random.SeedSequence(entropy).generate_state(1)[0] >> 1)


def episode_seed(
    seed: int, variant: int, policy_index: int, episode: int, snapshot: int = 0
) -> int:
    """The reset seed of one stored episode of the pair (variant, collector `policy_index`),
    or of its `snapshot`-th PPO snapshot (a stream of its own; collectors keep theirs)."""
    parts = (variant, policy_index, episode) + ((snapshot,) if snapshot else ())
    return derive_seed(seed, PAIR_EPISODE, *parts)
