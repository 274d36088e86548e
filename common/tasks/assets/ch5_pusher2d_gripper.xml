<!--
  Pusher of the TDM chapter (thesis 5.5, B.1.6) as the authors built it:
  a 3-link planar arm with a U-shaped gripper pushes a cylinder ("puck") to a
  target, seen from above. Written for this repository; every physical fact
  below is taken from the authors' model, jcoreyes/erl
  railrl/envs/assets/3link_gripper_push_2d.xml @88f51eb1 (the model of the
  plotted TDM runs, HandCylinderXYPusher2DEnv), cited as [erl-xml]:

  * options: timestep 0.01, gravity 0, 20 solver iterations, Euler
    integrator [erl-xml]; frame skip 5 lives in ch5.py [erl-xml custom
    numeric "frame_skip"; jcoreyes/erl railrl/envs/mujoco/pusher2d.py
    @88f51eb1 passes frame_skip=5].
  * every joint: armature 0.04, damping 1, limited [erl-xml joint default];
    the three arm hinges set damping 1.0 again, the puck slides 0.5.
  * every geom: density 300, friction 0.8 0.1 0.1, margin 0.002, condim 1
    (frictionless contacts), colliding [erl-xml geom default].
  * base ("palm"): fixed capsule along z from -0.1 to 0.1, radius 0.12 [erl-xml].
  * links: three capsules of length 0.4, radius 0.06, at height -0.075; the
    first turned +0.785 rad about z, the second -0.785, the third -1.57
    relative to its parent; hinge ranges [-2.5, 2.5], [-2.3213, 2.3],
    [-2.3213, 2.3] [erl-xml].
  * gripper (welded to the third link's end): a bar from y -0.2 to 0.2 and
    two fingers 0.2 long along +x at y = +-0.2, capsules of radius 0.04; the
    hand point ("tip center") 0.15 along +x, inside the cup [erl-xml].
  * puck: cylinder of radius 0.1 and half-height 0.1 at height -0.1, density
    1e-5 (so its 0.04 slide armature is its effective mass), two slide joints
    in x and y with damping 0.5 and range [-10.3213, 10.3] [erl-xml].
  * motors on the three hinges, control limited to [-3, 3] with gear 1
    [erl-xml]; the authors' agents act in [-1, 1], which their normalize_box
    wrapper maps onto [-3, 3] (jcoreyes/erl railrl/envs/wrappers.py
    @88f51eb1). Here the control is [-1, 1] with gear 3: the same torques.

  Where this file differs from [erl-xml], with no effect on the dynamics:
  * the puck target and the hand target are mocap markers (visual only;
    [erl-xml] has two bodies on undriven, non-colliding slide joints, which
    no force ever moves); their sizes (radius 0.17) and heights are [erl-xml]'s.
  * the floor does not collide. In [erl-xml] the plane at z = -0.15 touches
    only the puck (its bottom is at -0.2; the lowest arm point is -0.135),
    and those contacts push along z, which the puck's two slide joints
    cannot move, so they carry no generalized force.
  * the base and the first link do not collide. In current MuJoCo they would
    (the base is welded to the world, which switches off the parent-child
    filter), but the first link's capsule starts on the base's axis, so the
    contact normal passes through the hinge axis and its torque is zero (a
    rollout with and without that contact is bitwise the same).
  * the two extra sites "tip arml" / "tip armr" of [erl-xml] are not used by
    the authors' observation or reward and are left out.
-->
<mujoco model="ch5_pusher2d_gripper">
  <compiler angle="radian" inertiafromgeom="true"/>
  <option timestep="0.01" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <size nuserdata="4"/>

  <default>
    <joint armature="0.04" damping="1" limited="true"/>
    <geom friction="0.8 0.1 0.1" density="300" margin="0.002" condim="1" contype="1" conaffinity="1"
          rgba="0.25 0.75 0.35 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="3"/>
    <default class="marker">
      <geom type="cylinder" contype="0" conaffinity="0" density="0" margin="0"/>
    </default>
  </default>

  <visual>
    <global offwidth="640" offheight="640"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".25 .28 .32" rgb2=".32 .35 .40" width="128" height="128"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light diffuse=".8 .8 .8" pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" pos="0 0.5 -0.15" size="2 2 0.1" material="grid" contype="0" conaffinity="0"/>
    <geom name="base" type="capsule" fromto="0 0 -0.1 0 0 0.1" size="0.12" rgba="0.2 0.55 0.3 1"/>

    <body name="link1" pos="0 0 -0.075" euler="0 0 0.785">
      <joint name="shoulder" type="hinge" axis="0 0 1" range="-2.5 2.5" damping="1.0"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0.4 0 0" size="0.06"/>
      <body name="link2" pos="0.4 0 0" euler="0 0 -0.785">
        <joint name="elbow" type="hinge" axis="0 0 1" range="-2.3213 2.3" damping="1.0"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0.4 0 0" size="0.06"/>
        <body name="link3" pos="0.4 0 0" euler="0 0 -1.57">
          <joint name="wrist" type="hinge" axis="0 0 1" range="-2.3213 2.3" damping="1.0"/>
          <geom name="link3" type="capsule" fromto="0 0 0 0.4 0 0" size="0.06"/>
          <body name="gripper" pos="0.4 0 0">
            <geom name="palm_bar" type="capsule" fromto="0 -0.2 0 0 0.2 0" size="0.04"/>
            <geom name="finger_r" type="capsule" fromto="0 -0.2 0 0.2 -0.2 0" size="0.04"/>
            <geom name="finger_l" type="capsule" fromto="0 0.2 0 0.2 0.2 0" size="0.04"/>
            <site name="hand" pos="0.15 0 0" size="0.015" rgba="0.1 0.3 0.9 1"/>
          </body>
        </body>
      </body>
    </body>

    <body name="puck" pos="0 0 -0.1">
      <joint name="puck_x" type="slide" pos="0.025 0.025 0.025" axis="1 0 0" range="-10.3213 10.3" damping="0.5"/>
      <joint name="puck_y" type="slide" pos="0.025 0.025 0.025" axis="0 1 0" range="-10.3213 10.3" damping="0.5"/>
      <geom name="puck" type="cylinder" size="0.1 0.1" density="0.00001" rgba="0.95 0.95 0.95 1"/>
    </body>

    <body name="goal" mocap="true" pos="0 0 -0.145">
      <geom name="goal" class="marker" size="0.17 0.005" rgba="0.9 0.15 0.15 0.6"/>
    </body>
    <body name="hand_goal" mocap="true" pos="0 0 -0.13">
      <geom name="hand_goal" class="marker" size="0.17 0.005" rgba="0.2 0.4 0.95 0.35"/>
    </body>
  </worldbody>

  <contact>
    <exclude body1="world" body2="link1"/>
  </contact>

  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
    <motor name="wrist" joint="wrist"/>
  </actuator>
</mujoco>
