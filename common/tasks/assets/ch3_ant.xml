<!--
  Chapter 3 "ant" (thesis Table 3.1): a four-legged 3-D ant must walk from a
  fixed start position and posture to a fixed target.  Written for this
  repository (the NAF task was never published).  The morphology follows the
  usual MuJoCo quadruped layout (a spherical torso with four two-segment legs
  on the diagonals, each with a hip yaw joint and a knee pitch joint), with
  our own dimensions: torso radius 0.25 m, thigh 0.28 m, shin 0.4 m (both
  along the diagonal), capsule radius 0.08 m, density 5 (torso + legs about
  0.9 kg), gear 30 as in TDM's ant (rlkit v0.1.2).  The target is a flat,
  non-colliding marker on the floor (mocap body "target").
-->
<mujoco model="ch3_ant">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.01" integrator="implicitfast"/>

  <visual>
    <headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular=".1 .1 .1"/>
    <map znear=".01"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4"
             width="300" height="300" mark="edge" markrgb=".2 .3 .4"/>
    <material name="grid" texture="grid" texrepeat="20 20" reflectance=".2"/>
    <material name="self" rgba=".7 .5 .3 1"/>
    <material name="target" rgba=".8 .1 .1 .6"/>
  </asset>

  <default>
    <joint limited="true" armature="1" damping="1"/>
    <geom type="capsule" size="0.08" density="5.0" friction="1 0.5 0.5" margin="0.01"
          conaffinity="0" condim="3" material="self"/>
    <motor ctrlrange="-1 1" ctrllimited="true" gear="30"/>
    <default class="hip">
      <joint type="hinge" axis="0 0 1" range="-30 30"/>
    </default>
  </default>

  <worldbody>
    <light name="light" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 0" size="20 20 .1" material="grid"
          conaffinity="1" condim="3"/>
    <body name="torso" pos="0 0 0.75">
      <camera name="track" mode="trackcom" pos="0 -4 3" xyaxes="1 0 0 0 0.6 0.8"/>
      <freejoint name="root"/>
      <geom name="torso" type="sphere" size="0.25"/>
      <site name="torso" pos="0 0 0" size="0.01"/>

      <body name="front_left" pos="0 0 0">
        <geom name="fl_hipbar" fromto="0 0 0 0.2 0.2 0"/>
        <body pos="0.2 0.2 0">
          <joint name="fl_hip" class="hip"/>
          <geom name="fl_thigh" fromto="0 0 0 0.2 0.2 0"/>
          <body pos="0.2 0.2 0">
            <joint name="fl_knee" type="hinge" axis="-1 1 0" range="30 70"/>
            <geom name="fl_shin" fromto="0 0 0 0.28 0.28 0"/>
          </body>
        </body>
      </body>

      <body name="front_right" pos="0 0 0">
        <geom name="fr_hipbar" fromto="0 0 0 0.2 -0.2 0"/>
        <body pos="0.2 -0.2 0">
          <joint name="fr_hip" class="hip"/>
          <geom name="fr_thigh" fromto="0 0 0 0.2 -0.2 0"/>
          <body pos="0.2 -0.2 0">
            <joint name="fr_knee" type="hinge" axis="1 1 0" range="30 70"/>
            <geom name="fr_shin" fromto="0 0 0 0.28 -0.28 0"/>
          </body>
        </body>
      </body>

      <body name="back_left" pos="0 0 0">
        <geom name="bl_hipbar" fromto="0 0 0 -0.2 0.2 0"/>
        <body pos="-0.2 0.2 0">
          <joint name="bl_hip" class="hip"/>
          <geom name="bl_thigh" fromto="0 0 0 -0.2 0.2 0"/>
          <body pos="-0.2 0.2 0">
            <joint name="bl_knee" type="hinge" axis="-1 -1 0" range="30 70"/>
            <geom name="bl_shin" fromto="0 0 0 -0.28 0.28 0"/>
          </body>
        </body>
      </body>

      <body name="back_right" pos="0 0 0">
        <geom name="br_hipbar" fromto="0 0 0 -0.2 -0.2 0"/>
        <body pos="-0.2 -0.2 0">
          <joint name="br_hip" class="hip"/>
          <geom name="br_thigh" fromto="0 0 0 -0.2 -0.2 0"/>
          <body pos="-0.2 -0.2 0">
            <joint name="br_knee" type="hinge" axis="1 -1 0" range="30 70"/>
            <geom name="br_shin" fromto="0 0 0 -0.28 -0.28 0"/>
          </body>
        </body>
      </body>
    </body>

    <body name="target" mocap="true" pos="2 0 0.005">
      <geom name="target" type="cylinder" size="0.2 0.005" material="target" contype="0"
            conaffinity="0" mass="0.001"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="fl_hip" joint="fl_hip"/>
    <motor name="fl_knee" joint="fl_knee"/>
    <motor name="fr_hip" joint="fr_hip"/>
    <motor name="fr_knee" joint="fr_knee"/>
    <motor name="bl_hip" joint="bl_hip"/>
    <motor name="bl_knee" joint="bl_knee"/>
    <motor name="br_hip" joint="br_hip"/>
    <motor name="br_knee" joint="br_knee"/>
  </actuator>
</mujoco>
