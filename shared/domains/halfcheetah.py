"""halfcheetah-mass: Gymnasium's HalfCheetah-v5 with scaled joint damping and body masses."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import mujoco
from gymnasium import utils
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from shared.domains._physics import ParamsInInfo
from shared.domains.catalogue import get_domain

_SPEC = get_domain("halfcheetah-mass")
# Dofs 0..2 are the planar root (rootx, rootz, rooty); 3..8 are the six actuated joints.
ACTUATED_DOFS = slice(3, 9)
_SET_TOTAL_MASS = re.compile(r'\s+settotalmass="([^"]+)"')


def compile_without_settotalmass(xml_path: str) -> mujoco.MjModel:
    """Compile the model as the XML's `settotalmass` would, without that attribute.

    MuJoCo 4 deprecates the compiler attribute and, on every compile, logs a warning to
    stderr and to MUJOCO_LOG.TXT in the working directory. mj_setTotalmass + mj_setConst
    on the compiled model give bit-identical masses and inertias (checked in the tests).
    """
    xml = Path(xml_path).read_text()
    match = _SET_TOTAL_MASS.search(xml)
    if match is None:
        return mujoco.MjModel.from_xml_path(xml_path)
    model = mujoco.MjModel.from_xml_string(_SET_TOTAL_MASS.sub("", xml, count=1))
    mujoco.mj_setTotalmass(model, float(match.group(1)))
    mujoco.mj_setConst(model, mujoco.MjData(model))
    return model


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

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = compile_without_settotalmass(self.fullpath)
        # As MujocoEnv does: grow, never shrink, the offscreen framebuffer to the render size.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)
