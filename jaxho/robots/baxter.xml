<!--
  Rethink Baxter, right arm only (the 7-DOF arm of the pose-mapping paper), written for jaxho from the
  kinematic table in shared/robots/baxter.md (public baxter.urdf, RethinkRobotics/baxter_common 6c4b0f37).
  Only the kinematics follow the robot; the links are primitive shapes.

  Conventions
  * Body frames are the URDF joint frames, placed by the table's origin xyz and rpy (compiler eulerseq="XYZ":
    fixed-axis roll-pitch-yaw, as in URDF); every hinge rotates about its own z axis; ranges are the table's.
  * World frame: z up, floor at z = 0, the robot faces +x. The URDF base frame (= torso) sits on a 0.93 m
    pedestal (body "base" at z = 0.93); base-frame coordinates are world coordinates minus (0, 0, 0.93).
  * End effector (the ONE place that defines the tool offset): default class "ee" below, a site at
    right_endpoint, 0.11355 + 0.025 = 0.13855 m along z of right_wrist (the w2 link), with its orientation.
  * Collisions: robot geoms (class "link": capsules and boxes, so mujoco.mjx accepts the model) collide with
    the world but not with each other; cylinders (class "joint_housing") are visual only.
  * Actuators: position servos on every joint (ctrlrange = joint range); gains are placeholders for simulation.
-->
<mujoco model="baxter">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.58 0.62" rgb2="0.45 0.48 0.52" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="red" rgba="0.70 0.10 0.10 1"/>
    <material name="grey" rgba="0.30 0.31 0.33 1"/>
    <material name="dark" rgba="0.10 0.10 0.12 1"/>
  </asset>

  <default>
    <joint type="hinge" axis="0 0 1" limited="true" damping="2" armature="0.05"/>
    <position kp="300" kv="10"/>
    <default class="link">
      <geom contype="2" conaffinity="1" material="red" density="500"/>
      <default class="joint_housing">
        <geom type="cylinder" material="grey" contype="0" conaffinity="0"/>
      </default>
    </default>
    <default class="ee">
      <site pos="0 0 0.13855" quat="1 0 0 0" size="0.012" rgba="0.1 0.8 0.2 1" group="2"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="pedestal" type="box" pos="0 0 0.43" size="0.15 0.15 0.43" material="dark"/>
    <camera name="front" pos="2.2 -0.4 1.6" xyaxes="0.18 0.98 0 -0.44 0.08 0.89"/>

    <body name="base" pos="0 0 0.93">
      <site name="base" size="0.01" group="3"/>
      <!-- torso (URDF joint torso_t0 is fixed at the base origin) -->
      <geom class="link" type="box" pos="-0.03 0 0.06" size="0.13 0.17 0.10" material="grey"/>
      <geom class="link" type="box" pos="-0.03 0 0.30" size="0.07 0.08 0.14" material="grey"/>
      <geom class="link" type="box" pos="0.10 0 0.55" euler="0 0.3 0" size="0.02 0.15 0.10" material="dark"/>
      <geom class="joint_housing" pos="0.0245 0.2196 0.16" size="0.07 0.05"/>

      <body name="right_arm_mount" pos="0.024645 -0.219645 0.118588" euler="0 0 -0.7854">
        <body name="right_upper_shoulder" pos="0.055695 0 0.011038" euler="0 0 0">
          <joint name="right_s0" range="-1.70167993878 1.70167993878"/>
          <geom class="joint_housing" pos="0 0 0.10" size="0.06 0.10"/>
          <geom class="link" type="capsule" fromto="0.0 0 0.20 0.069 0 0.27035" size="0.06"/>
          <body name="right_lower_shoulder" pos="0.069 0 0.27035" euler="-1.57079632679 0 0">
            <joint name="right_s1" range="-2.147 1.047"/>
            <geom class="joint_housing" size="0.06 0.06"/>
            <geom class="link" type="capsule" fromto="0 0 0 0.102 0 0" size="0.055"/>
            <body name="right_upper_elbow" pos="0.102 0 0" euler="1.57079632679 0 1.57079632679">
              <joint name="right_e0" range="-3.05417993878 3.05417993878"/>
              <geom class="link" type="capsule" fromto="0 0 0.03 0.0 0 0.20" size="0.05"/>
              <geom class="link" type="capsule" fromto="0 0 0.20 0.069 0 0.26242" size="0.05"/>
              <body name="right_lower_elbow" pos="0.069 0 0.26242" euler="-1.57079632679 -1.57079632679 0">
                <joint name="right_e1" range="-0.05 2.618"/>
                <geom class="joint_housing" size="0.055 0.055"/>
                <geom class="link" type="capsule" fromto="0 0 0 0.10359 0 0" size="0.05"/>
                <body name="right_upper_forearm" pos="0.10359 0 0" euler="1.57079632679 0 1.57079632679">
                  <joint name="right_w0" range="-3.059 3.059"/>
                  <geom class="link" type="capsule" fromto="0 0 0.03 0.0 0 0.21" size="0.045"/>
                  <geom class="link" type="capsule" fromto="0 0 0.21 0.01 0 0.2707" size="0.045"/>
                  <body name="right_lower_forearm" pos="0.01 0 0.2707" euler="-1.57079632679 -1.57079632679 0">
                    <joint name="right_w1" range="-1.57079632679 2.094"/>
                    <geom class="joint_housing" size="0.045 0.045"/>
                    <geom class="link" type="capsule" fromto="0 0 0 0.115975 0 0" size="0.04"/>
                    <body name="right_wrist" pos="0.115975 0 0" euler="1.57079632679 0 1.57079632679">
                      <joint name="right_w2" range="-3.059 3.059"/>
                      <geom class="joint_housing" pos="0 0 0.05" size="0.04 0.05" material="dark"/>
                      <geom class="link" type="box" pos="0 0 0.105" size="0.03 0.05 0.01" material="grey"/>
                      <geom class="link" type="box" pos="0 0.035 0.125" size="0.01 0.008 0.02" material="dark"/>
                      <geom class="link" type="box" pos="0 -0.035 0.125" size="0.01 0.008 0.02" material="dark"/>
                      <site name="right_ee" class="ee"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="right_s0" joint="right_s0" ctrlrange="-1.70167993878 1.70167993878"/>
    <position name="right_s1" joint="right_s1" ctrlrange="-2.147 1.047"/>
    <position name="right_e0" joint="right_e0" ctrlrange="-3.05417993878 3.05417993878"/>
    <position name="right_e1" joint="right_e1" ctrlrange="-0.05 2.618"/>
    <position name="right_w0" joint="right_w0" ctrlrange="-3.059 3.059"/>
    <position name="right_w1" joint="right_w1" ctrlrange="-1.57079632679 2.094"/>
    <position name="right_w2" joint="right_w2" ctrlrange="-3.059 3.059"/>
  </actuator>
</mujoco>
