"""ant-wind: Gymnasium's Ant-v5 in a viscous medium with a wind from a given direction."""

from __future__ import annotations

from typing import Any

from gymnasium import utils
from gymnasium.envs.mujoco.ant_v5 import AntEnv

from shared.domains._physics import ParamsInInfo, planar_vector
from shared.domains.catalogue import get_domain

_SPEC = get_domain("ant-wind")
WIND_SPEED = _SPEC.constants["wind_speed"]
VISCOSITY = _SPEC.constants["viscosity"]


class AntWindEnv(ParamsInInfo, AntEnv):
    """Ant-v5 without contact forces in the observation (27-d), wind 4.0 at wind_angle_deg.

    Ant-v5's reward and termination are kept; the contact cost is still charged.
    """

    def __init__(
        self, wind_angle_deg: float = _SPEC.param_defaults["wind_angle_deg"], **kwargs: Any
    ) -> None:
        super().__init__(include_cfrc_ext_in_observation=False, **kwargs)
        # Pickling rebuilds the env from these arguments, not from Ant-v5's.
        utils.EzPickle.__init__(self, wind_angle_deg, **kwargs)
        self._params = {"wind_angle_deg": float(wind_angle_deg)}
        self.model.opt.wind[:] = planar_vector(WIND_SPEED, wind_angle_deg)
        self.model.opt.viscosity = VISCOSITY
