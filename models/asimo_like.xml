<!--
  asimo_like.xml - an ASIMO-like humanoid for mjxfall (DESIGN section 4).

  Written for mjxfall; not Honda data. The overall figures follow
  ../shared/NOTES.md: ASIMO (2005) is 1.30 m and 54 kg; the Honda group's
  simulated "ASIMO-like" robot is 42.1 kg with its CoM 0.59 m up, feet
  0.225 x 0.157 m, and counts as fallen when the CoM is below 0.33 m. This
  model sits between the two: 50.9 kg, 1.30 m tall and its CoM 0.68 m up
  at the nominal bent-knee stance of models/asimo_like.toml (knees bent
  0.6 rad; 1.327 m and 0.70 m with straight legs).
  Segment lengths, masses, torque limits and joint ranges below are our own
  round, human-like choices (ASIMO's per-joint figures are not published in
  what we have); treat them as assumptions.

  Kinematics (z up, x forward, y left; leg straight, sole bottom at z = 0):
    ankle 0.10 m above the sole, shank 0.30 m, thigh 0.30 m (hip at 0.70 m),
    pelvis origin 0.78 m, torso yaw axis 0.86 m, shoulders 1.12 m and 0.21 m
    either side, head centre 1.227 m (radius 0.10 m). Hips 0.09 m either side,
    so the sole centres are 0.18 m apart. Soles: boxes 0.22 x 0.15 x 0.03 m,
    centre 0.02 m ahead of the ankle axis.
  Masses (kg): sole 1.5 + ankle 0.5 per foot, shank 3.5, thigh 5.5, pelvis 7,
    torso (with backpack) 14, head 2.5, upper arm 1.5, forearm + hand 1.2.
    Total 50.9 kg. Inertias come from the primitive geoms (uniform density
    per geom, MuJoCo's inertiafromgeom).
  DoF: free trunk (6), legs 2 x 6 (hip yaw, hip roll, hip pitch, knee, ankle
    pitch, ankle roll; the hip axes intersect, so do the two ankle axes),
    torso yaw 1, arms 2 x 3 (shoulder pitch, shoulder roll, elbow): nq 26,
    nv 25, 19 actuators. The head is fixed to the torso.
  Sign conventions: every pitch axis is +y, so a negative hip pitch swings
    the thigh forward, a positive knee bends the knee, a negative ankle pitch
    lifts the toes; roll axes are +x (positive moves a limb to the left);
    yaw axes +z.
  Actuators: one <motor> per joint, gear 1, ctrlrange = the torque limit in
    N m (hip yaw 60, hip roll 120, hip pitch 150, knee 150, ankle pitch 100,
    ankle roll 60, torso yaw 60, shoulder pitch 40, shoulder roll 40,
    elbow 30). No position servos: the joint PD lives in the controller
    (mjxfall.sim.pd), so "joints locked" and "motors off" are exact.
  Joints: armature 0.1 (legs, torso; geared drives) and 0.03 (arms), damping
    0.5 and 0.2 N m s/rad, limited ranges (radians).
  Contacts: geoms carry contype = conaffinity = 0 (no self-collision, no
    collision by default); the explicit <pair>s at the end collide the floor
    with what a fall touches: both soles, shanks, thighs, pelvis, torso,
    head, upper arms and forearms (13 pairs).
  Options, chosen for MJX: timestep 5 ms, Euler with eulerdamp disabled,
    Newton solver with 4 iterations and 6 line-search iterations, pyramidal
    friction cones. The floor plane is part of this file (geom "floor",
    z = 0); mjxfall.robot places the robot on it at load time.
-->
<mujoco model="asimo_like">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.005" integrator="Euler" solver="Newton" iterations="4" ls_iterations="6" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>

  <statistic center="0 0 0.65" extent="1.5"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1=".15 .2 .25" rgb2=".25 .3 .35"/>
    <material name="grid" texture="grid" texrepeat="2 2" texuniform="true"/>
    <material name="shell" rgba=".92 .92 .95 1"/>
    <material name="dark" rgba=".25 .27 .3 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" condim="3" material="shell"/>
    <joint type="hinge" limited="true" armature="0.1" damping="0.5"/>
    <motor gear="1" ctrllimited="true"/>
    <pair condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <default class="arm">
      <joint armature="0.03" damping="0.2"/>
    </default>
  </default>

  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid"/>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>

    <body name="pelvis" pos="0 0 0.78">
      <freejoint name="root"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.10 0 0 0.10 0" size="0.08" mass="7"/>

      <body name="torso" pos="0 0 0.08">
        <joint name="torso_yaw" axis="0 0 1" range="-1.0 1.0"/>
        <geom name="torso" type="box" pos="-0.02 0 0.16" size="0.12 0.15 0.15" mass="14"/>
        <body name="head" pos="0 0 0.367">
          <geom name="head" type="sphere" pos="0.01 0 0" size="0.10" mass="2.5"/>
          <geom name="visor" type="box" pos="0.07 0 0.0" size="0.04 0.07 0.04" mass="0.001" material="dark"/>
        </body>

        <body name="l_upper_arm" pos="0 0.21 0.26">
          <joint name="l_shoulder_pitch" class="arm" axis="0 1 0" range="-3.0 1.0"/>
          <joint name="l_shoulder_roll" class="arm" axis="1 0 0" range="-0.1 2.8"/>
          <geom name="l_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.20" size="0.045" mass="1.5"/>
          <body name="l_forearm" pos="0 0 -0.22">
            <joint name="l_elbow" class="arm" axis="0 1 0" range="-2.6 0"/>
            <geom name="l_forearm" type="capsule" fromto="0 0 0 0 0 -0.20" size="0.045" mass="1.2"/>
          </body>
        </body>

        <body name="r_upper_arm" pos="0 -0.21 0.26">
          <joint name="r_shoulder_pitch" class="arm" axis="0 1 0" range="-3.0 1.0"/>
          <joint name="r_shoulder_roll" class="arm" axis="1 0 0" range="-2.8 0.1"/>
          <geom name="r_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.20" size="0.045" mass="1.5"/>
          <body name="r_forearm" pos="0 0 -0.22">
            <joint name="r_elbow" class="arm" axis="0 1 0" range="-2.6 0"/>
            <geom name="r_forearm" type="capsule" fromto="0 0 0 0 0 -0.20" size="0.045" mass="1.2"/>
          </body>
        </body>
      </body>

      <body name="l_thigh" pos="0 0.09 -0.08">
        <joint name="l_hip_yaw" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="l_hip_roll" axis="1 0 0" range="-0.4 0.7"/>
        <joint name="l_hip_pitch" axis="0 1 0" range="-1.9 0.5"/>
        <geom name="l_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.06" mass="5.5"/>
        <body name="l_shank" pos="0 0 -0.30">
          <joint name="l_knee" axis="0 1 0" range="-0.05 2.4"/>
          <geom name="l_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.24" size="0.05" mass="3.5"/>
          <body name="l_foot" pos="0 0 -0.30">
            <joint name="l_ankle_pitch" axis="0 1 0" range="-1.0 0.8"/>
            <joint name="l_ankle_roll" axis="1 0 0" range="-0.4 0.4"/>
            <geom name="l_ankle" type="sphere" size="0.04" mass="0.5" material="dark"/>
            <geom name="l_sole" type="box" pos="0.02 0 -0.085" size="0.11 0.075 0.015" mass="1.5"/>
          </body>
        </body>
      </body>

      <body name="r_thigh" pos="0 -0.09 -0.08">
        <joint name="r_hip_yaw" axis="0 0 1" range="-0.8 0.8"/>
        <joint name="r_hip_roll" axis="1 0 0" range="-0.7 0.4"/>
        <joint name="r_hip_pitch" axis="0 1 0" range="-1.9 0.5"/>
        <geom name="r_thigh" type="capsule" fromto="0 0 -0.03 0 0 -0.27" size="0.06" mass="5.5"/>
        <body name="r_shank" pos="0 0 -0.30">
          <joint name="r_knee" axis="0 1 0" range="-0.05 2.4"/>
          <geom name="r_shank" type="capsule" fromto="0 0 -0.02 0 0 -0.24" size="0.05" mass="3.5"/>
          <body name="r_foot" pos="0 0 -0.30">
            <joint name="r_ankle_pitch" axis="0 1 0" range="-1.0 0.8"/>
            <joint name="r_ankle_roll" axis="1 0 0" range="-0.4 0.4"/>
            <geom name="r_ankle" type="sphere" size="0.04" mass="0.5" material="dark"/>
            <geom name="r_sole" type="box" pos="0.02 0 -0.085" size="0.11 0.075 0.015" mass="1.5"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair name="floor_l_sole" geom1="floor" geom2="l_sole"/>
    <pair name="floor_r_sole" geom1="floor" geom2="r_sole"/>
    <pair name="floor_l_shank" geom1="floor" geom2="l_shank"/>
    <pair name="floor_r_shank" geom1="floor" geom2="r_shank"/>
    <pair name="floor_l_thigh" geom1="floor" geom2="l_thigh"/>
    <pair name="floor_r_thigh" geom1="floor" geom2="r_thigh"/>
    <pair name="floor_pelvis" geom1="floor" geom2="pelvis"/>
    <pair name="floor_torso" geom1="floor" geom2="torso"/>
    <pair name="floor_head" geom1="floor" geom2="head"/>
    <pair name="floor_l_upper_arm" geom1="floor" geom2="l_upper_arm"/>
    <pair name="floor_r_upper_arm" geom1="floor" geom2="r_upper_arm"/>
    <pair name="floor_l_forearm" geom1="floor" geom2="l_forearm"/>
    <pair name="floor_r_forearm" geom1="floor" geom2="r_forearm"/>
  </contact>

  <actuator>
    <motor name="l_hip_yaw" joint="l_hip_yaw" ctrlrange="-60 60"/>
    <motor name="l_hip_roll" joint="l_hip_roll" ctrlrange="-120 120"/>
    <motor name="l_hip_pitch" joint="l_hip_pitch" ctrlrange="-150 150"/>
    <motor name="l_knee" joint="l_knee" ctrlrange="-150 150"/>
    <motor name="l_ankle_pitch" joint="l_ankle_pitch" ctrlrange="-100 100"/>
    <motor name="l_ankle_roll" joint="l_ankle_roll" ctrlrange="-60 60"/>
    <motor name="r_hip_yaw" joint="r_hip_yaw" ctrlrange="-60 60"/>
    <motor name="r_hip_roll" joint="r_hip_roll" ctrlrange="-120 120"/>
    <motor name="r_hip_pitch" joint="r_hip_pitch" ctrlrange="-150 150"/>
    <motor name="r_knee" joint="r_knee" ctrlrange="-150 150"/>
    <motor name="r_ankle_pitch" joint="r_ankle_pitch" ctrlrange="-100 100"/>
    <motor name="r_ankle_roll" joint="r_ankle_roll" ctrlrange="-60 60"/>
    <motor name="torso_yaw" joint="torso_yaw" ctrlrange="-60 60"/>
    <motor name="l_shoulder_pitch" joint="l_shoulder_pitch" ctrlrange="-40 40"/>
    <motor name="l_shoulder_roll" joint="l_shoulder_roll" ctrlrange="-40 40"/>
    <motor name="l_elbow" joint="l_elbow" ctrlrange="-30 30"/>
    <motor name="r_shoulder_pitch" joint="r_shoulder_pitch" ctrlrange="-40 40"/>
    <motor name="r_shoulder_roll" joint="r_shoulder_roll" ctrlrange="-40 40"/>
    <motor name="r_elbow" joint="r_elbow" ctrlrange="-30 30"/>
  </actuator>
</mujoco>
