<!--
  Unitree Go2 for gimwarp: the project's own MJCF, written from the figures in docs/GO2.md
  (sources and licence in README.md beside this file). Primitive collision geoms only.

  Joint and actuator order (MuJoCo order = policy order, documented once in assets/go2/__init__.py):
    FL, FR, RL, RR  x  hip (abduction, x), thigh (y), calf (y)
  Actuators are torque motors (gear 1, ctrlrange = torque limits): the PD law, its per-env gain
  randomisation and exact clipping live in the project's Warp kernel (kernels/control.py).

  Collision filtering: robot geoms have contype 0 / conaffinity 1, the terrain contype 1 /
  conaffinity 0, so robot geoms collide with the terrain and never with each other.
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true"/>

  <!--
    dt 0.005 s with decimation 4 gives the 50 Hz policy of legged_gym / HIMloco.
    Newton with few iterations: the Go2 has 18 dofs and a handful of foot contacts, so Newton
    converges in 1-4 iterations; RL peers use 1/5 (Playground) to 10/20 (mjlab). 4/8 costs about
    15 % of throughput against 1/5 on an H100 (shared/device/README.md) and stays converged on
    stair edges where a single iteration leaves visible penetration.
    Pyramidal cone: cheaper than elliptic in MuJoCo Warp and the RL-standard choice.
    impratio 10: with the default 1, soft friction lets the feet creep outward under the Kp 20 stance
    (base sinks 2 cm over 5 s in C MuJoCo, 0.255 -> 0.236 m); at 10 the stance holds to 3 mm.
    Euler integrator: with no joint damping (the PD's Kd is the damping, applied explicitly as a
    torque) implicitfast would buy nothing here.
  -->
  <option timestep="0.005" iterations="4" ls_iterations="8" solver="Newton" cone="pyramidal"
          integrator="Euler" impratio="10"/>

  <default>
    <default class="go2">
      <joint armature="0.01" damping="0" frictionloss="0"/>
      <geom contype="0" conaffinity="1" condim="3" friction="0.8 0.005 0.0001" rgba="0.3 0.3 0.35 1"/>
      <motor ctrllimited="true"/>
      <default class="hip">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
        <motor ctrlrange="-23.7 23.7"/>
      </default>
      <default class="front_thigh">
        <joint axis="0 1 0" range="-1.5708 3.4907"/>
        <motor ctrlrange="-23.7 23.7"/>
      </default>
      <default class="rear_thigh">
        <joint axis="0 1 0" range="-0.5236 4.5379"/>
        <motor ctrlrange="-23.7 23.7"/>
      </default>
      <default class="calf">
        <joint axis="0 1 0" range="-2.7227 -0.83776"/>
        <motor ctrlrange="-45.43 45.43"/>
      </default>
      <!-- Feet: priority 1 so the foot's (per-env randomised) friction is the one the contact uses. -->
      <default class="foot">
        <geom type="sphere" size="0.022" priority="1" friction="0.8 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
      </default>
      <!-- Leg geoms only feed the collision penalty; the env can switch them off (they cost physics time). -->
      <default class="thigh_collision">
        <geom type="capsule" size="0.02" fromto="0 0 -0.03 0 0 -0.17"/>
      </default>
      <default class="calf_collision">
        <geom type="capsule" size="0.013" fromto="0.004 0 -0.03 -0.001 0 -0.16"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" conaffinity="0" condim="3"
          friction="1 0.005 0.0001" rgba="0.6 0.65 0.7 1"/>

    <body name="base" pos="0 0 0.33" childclass="go2">
      <freejoint name="root"/>
      <inertial pos="0.021112 0 -0.005366" mass="6.921"
                fullinertia="0.02448 0.098077 0.107 1.2166e-4 1.4849e-3 -3.12e-5"/>
      <geom name="base" type="box" size="0.1881 0.04675 0.057"/>
      <site name="imu" pos="-0.02557 0 0.04232"/>

      <!-- front left -->
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" mass="0.678" diaginertia="4.8e-4 8.84e-4 5.96e-4"/>
        <joint name="FL_hip_joint" class="hip"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152"
                    fullinertia="5.84e-3 5.8e-3 1.03e-3 8.72e-5 -2.89e-4 8.08e-4"/>
          <joint name="FL_thigh_joint" class="front_thigh"/>
          <geom name="FL_thigh" class="thigh_collision"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 -0.000975 -0.115" mass="0.154" diaginertia="1.08e-3 1.1e-3 3.29e-5"/>
            <joint name="FL_calf_joint" class="calf"/>
            <geom name="FL_calf" class="calf_collision"/>
            <body name="FL_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-6 9.6e-6 9.6e-6"/>
              <geom name="FL_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- front right: COM y, ixy and iyz flip sign -->
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="4.8e-4 8.84e-4 5.96e-4"/>
        <joint name="FR_hip_joint" class="hip"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152"
                    fullinertia="5.84e-3 5.8e-3 1.03e-3 -8.72e-5 -2.89e-4 -8.08e-4"/>
          <joint name="FR_thigh_joint" class="front_thigh"/>
          <geom name="FR_thigh" class="thigh_collision"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 0.000975 -0.115" mass="0.154" diaginertia="1.08e-3 1.1e-3 3.29e-5"/>
            <joint name="FR_calf_joint" class="calf"/>
            <geom name="FR_calf" class="calf_collision"/>
            <body name="FR_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-6 9.6e-6 9.6e-6"/>
              <geom name="FR_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- rear left: the hip's COM x flips (its motor housing faces the other way); legs are identical -->
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" mass="0.678" diaginertia="4.8e-4 8.84e-4 5.96e-4"/>
        <joint name="RL_hip_joint" class="hip"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152"
                    fullinertia="5.84e-3 5.8e-3 1.03e-3 8.72e-5 -2.89e-4 8.08e-4"/>
          <joint name="RL_thigh_joint" class="rear_thigh"/>
          <geom name="RL_thigh" class="thigh_collision"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 -0.000975 -0.115" mass="0.154" diaginertia="1.08e-3 1.1e-3 3.29e-5"/>
            <joint name="RL_calf_joint" class="calf"/>
            <geom name="RL_calf" class="calf_collision"/>
            <body name="RL_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-6 9.6e-6 9.6e-6"/>
              <geom name="RL_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>

      <!-- rear right -->
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="4.8e-4 8.84e-4 5.96e-4"/>
        <joint name="RR_hip_joint" class="hip"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152"
                    fullinertia="5.84e-3 5.8e-3 1.03e-3 -8.72e-5 -2.89e-4 -8.08e-4"/>
          <joint name="RR_thigh_joint" class="rear_thigh"/>
          <geom name="RR_thigh" class="thigh_collision"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 0.000975 -0.115" mass="0.154" diaginertia="1.08e-3 1.1e-3 3.29e-5"/>
            <joint name="RR_calf_joint" class="calf"/>
            <geom name="RR_calf" class="calf_collision"/>
            <body name="RR_foot" pos="-0.002 0 -0.213">
              <inertial pos="0 0 0" mass="0.04" diaginertia="9.6e-6 9.6e-6 9.6e-6"/>
              <geom name="RR_foot" class="foot"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="FL_hip" joint="FL_hip_joint" class="hip"/>
    <motor name="FL_thigh" joint="FL_thigh_joint" class="front_thigh"/>
    <motor name="FL_calf" joint="FL_calf_joint" class="calf"/>
    <motor name="FR_hip" joint="FR_hip_joint" class="hip"/>
    <motor name="FR_thigh" joint="FR_thigh_joint" class="front_thigh"/>
    <motor name="FR_calf" joint="FR_calf_joint" class="calf"/>
    <motor name="RL_hip" joint="RL_hip_joint" class="hip"/>
    <motor name="RL_thigh" joint="RL_thigh_joint" class="rear_thigh"/>
    <motor name="RL_calf" joint="RL_calf_joint" class="calf"/>
    <motor name="RR_hip" joint="RR_hip_joint" class="hip"/>
    <motor name="RR_thigh" joint="RR_thigh_joint" class="rear_thigh"/>
    <motor name="RR_calf" joint="RR_calf_joint" class="calf"/>
  </actuator>

  <keyframe>
    <!-- RL default pose, feet just touching the floor -->
    <key name="home" qpos="0 0 0.33 1 0 0 0  0.1 0.8 -1.5  -0.1 0.8 -1.5  0.1 1.0 -1.5  -0.1 1.0 -1.5"
         ctrl="0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
