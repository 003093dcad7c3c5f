"""halfcheetah-mass: Gymnasium's HalfCheetah-v5 with scaled joint damping and body masses."""

from __future__ import annotations

from typing import Any

import mujoco
from gymnasium import utils
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from shared.domains._physics import ParamsInInfo
from shared.domains.catalogue import get_domain

_SPEC = get_domain("halfcheetah-mass")
# Dofs 0..2 are the planar root (rootx, rootz, rooty); 3..8 are the six actuated joints.
ACTUATED_DOFS = slice(3, 9)


class HalfCheetahMassEnv(ParamsInInfo, HalfCheetahEnv):
    """HalfCheetah-v5 (17-d observation) with the actuated joints' damping times damping_scale
    and every body's mass and inertia times mass_scale."""

    def __init__(
        self,
        damping_scale: float = _SPEC.param_defaults["damping_scale"],
        mass_scale: float = _SPEC.param_defaults["mass_scale"],
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        # Pickling rebuilds the env from these arguments, not from HalfCheetah-v5's.
        utils.EzPickle.__init__(self, damping_scale, mass_scale, **kwargs)
        self._params = {"damping_scale": float(damping_scale), "mass_scale": float(mass_scale)}
        self.model.dof_damping[ACTUATED_DOFS] *= damping_scale
        self.model.body_mass[:] *= mass_scale
        self.model.body_inertia[:] *= mass_scale
        mujoco.mj_setConst(self.model, self.data)
