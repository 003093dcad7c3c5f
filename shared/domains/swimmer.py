"""swimmer-fluid: Gymnasium's Swimmer-v5 in a dense viscous fluid flowing in a given direction."""

from __future__ import annotations

from typing import Any

from gymnasium import utils
from gymnasium.envs.mujoco.swimmer_v5 import SwimmerEnv

from shared.domains._physics import ParamsInInfo, planar_vector
from shared.domains.catalogue import get_domain

_SPEC = get_domain("swimmer-fluid")
FLUID_SPEED = _SPEC.constants["fluid_speed"]
DENSITY = _SPEC.constants["density"]
VISCOSITY = _SPEC.constants["viscosity"]


class SwimmerFluidEnv(ParamsInInfo, SwimmerEnv):
    """Swimmer-v5 (8-d observation) in a fluid of density 4000, viscosity 0.1, flowing at 0.1."""

    def __init__(
        self, fluid_angle_deg: float = _SPEC.param_defaults["fluid_angle_deg"], **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        # Pickling rebuilds the env from these arguments, not from Swimmer-v5's.
        utils.EzPickle.__init__(self, fluid_angle_deg, **kwargs)
        self._params = {"fluid_angle_deg": float(fluid_angle_deg)}
        self.model.opt.wind[:] = planar_vector(FLUID_SPEED, fluid_angle_deg)
        self.model.opt.density = DENSITY
        self.model.opt.viscosity = VISCOSITY
