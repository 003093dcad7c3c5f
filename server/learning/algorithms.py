"""The one table of switches behind every algorithm name (the paper's ablation table).

One training path reads these switches; no algorithm has its own copy of the code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

EnvRepresentation = Literal["contrastive", "dynamics"]
ValueKind = Literal["neural", "quadratic"]


@dataclass(frozen=True)
class AlgorithmSpec:
    name: str
    env_representation: EnvRepresentation  # Eq. 1 contrast, or PDVF's dynamics prediction
    value: ValueKind  # neural V + gradient ascent (Eq. 7, 8), or PDVF quadratic + closed form
    min_mi: bool  # CLUB decoupling, Eq. 3 and 4
    max_mi: bool  # completeness with a pretrained phi_b, Eq. 5
    description: str
    # Ours (docs/learner.md, "pandr-c"): an ensemble of value heads trained with a
    # within-variant ranking term, and ascent on their lower confidence bound inside a
    # trust region around the collectors' embeddings.
    conservative: bool = False
    # Ours ("pandr-com"): beside the above, each head is pushed down at embeddings that
    # gradient ascent on it reaches from the data (value.conservative_objective_loss).
    adversarial_value: bool = False
    # Ours ("pandr-ce"): one model of `model_members` pandr-c models that differ only by
    # their seed (server/learning/members.py).
    model_members: bool = False
    # Ours ("pandr-cm"): beside pandr-c's, a world model of the probe's variant
    # (server/learning/world_model.py) that ranks the collectors by rollouts (act "rollout").
    world_model: bool = False

    def normalizes_env(self, contrastive_unit_env: bool) -> bool:
        """PDVF's dynamics embeddings are always L2-normalised; contrastive ones when the
        training config asks for it (`contrastive_unit_env`)."""
        return self.env_representation == "dynamics" or contrastive_unit_env

    @property
    def normalize_policy_embedding(self) -> bool:
        """The quadratic value's closed-form optimum lives on the unit sphere, so z_pi is
        L2-normalised whenever the value is quadratic (as in PDVF)."""
        return self.value == "quadratic"

    @property
    def adaptation(self) -> Literal["gradient_ascent", "closed_form"]:
        return "closed_form" if self.value == "quadratic" else "gradient_ascent"

    def to_json(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "normalize_policy_embedding": self.normalize_policy_embedding,
            "adaptation": self.adaptation,
        }


_TABLE = (
    AlgorithmSpec("pandr", "contrastive", "neural", True, True, "PAnDR"),
    AlgorithmSpec("pdvf", "dynamics", "quadratic", False, False, "PDVF, first stage"),
    AlgorithmSpec("pdvf-cer", "contrastive", "quadratic", False, False, "PDVF with CER"),
    AlgorithmSpec("pdvf-naga", "dynamics", "neural", False, False, "PDVF with NA-GA"),
    AlgorithmSpec("pandr-no-mi", "contrastive", "neural", False, False, "PAnDR without MI"),
    AlgorithmSpec("pandr-qa", "contrastive", "quadratic", True, True, "PAnDR with QA"),
    AlgorithmSpec("pandr-no-min-mi", "contrastive", "neural", False, True, "without MIN MI"),
    AlgorithmSpec("pandr-no-max-mi", "contrastive", "neural", True, False, "without MAX MI"),
    AlgorithmSpec(
        "pandr-c",
        "contrastive",
        "neural",
        True,
        True,
        "PAnDR, conservative: ranked value ensemble, LCB ascent in a trust region",
        conservative=True,
    ),
    AlgorithmSpec(
        "pandr-com",
        "contrastive",
        "neural",
        True,
        True,
        "pandr-c whose value heads are conservative objective models (COMs)",
        conservative=True,
        adversarial_value=True,
    ),
    AlgorithmSpec(
        "pandr-ce",
        "contrastive",
        "neural",
        True,
        True,
        "pandr-c as one model of several pandr-c models that differ only by their seed",
        conservative=True,
        model_members=True,
    ),
    AlgorithmSpec(
        "pandr-cm",
        "contrastive",
        "neural",
        True,
        True,
        "pandr-c with a world model of the probe's variant that ranks the collectors",
        conservative=True,
        world_model=True,
    ),
)

ALGORITHMS: dict[str, AlgorithmSpec] = {spec.name: spec for spec in _TABLE}


def get_algorithm(name: str) -> AlgorithmSpec:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(
            f"algorithm: unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})"
        ) from None
