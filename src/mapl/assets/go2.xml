<!--
  Unitree Go2, written for mapl from Unitree's published figures (URDF masses, inertias, kinematics, joint
  ranges, effort limits). Collision geometry is primitive (boxes, capsules, spheres); there are no meshes.

  Conventions (Legged Gym):
  - joint order FL, FR, RL, RR x (hip, thigh, calf); actuators follow the same order;
  - position actuators are the PD loop: tau = kp (ctrl - q) - kd qdot with kp 20, kd 0.5, clipped to the
    effort limits; the env writes ctrl = q0 + 0.25 * action;
  - no joint damping or friction loss: the PD's kd is the only damping (see docs/environment.md);
  - robot geoms collide with the terrain only (contype 1 / conaffinity 0 here, the terrain has conaffinity 1).
  Body names classify contacts: base, *_hip, *_thigh, *_calf, *_foot.
-->
<mujoco model="mapl_go2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal" impratio="1" iterations="4"
          ls_iterations="6"/>

  <default>
    <default class="go2">
      <geom contype="1" conaffinity="0" condim="3" friction="1.0 0.005 0.0001" rgba="0.35 0.35 0.4 1"/>
      <joint axis="0 1 0" damping="0" frictionloss="0" armature="0.01"/>
      <position kp="20" kv="0.5" forcerange="-23.7 23.7"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="front_thigh">
        <joint range="-1.5708 3.4907"/>
      </default>
      <default class="rear_thigh">
        <joint range="-0.5236 4.5379"/>
      </default>
      <default class="knee">
        <joint range="-2.7227 -0.83776"/>
        <position forcerange="-35.55 35.55"/>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.022" rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <body name="base" pos="0 0 0.42" childclass="go2">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" quat="-0.000543471 0.713435 -0.00173769 0.700719" mass="6.921"
                diaginertia="0.107027 0.0980771 0.0244531"/>
      <geom name="base_trunk" type="box" size="0.1881 0.04675 0.057"/>
      <geom name="base_head" type="sphere" size="0.05" pos="0.285 0 0.0"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>

      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" quat="0.497014 0.499245 0.505462 0.498237" mass="0.678"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom name="FL_hip_geom" type="cylinder" size="0.046 0.02" pos="0 0.08 0" quat="1 1 0 0"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" quat="0.829533 0.0847635 -0.0200632 0.551623" mass="1.152"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FL_thigh_joint" class="front_thigh"/>
          <geom name="FL_thigh_geom" type="capsule" size="0.017" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" quat="0.710672 0.00154099 -0.00450087 0.703508"
                      mass="0.241352" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom name="FL_calf_geom" type="capsule" size="0.012" fromto="0.006 0 -0.02 0.018 0 -0.175"/>
            <body name="FL_foot" pos="0 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="FL_foot_geom" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" quat="0.498237 0.505462 0.499245 0.497014" mass="0.678"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom name="FR_hip_geom" type="cylinder" size="0.046 0.02" pos="0 -0.08 0" quat="1 1 0 0"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" quat="0.551623 -0.0200632 0.0847635 0.829533" mass="1.152"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="FR_thigh_joint" class="front_thigh"/>
          <geom name="FR_thigh_geom" type="capsule" size="0.017" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" quat="0.703508 -0.00450087 0.00154099 0.710672"
                      mass="0.241352" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom name="FR_calf_geom" type="capsule" size="0.012" fromto="0.006 0 -0.02 0.018 0 -0.175"/>
            <body name="FR_foot" pos="0 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="FR_foot_geom" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" quat="0.505462 0.498237 0.497014 0.499245" mass="0.678"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom name="RL_hip_geom" type="cylinder" size="0.046 0.02" pos="0 0.08 0" quat="1 1 0 0"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" quat="0.829533 0.0847635 -0.0200632 0.551623" mass="1.152"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RL_thigh_joint" class="rear_thigh"/>
          <geom name="RL_thigh_geom" type="capsule" size="0.017" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 -0.000622121 -0.141417" quat="0.710672 0.00154099 -0.00450087 0.703508"
                      mass="0.241352" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom name="RL_calf_geom" type="capsule" size="0.012" fromto="0.006 0 -0.02 0.018 0 -0.175"/>
            <body name="RL_foot" pos="0 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="RL_foot_geom" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" quat="0.499245 0.497014 0.498237 0.505462" mass="0.678"
                  diaginertia="0.00088403 0.000596003 0.000479967"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom name="RR_hip_geom" type="cylinder" size="0.046 0.02" pos="0 -0.08 0" quat="1 1 0 0"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" quat="0.551623 -0.0200632 0.0847635 0.829533" mass="1.152"
                    diaginertia="0.00594973 0.00584149 0.000878787"/>
          <joint name="RR_thigh_joint" class="rear_thigh"/>
          <geom name="RR_thigh_geom" type="capsule" size="0.017" fromto="0 0 -0.02 0 0 -0.19"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00629595 0.000622121 -0.141417" quat="0.703508 -0.00450087 0.00154099 0.710672"
                      mass="0.241352" diaginertia="0.0014901 0.00146356 5.31397e-05"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom name="RR_calf_geom" type="capsule" size="0.012" fromto="0.006 0 -0.02 0.018 0 -0.175"/>
            <body name="RR_foot" pos="0 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-06 9.6e-06 9.6e-06"/>
              <geom name="RR_foot_geom" class="foot"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="abduction" name="FL_hip" joint="FL_hip_joint"/>
    <position class="front_thigh" name="FL_thigh" joint="FL_thigh_joint"/>
    <position class="knee" name="FL_calf" joint="FL_calf_joint"/>
    <position class="abduction" name="FR_hip" joint="FR_hip_joint"/>
    <position class="front_thigh" name="FR_thigh" joint="FR_thigh_joint"/>
    <position class="knee" name="FR_calf" joint="FR_calf_joint"/>
    <position class="abduction" name="RL_hip" joint="RL_hip_joint"/>
    <position class="rear_thigh" name="RL_thigh" joint="RL_thigh_joint"/>
    <position class="knee" name="RL_calf" joint="RL_calf_joint"/>
    <position class="abduction" name="RR_hip" joint="RR_hip_joint"/>
    <position class="rear_thigh" name="RR_thigh" joint="RR_thigh_joint"/>
    <position class="knee" name="RR_calf" joint="RR_calf_joint"/>
  </actuator>

  <keyframe>
    <key name="default" qpos="0 0 0.42 1 0 0 0  0.1 0.8 -1.5  -0.1 0.8 -1.5  0.1 1.0 -1.5  -0.1 1.0 -1.5"
         ctrl="0.1 0.8 -1.5  -0.1 0.8 -1.5  0.1 1.0 -1.5  -0.1 1.0 -1.5"/>
  </keyframe>
</mujoco>
