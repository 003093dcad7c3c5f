"""Acting with a mixture of training collectors (ours, pandr-c's `adapt_act="mixture"`).

The server's mixture ascent (server/learning/adaptation.py, `mixture_ascent`) climbs V
inside the convex hull of the V-ranked collectors' embeddings and answers the weights w.
The policy at w (shared.policy.ActorMixture) acts with the w-weighted mean of the
collectors' own deterministic actions: at a vertex it is the collector itself, so no
decoder error enters.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from shared.policy import ActorMixture


def mixture_policy(
    mixture: Mapping[str, Any], actor_of: Callable[[int], Any], low: Any, high: Any
) -> ActorMixture:
    """The policy of an /adapt `mixture` ({"policies", "weights"})."""
    policies = [int(p) for p in mixture["policies"]]
    return ActorMixture(
        [actor_of(p) for p in policies],
        [float(w) for w in mixture["weights"]],
        np.asarray(low, dtype=np.float64),
        np.asarray(high, dtype=np.float64),
        tuple(policies),
    )


def mixture_key(mixture: Mapping[str, Any]) -> tuple:
    """Mixtures that act identically share a key (weights rounded to 1e-6)."""
    return (
        "mixture",
        tuple(int(p) for p in mixture["policies"]),
        tuple(round(float(w), 6) for w in mixture["weights"]),
    )
