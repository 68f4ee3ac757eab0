"""Foot contact on stair edges: with the env's solver settings a foot neither slips through a step edge
nor sticks to it (a foot sphere of the Go2's radius on the project's stairs heightfield)."""

from __future__ import annotations

import mujoco
import numpy as np

from mapl.sim.config import PhysicsConfig
from mapl.sim.terrain import Terrain, TerrainConfig

FOOT_RADIUS = 0.022


def foot_on_stairs(level: int = 6):
    terrain = Terrain(TerrainConfig(kind="stairs", num_rows=10, num_cols=2, border_size=2.0), seed=0)
    spec = terrain.hfield_spec()
    xml = f"""
    <mujoco>
      <option timestep="0.005" integrator="implicitfast" cone="pyramidal"/>
      <asset>{spec.asset_xml()}</asset>
      <worldbody>
        {spec.geom_xml(extra='contype="0" conaffinity="1" condim="3" priority="1" friction="1 0.005 0.0001"')}
        <body name="foot" pos="0 0 1">
          <freejoint/>
          <geom type="sphere" size="{FOOT_RADIUS}" mass="3.8" contype="1" conaffinity="0" condim="3"/>
        </body>
      </worldbody>
    </mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    terrain.write_hfield_data(model, 0, spec)
    physics = PhysicsConfig()
    model.opt.timestep = physics.sim_dt
    model.opt.iterations = physics.solver_iterations
    model.opt.ls_iterations = physics.ls_iterations
    model.opt.noslip_iterations = physics.noslip_iterations
    return terrain, model, mujoco.MjData(model), level


def _stair_edge(terrain, level, col=0):
    """x of the first rising step edge on the tile's centre line (y), walking from the tile edge inward."""
    tile = terrain.cfg.tile_size
    y = col * tile + tile / 2
    xs = np.arange(level * tile + 0.05, level * tile + tile / 2, 0.01)
    h = terrain.height_at(np.stack([xs, np.full_like(xs, y)], axis=1))
    i = int(np.flatnonzero(np.diff(h) > 0.01)[1]) + 1  # second riser: both sides are stair treads
    return xs[i], y, h[i - 1], h[i]


def test_foot_dropped_on_an_edge_rests_on_a_tread():
    terrain, model, data, level = foot_on_stairs()
    x_edge, y, low, high = _stair_edge(terrain, level)
    data.qpos[:3] = [x_edge, y, high + 0.1]
    for _ in range(400):
        mujoco.mj_step(model, data)
    z = data.qpos[2]
    # it sits on the upper tread or has rolled down to the lower one, never inside the step
    assert min(abs(z - (high + FOOT_RADIUS)), abs(z - (low + FOOT_RADIUS))) < 0.004, (z, low, high)


def test_foot_sliding_toward_a_down_edge_drops_off_it():
    terrain, model, data, level = foot_on_stairs()
    x_edge, y, low, high = _stair_edge(terrain, level)
    # start on the upper tread, moving toward the lower one (-x)
    data.qpos[:3] = [x_edge + 0.12, y, high + FOOT_RADIUS + 0.001]
    data.qvel[0] = -1.0
    clearance = []
    for _ in range(200):
        mujoco.mj_step(model, data)
        clearance.append(data.qpos[2] - terrain.height_at(data.qpos[None, :2])[0])
    assert data.qpos[0] < x_edge - 0.05  # went over the edge instead of sticking to it
    assert data.qpos[2] < high  # and ended on a lower tread (a rolling sphere may take several steps)
    # the landing after a 0.155 m drop compresses the soft contact briefly, but never passes through
    assert min(clearance) > FOOT_RADIUS / 4
    assert np.all(np.abs(np.array(clearance[-10:]) - FOOT_RADIUS) < 0.003)
