<!--
  7-DoF reacher of the TDM chapter (thesis B.1.6): "The robot model is taken
  from the striker and pusher environments in OpenAI Gym MuJoCo domains and
  has the same joint limits and physical parameters."

  Written for this repository. The arm's kinematic chain, joint axes, joint
  ranges, damping, armature, geom sizes and density are those of the arm in
  gym's pusher model (gymnasium 1.4.0 assets/pusher.xml, identical arm in
  pusher_v5.xml). Differences: no table, puck or goal bodies; a mocap target
  marker (visual only); a "tip" site midway between the two finger tips; the
  motors take controls in [-1, 1] with gear 2, i.e. the same +-2 torque range
  as pusher's ctrlrange -2..2 with gear 1.
  Options as B.1.6 / the authors' rlkit v0.1.2 reacher_7dof: gravity 0, timestep 0.01 (frame_skip 5 in
  ch5.py).
-->
<mujoco model="ch5_reacher7dof">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <size nuserdata="17"/>

  <default>
    <joint armature="0.04" damping="1" limited="true"/>
    <geom friction=".8 .1 .1" density="300" margin="0.002" condim="1" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="2"/>
  </default>

  <visual>
    <global offwidth="640" offheight="640"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".25 .28 .32" rgb2=".32 .35 .40" width="128" height="128"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
  </asset>

  <worldbody>
    <light diffuse=".7 .7 .7" pos="0 0 3" dir="0 0 -1"/>
    <!-- visual floor only, below every reachable point -->
    <geom name="floor" type="plane" pos="0 -0.6 -1.0" size="2 2 0.1" material="grid"/>

    <body name="r_shoulder_pan_link" pos="0 -0.6 0">
      <geom name="e1" type="sphere" rgba="0.6 0.6 0.6 1" pos="-0.06 0.05 0.2" size="0.05"/>
      <geom name="e2" type="sphere" rgba="0.6 0.6 0.6 1" pos="0.06 0.05 0.2" size="0.05"/>
      <geom name="e1p" type="sphere" rgba="0.1 0.1 0.1 1" pos="-0.06 0.09 0.2" size="0.03"/>
      <geom name="e2p" type="sphere" rgba="0.1 0.1 0.1 1" pos="0.06 0.09 0.2" size="0.03"/>
      <geom name="sp" type="capsule" fromto="0 0 -0.4 0 0 0.2" size="0.1"/>
      <joint name="r_shoulder_pan_joint" type="hinge" axis="0 0 1" range="-2.2854 1.714602" damping="1.0"/>

      <body name="r_shoulder_lift_link" pos="0.1 0 0">
        <geom name="sl" type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.1"/>
        <joint name="r_shoulder_lift_joint" type="hinge" axis="0 1 0" range="-0.5236 1.3963" damping="1.0"/>

        <body name="r_upper_arm_roll_link">
          <geom name="uar" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.02"/>
          <joint name="r_upper_arm_roll_joint" type="hinge" axis="1 0 0" range="-1.5 1.7" damping="0.1"/>

          <body name="r_upper_arm_link">
            <geom name="ua" type="capsule" fromto="0 0 0 0.4 0 0" size="0.06"/>

            <body name="r_elbow_flex_link" pos="0.4 0 0">
              <geom name="ef" type="capsule" fromto="0 -0.02 0 0 0.02 0" size="0.06"/>
              <joint name="r_elbow_flex_joint" type="hinge" axis="0 1 0" range="-2.3213 0" damping="0.1"/>

              <body name="r_forearm_roll_link">
                <geom name="fr" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.02"/>
                <joint name="r_forearm_roll_joint" type="hinge" axis="1 0 0" range="-1.5 1.5" damping="0.1"/>

                <body name="r_forearm_link">
                  <geom name="fa" type="capsule" fromto="0 0 0 0.291 0 0" size="0.05"/>

                  <body name="r_wrist_flex_link" pos="0.321 0 0">
                    <geom name="wf" type="capsule" fromto="0 -0.02 0 0 0.02 0" size="0.01"/>
                    <joint name="r_wrist_flex_joint" type="hinge" axis="0 1 0" range="-1.094 0" damping="0.1"/>

                    <body name="r_wrist_roll_link">
                      <joint name="r_wrist_roll_joint" type="hinge" axis="1 0 0" range="-1.5 1.5" damping="0.1"/>
                      <geom name="fingers_base" type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.02"/>
                      <geom name="finger_l" type="capsule" fromto="0 -0.1 0 0.1 -0.1 0" size="0.02"/>
                      <geom name="finger_r" type="capsule" fromto="0 0.1 0 0.1 0.1 0" size="0.02"/>
                      <body name="tips_arm">
                        <geom name="tip_arml" type="sphere" pos="0.1 -0.1 0" size="0.01"/>
                        <geom name="tip_armr" type="sphere" pos="0.1 0.1 0" size="0.01"/>
                        <site name="tip" pos="0.1 0 0" size="0.015" rgba="0.2 0.9 0.2 1"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="target" mocap="true" pos="0.5 -0.6 0">
      <geom name="target" type="sphere" size="0.04" rgba="0.9 0.2 0.2 0.8"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="r_shoulder_pan" joint="r_shoulder_pan_joint"/>
    <motor name="r_shoulder_lift" joint="r_shoulder_lift_joint"/>
    <motor name="r_upper_arm_roll" joint="r_upper_arm_roll_joint"/>
    <motor name="r_elbow_flex" joint="r_elbow_flex_joint"/>
    <motor name="r_forearm_roll" joint="r_forearm_roll_joint"/>
    <motor name="r_wrist_flex" joint="r_wrist_flex_joint"/>
    <motor name="r_wrist_roll" joint="r_wrist_roll_joint"/>
  </actuator>
</mujoco>
