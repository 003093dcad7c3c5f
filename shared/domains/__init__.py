"""The four PAnDR domains as registered Gymnasium environments.

`make_env("ant-wind", variant=3)` or `make_env("swimmer-fluid", fluid_angle_deg=33.0)`;
`variant_params` resolves the full parameter dict the same way, without building an env.
Gymnasium is imported on the first `make_env` or `register_domains` call, not here, so the
catalogue (`client domains`) loads without it; call `register_domains()` before
`gym.make("pandr/...")` by id.
"""

from __future__ import annotations

import math
import numbers
from typing import TYPE_CHECKING, Any

from shared.domains.catalogue import DOMAINS, DomainSpec, Variant, catalogue_json, get_domain

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = [
    "DOMAINS",
    "DomainSpec",
    "Variant",
    "catalogue_json",
    "get_domain",
    "make_env",
    "register_domains",
    "variant_params",
]

_ENTRY_POINTS = {
    "spaceship-charge": "shared.domains.spaceship:SpaceshipChargeEnv",
    "ant-wind": "shared.domains.ant:AntWindEnv",
    "swimmer-fluid": "shared.domains.swimmer:SwimmerFluidEnv",
    "halfcheetah-mass": "shared.domains.halfcheetah:HalfCheetahMassEnv",
}
# The spaceship ends itself at t >= 50 with terminated=True; a TimeLimit would also
# flag truncated=True on that step and invite learners to bootstrap past a paid end.
_ENDS_ITSELF = {"spaceship-charge"}


def register_domains() -> None:
    """Register every domain's env id with Gymnasium; calling it again changes nothing."""
    import gymnasium as gym

    for name, spec in DOMAINS.items():
        if spec.env_id in gym.registry:
            continue
        gym.register(
            id=spec.env_id,
            entry_point=_ENTRY_POINTS[name],
            max_episode_steps=None if name in _ENDS_ITSELF else spec.episode_length,
        )


def variant_params(domain: str, variant: int | None = None, **params: float) -> dict[str, float]:
    """The full, validated parameter dict: defaults, then the variant's, then `params`.

    Raises ValueError naming the domain, variant or parameter that is wrong.
    """
    spec = get_domain(domain)
    resolved = dict(spec.param_defaults)
    if variant is not None:
        resolved.update(spec.variant(_variant_id(variant)).params)
    for name, value in params.items():
        resolved[name] = _checked_value(spec, name, value)
    _check_consistent(domain, resolved)
    return resolved


def make_env(domain: str, variant: int | None = None, **params: float) -> gym.Env:
    """A registered env of `domain` (default wrappers) with the resolved physical parameters.

    With neither a variant nor params, each parameter takes the catalogue default
    (angle domains: variant 0; halfcheetah: stock HalfCheetah-v5 physics).
    """
    import gymnasium as gym

    resolved: dict[str, Any] = variant_params(domain, variant, **params)
    register_domains()
    return gym.make(get_domain(domain).env_id, **resolved)


def _variant_id(variant: object) -> int:
    if isinstance(variant, bool) or not isinstance(variant, numbers.Integral):
        raise ValueError(f"variant: expected an integer id, got {variant!r}")
    return int(variant)


def _checked_value(spec: DomainSpec, name: str, value: object) -> float:
    if name not in spec.param_bounds:
        raise ValueError(
            f"{name}: unknown parameter for domain {spec.name!r} "
            f"(known: {', '.join(spec.param_bounds)})"
        )
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name}: must be finite, got {number!r}")
    low, high = spec.param_bounds[name]
    if not low <= number <= high:
        raise ValueError(f"{name}: {number!r} is outside [{low:g}, {high:g}]")
    return number


def _check_consistent(domain: str, params: dict[str, float]) -> None:
    if domain != "spaceship-charge":
        return
    low, high = params["charge_angle_low_deg"], params["charge_angle_high_deg"]
    if not low <= high:
        raise ValueError(
            f"charge_angle_high_deg: must be >= charge_angle_low_deg ({high:g} < {low:g})"
        )
