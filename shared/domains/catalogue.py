"""The domain catalogue: dimensions, episode lengths and variant grids, as data.

One place for each fact: every other module (envs, server validation, client CLI)
reads domain facts from here. The grids and splits follow
../shared/reference/domains.md; angles are in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

GRID_SIZE = 20
TRAIN_IDS = tuple(range(15))
STEP_DEG = 360.0 / GRID_SIZE


@dataclass(frozen=True)
class Variant:
    id: int
    split: str  # "train" or "test"
    params: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "split": self.split, "params": dict(self.params)}


@dataclass(frozen=True)
class DomainSpec:
    name: str
    env_id: str
    observation_dim: int
    action_dim: int
    episode_length: int
    description: str
    param_bounds: dict[str, tuple[float, float]]
    variants: tuple[Variant, ...] = field(default_factory=tuple)
    # What a parameter is when neither a variant nor an explicit value sets it.
    param_defaults: dict[str, float] = field(default_factory=dict)
    # Fixed physical constants shared by every variant of the domain.
    constants: dict[str, float] = field(default_factory=dict)

    @property
    def train_variants(self) -> list[int]:
        return [v.id for v in self.variants if v.split == "train"]

    @property
    def test_variants(self) -> list[int]:
        return [v.id for v in self.variants if v.split == "test"]

    def variant(self, variant_id: int) -> Variant:
        for v in self.variants:
            if v.id == variant_id:
                return v
        raise ValueError(
            f"variant: unknown variant id {variant_id!r} for domain {self.name!r} "
            f"(known: 0..{len(self.variants) - 1})"
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "env_id": self.env_id,
            "description": self.description,
            "observation_dim": self.observation_dim,
            "action_dim": self.action_dim,
            "episode_length": self.episode_length,
            "params": {k: list(b) for k, b in self.param_bounds.items()},
            "defaults": dict(self.param_defaults),
            "constants": dict(self.constants),
            "train_variants": self.train_variants,
            "test_variants": self.test_variants,
            "variants": [v.to_json() for v in self.variants],
        }


def _split(i: int) -> str:
    return "train" if i in TRAIN_IDS else "test"


def _angle_grid(param: str) -> tuple[Variant, ...]:
    return tuple(Variant(i, _split(i), {param: round(i * STEP_DEG, 6)}) for i in range(GRID_SIZE))


def _angle_param(param: str) -> dict[str, Any]:
    """A domain's one parameter, a direction in degrees: its bounds, its grid of variants
    and its default."""
    return {
        "param_bounds": {param: (-3600.0, 3600.0)},
        "variants": _angle_grid(param),
        "param_defaults": {param: 0.0},
    }


def _charge_grid() -> tuple[Variant, ...]:
    return tuple(
        Variant(
            i,
            _split(i),
            {
                "charge_angle_low_deg": round(i * STEP_DEG, 6),
                "charge_angle_high_deg": round((i + 1) * STEP_DEG, 6),
            },
        )
        for i in range(GRID_SIZE)
    )


HALFCHEETAH_TRAIN_DAMPING = (0.4, 0.55, 0.7, 0.85, 1.0, 1.15, 1.3, 1.45)
HALFCHEETAH_TEST_DAMPING = (0.3, 0.5, 0.95, 1.4, 1.6)


def _damping_grid() -> tuple[Variant, ...]:
    scales = [("train", s) for s in HALFCHEETAH_TRAIN_DAMPING]
    scales += [("test", s) for s in HALFCHEETAH_TEST_DAMPING]
    return tuple(
        Variant(i, split, {"damping_scale": s, "mass_scale": 1.0})
        for i, (split, s) in enumerate(scales)
    )


DOMAINS: dict[str, DomainSpec] = {
    spec.name: spec
    for spec in (
        DomainSpec(
            name="spaceship-charge",
            env_id="pandr/SpaceshipCharge-v0",
            observation_dim=2,
            action_dim=2,
            episode_length=50,
            description="Fly a ship out of a 5x5 room through the top wall; two charges "
            "of strengths 1.5cos(theta), 1.5sin(theta) deflect it.",
            param_bounds={
                "charge_angle_low_deg": (-3600.0, 3600.0),
                "charge_angle_high_deg": (-3600.0, 3600.0),
            },
            variants=_charge_grid(),
            param_defaults={"charge_angle_low_deg": 0.0, "charge_angle_high_deg": STEP_DEG},
            constants={
                "room_size": 5.0,
                "start_x": 2.5,
                "start_y": 0.2,
                "door_x": 2.5,
                "door_y": 5.0,
                "max_thrust": 3.0,
                "charge_strength": 1.5,
                "field_softening": 0.1,
                "field_gain": 5.0,
                "step_scale": 0.3**2 / 2,
                "charge_radius": 0.2,
                "reward_decay": 3.0,
            },
        ),
        DomainSpec(
            name="ant-wind",
            env_id="pandr/AntWind-v0",
            observation_dim=27,
            action_dim=8,
            episode_length=256,
            description="Gymnasium Ant-v5 in a viscous medium (0.05) with a wind of 4.0 "
            "blowing in a given direction.",
            **_angle_param("wind_angle_deg"),
            constants={"wind_speed": 4.0, "viscosity": 0.05},
        ),
        DomainSpec(
            name="swimmer-fluid",
            env_id="pandr/SwimmerFluid-v0",
            observation_dim=8,
            action_dim=2,
            episode_length=1000,
            description="Gymnasium Swimmer-v5 in a dense viscous fluid (density 4000, "
            "viscosity 0.1) flowing at 0.1 in a given direction.",
            **_angle_param("fluid_angle_deg"),
            constants={"fluid_speed": 0.1, "density": 4000.0, "viscosity": 0.1},
        ),
        DomainSpec(
            name="halfcheetah-mass",
            env_id="pandr/HalfCheetahMass-v0",
            observation_dim=17,
            action_dim=6,
            episode_length=1000,
            description="Gymnasium HalfCheetah-v5 with the actuated joints' damping "
            "scaled (and optionally every body's mass).",
            param_bounds={"damping_scale": (0.05, 5.0), "mass_scale": (0.1, 5.0)},
            variants=_damping_grid(),
            param_defaults={"damping_scale": 1.0, "mass_scale": 1.0},
        ),
    )
}


def get_domain(name: str) -> DomainSpec:
    try:
        return DOMAINS[name]
    except KeyError:
        raise ValueError(f"domain: unknown domain {name!r} (known: {', '.join(DOMAINS)})") from None


def catalogue_json() -> list[dict[str, Any]]:
    """The catalogue as served by `GET /domains` and printed by `client domains --json`."""
    return [spec.to_json() for spec in DOMAINS.values()]
