"""Assemble the MuJoCo model of one Go2 on a terrain: the robot MJCF, the ground, and the sensors.

The robot file (``assets/go2.xml``) is standalone; this module adds the ground (a plane or a heightfield),
the contact and actuator-force sensors the env reads out of ``mujoco.rollout``, and the physics options.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import mujoco

from mapl.sim.config import JOINT_NAMES, PhysicsConfig
from mapl.sim.terrain import Terrain

FEET = ("FL", "FR", "RL", "RR")
THIGHS_AND_CALVES = tuple(f"{leg}_{part}" for leg in FEET for part in ("thigh", "calf"))


def robot_xml() -> str:
    """The project's Go2 MJCF as text."""
    return resources.files("mapl.assets").joinpath("go2.xml").read_text()


@dataclass(frozen=True)
class SensorLayout:
    """Slices of ``sensordata`` for each quantity the env reads."""

    foot_force: slice  # 4 x 3: net contact force on each foot, world frame (force ON the foot)
    body_force: slice  # 8 x 3: net contact force on thighs and calves
    base_force: slice  # 3: net contact force on the base
    actuator_force: slice  # 12: joint torques applied by the PD actuators


def _sensor_block() -> str:
    lines = []
    for foot in FEET:
        lines.append(f'<contact name="{foot}_foot_force" body1="{foot}_foot" data="force" reduce="netforce"/>')
    for body in THIGHS_AND_CALVES:
        lines.append(f'<contact name="{body}_force" body1="{body}" data="force" reduce="netforce"/>')
    lines.append('<contact name="base_force" body1="base" data="force" reduce="netforce"/>')
    for joint in JOINT_NAMES:
        lines.append(f'<jointactuatorfrc name="{joint}_tau" joint="{joint}"/>')
    return "<sensor>" + "".join(lines) + "</sensor>"


SENSORS = SensorLayout(
    foot_force=slice(0, 12), body_force=slice(12, 36), base_force=slice(36, 39), actuator_force=slice(39, 51)
)


def build_model(physics: PhysicsConfig, terrain: Terrain | None = None, friction: float = 1.0) -> mujoco.MjModel:
    """Compile the scene: Go2 on a plane (``terrain=None``) or on the terrain's heightfield."""
    xml = robot_xml()
    ground_attrs = f'contype="0" conaffinity="1" condim="3" priority="1" friction="{friction} 0.005 0.0001"'
    if terrain is None:
        ground = f'<geom name="ground" type="plane" size="0 0 0.05" rgba="0.5 0.55 0.5 1" {ground_attrs}/>'
        asset = ""
    else:
        spec = terrain.hfield_spec()
        asset = f"<asset>{spec.asset_xml('terrain')}</asset>"
        ground = spec.geom_xml("terrain", "ground", f'rgba="0.5 0.55 0.5 1" {ground_attrs}')
    xml = xml.replace("<worldbody>", asset + "<worldbody>", 1)
    xml = xml.replace("</worldbody>", ground + "</worldbody>", 1)
    xml = xml.replace("</mujoco>", _sensor_block() + "</mujoco>", 1)
    model = mujoco.MjModel.from_xml_string(xml)
    if terrain is not None:
        terrain.write_hfield_data(model, model.hfield("terrain").id, spec)
    configure_physics(model, physics)
    if model.nsensordata != SENSORS.actuator_force.stop:
        raise RuntimeError(f"sensor layout mismatch: {model.nsensordata} values")
    return model


def configure_physics(model: mujoco.MjModel, physics: PhysicsConfig) -> None:
    """Apply timing, PD gains and solver settings to a compiled model."""
    model.opt.timestep = physics.sim_dt
    model.opt.iterations = physics.solver_iterations
    model.opt.ls_iterations = physics.ls_iterations
    model.opt.noslip_iterations = physics.noslip_iterations
    model.actuator_gainprm[:, 0] = physics.kp
    model.actuator_biasprm[:, 0] = 0.0
    model.actuator_biasprm[:, 1] = -physics.kp
    model.actuator_biasprm[:, 2] = -physics.kd


def set_ground_friction(model: mujoco.MjModel, friction: float) -> None:
    """Sliding friction of the ground (it has contact priority, so its friction is the pair's)."""
    model.geom_friction[model.geom("ground").id, 0] = friction
