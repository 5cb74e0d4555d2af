<!--
  Kawada Nextage Open (HIRO) dual-arm humanoid, written for jaxho from the kinematic table in
  shared/robots/nextage_open.md (public NextageOpen.urdf, tork-a/rtmros_nextage e605274c).
  Only the kinematics follow the robot; the links are primitive shapes sized to look like it.

  Conventions
  * Body frames are the URDF joint frames: every joint body is placed by the table's origin xyz and rpy
    (compiler eulerseq="XYZ": rotations about the fixed x, y, z axes, i.e. URDF roll-pitch-yaw), and each
    hinge rotates about the table's axis in its own frame. Joint ranges are the table's limits.
  * World frame: z up, the floor at z = 0, the robot faces +x. The description's WAIST frame is at the
    floor with its meshes drawn 0.97 m higher; to keep kinematics and geometry consistent we mount the
    WAIST frame on a 0.97 m pedestal (body WAIST at z = 0.97). Only this mounting differs from the table;
    WAIST-frame coordinates are world coordinates minus (0, 0, 0.97).
  * End effector (the ONE place that defines the tool offset): default class "ee" below, a site
    0.12 m along -z of JOINT5_Link (the Nextage hand/gripper extends 0.1-0.15 m beyond JOINT5), with the
    link's orientation. Sites: larm_ee (arm 0, the robot's left) and rarm_ee (arm 1, its right).
  * Collisions: robot geoms (class "link": capsules and boxes, so mujoco.mjx accepts the model) collide with
    the world (floor, table, objects: contype 1, conaffinity 1) but not with each other; cylinders
    (class "joint_housing") are visual only.
  * Scene: a 0.75 m high table in front of the robot (top from x = 0.30 to 0.90 m).
  * Actuators: position servos on every joint (ctrlrange = joint range); gains are placeholders for simulation.
-->
<mujoco model="nextage">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.58 0.62" rgb2="0.45 0.48 0.52" width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="white" rgba="0.92 0.92 0.90 1"/>
    <material name="grey" rgba="0.35 0.36 0.38 1"/>
    <material name="dark" rgba="0.12 0.12 0.14 1"/>
    <material name="wood" rgba="0.62 0.45 0.30 1"/>
  </asset>

  <default>
    <joint type="hinge" limited="true" damping="2" armature="0.05"/>
    <position kp="300" kv="10"/>
    <default class="link">
      <geom contype="2" conaffinity="1" material="white" density="500"/>
      <default class="joint_housing">
        <geom type="cylinder" material="grey" contype="0" conaffinity="0"/>
      </default>
    </default>
    <default class="ee">
      <site pos="0 0 -0.12" quat="1 0 0 0" size="0.012" rgba="1 0.2 0.1 1" group="2"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.5 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="table_top" type="box" pos="0.60 0 0.73" size="0.30 0.60 0.02" material="wood"/>
    <geom name="table_leg_fl" type="box" pos="0.86 0.56 0.355" size="0.025 0.025 0.355" material="grey"/>
    <geom name="table_leg_fr" type="box" pos="0.86 -0.56 0.355" size="0.025 0.025 0.355" material="grey"/>
    <geom name="table_leg_bl" type="box" pos="0.34 0.56 0.355" size="0.025 0.025 0.355" material="grey"/>
    <geom name="table_leg_br" type="box" pos="0.34 -0.56 0.355" size="0.025 0.025 0.355" material="grey"/>
    <geom name="pedestal" type="box" pos="0 0 0.44" size="0.12 0.12 0.44" material="dark"/>
    <camera name="front" pos="2.2 0 1.6" xyaxes="0 1 0 -0.45 0 0.89"/>

    <body name="WAIST" pos="0 0 0.97">
      <site name="waist" size="0.01" group="3"/>
      <geom class="link" type="box" pos="0 0 -0.04" size="0.14 0.16 0.05" material="grey"/>

      <body name="CHEST_JOINT0_Link" pos="0 0 0" euler="0 0 0">
        <joint name="CHEST_JOINT0" axis="0 0 1" range="-2.84489 2.84489"/>
        <geom class="joint_housing" pos="0 0 0.04" size="0.10 0.04"/>
        <geom class="link" type="box" pos="-0.02 0 0.25" size="0.11 0.13 0.17"/>
        <geom class="link" type="box" pos="-0.02 0 0.45" size="0.08 0.11 0.03" material="grey"/>

        <body name="HEAD_JOINT0_Link" pos="0 0 0.5695" euler="0 0 0">
          <joint name="HEAD_JOINT0" axis="0 0 1" range="-1.22173 1.22173"/>
          <geom class="joint_housing" pos="0 0 -0.05" size="0.03 0.03"/>
          <body name="HEAD_JOINT1_Link" pos="0 0 0" euler="0 0 0">
            <joint name="HEAD_JOINT1" axis="0 1 0" range="-0.349066 1.22173"/>
            <geom class="link" type="box" pos="0.0 0 0.06" size="0.09 0.11 0.08"/>
            <geom class="joint_housing" pos="0.09 0.05 0.06" euler="0 1.5708 0" size="0.025 0.01" material="dark"/>
            <geom class="joint_housing" pos="0.09 -0.05 0.06" euler="0 1.5708 0" size="0.025 0.01" material="dark"/>
            <camera name="head" pos="0.1 0 0.06" xyaxes="0 -1 0 0 0 1"/>
          </body>
        </body>

        <!-- left arm (arm 0) -->
        <body name="LARM_JOINT0_Link" pos="0 0.145 0.370296" euler="-0.261799 0 0">
          <joint name="LARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <geom class="joint_housing" pos="0 0 0.03" size="0.06 0.04"/>
          <body name="LARM_JOINT1_Link" pos="0 0 0" euler="0 0 0">
            <joint name="LARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <geom class="joint_housing" pos="0 0.05 0" euler="1.5708 0 0" size="0.055 0.05"/>
            <geom class="link" type="capsule" fromto="0 0.095 -0.04 0 0.095 -0.21" size="0.05"/>
            <body name="LARM_JOINT2_Link" pos="0 0.095 -0.25" euler="0 0 0">
              <joint name="LARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <geom class="joint_housing" euler="1.5708 0 0" size="0.05 0.05"/>
              <body name="LARM_JOINT3_Link" pos="-0.03 0 0" euler="0 0 0">
                <joint name="LARM_JOINT3" axis="0 0 1" range="-1.8326 2.87979"/>
                <geom class="link" type="capsule" fromto="0 0 -0.03 0 0 -0.20" size="0.042"/>
                <body name="LARM_JOINT4_Link" pos="0 0 -0.235" euler="0 0 0">
                  <joint name="LARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <geom class="joint_housing" euler="1.5708 0 0" size="0.04 0.04"/>
                  <geom class="link" type="capsule" fromto="0 0 0 -0.047 0 -0.06" size="0.03" material="grey"/>
                  <body name="LARM_JOINT5_Link" pos="-0.047 0 -0.09" euler="0 0 0">
                    <joint name="LARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <geom class="joint_housing" euler="0 1.5708 0" size="0.035 0.03"/>
                    <geom class="link" type="box" pos="0 0 -0.05" size="0.035 0.045 0.02" material="grey"/>
                    <geom class="link" type="box" pos="0 0.03 -0.10" size="0.02 0.008 0.035" material="dark"/>
                    <geom class="link" type="box" pos="0 -0.03 -0.10" size="0.02 0.008 0.035" material="dark"/>
                    <site name="larm_ee" class="ee"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>

        <!-- right arm (arm 1) -->
        <body name="RARM_JOINT0_Link" pos="0 -0.145 0.370296" euler="0.261799 0 0">
          <joint name="RARM_JOINT0" axis="0 0 1" range="-1.53589 1.53589"/>
          <geom class="joint_housing" pos="0 0 0.03" size="0.06 0.04"/>
          <body name="RARM_JOINT1_Link" pos="0 0 0" euler="0 0 0">
            <joint name="RARM_JOINT1" axis="0 1 0" range="-2.44346 1.0472"/>
            <geom class="joint_housing" pos="0 -0.05 0" euler="1.5708 0 0" size="0.055 0.05"/>
            <geom class="link" type="capsule" fromto="0 -0.095 -0.04 0 -0.095 -0.21" size="0.05"/>
            <body name="RARM_JOINT2_Link" pos="0 -0.095 -0.25" euler="0 0 0">
              <joint name="RARM_JOINT2" axis="0 1 0" range="-2.75762 0"/>
              <geom class="joint_housing" euler="1.5708 0 0" size="0.05 0.05"/>
              <body name="RARM_JOINT3_Link" pos="-0.03 0 0" euler="0 0 0">
                <joint name="RARM_JOINT3" axis="0 0 1" range="-2.87979 1.8326"/>
                <geom class="link" type="capsule" fromto="0 0 -0.03 0 0 -0.20" size="0.042"/>
                <body name="RARM_JOINT4_Link" pos="0 0 -0.235" euler="0 0 0">
                  <joint name="RARM_JOINT4" axis="0 1 0" range="-1.74533 1.74533"/>
                  <geom class="joint_housing" euler="1.5708 0 0" size="0.04 0.04"/>
                  <geom class="link" type="capsule" fromto="0 0 0 -0.047 0 -0.06" size="0.03" material="grey"/>
                  <body name="RARM_JOINT5_Link" pos="-0.047 0 -0.09" euler="0 0 0">
                    <joint name="RARM_JOINT5" axis="1 0 0" range="-2.84489 2.84489"/>
                    <geom class="joint_housing" euler="0 1.5708 0" size="0.035 0.03"/>
                    <geom class="link" type="box" pos="0 0 -0.05" size="0.035 0.045 0.02" material="grey"/>
                    <geom class="link" type="box" pos="0 0.03 -0.10" size="0.02 0.008 0.035" material="dark"/>
                    <geom class="link" type="box" pos="0 -0.03 -0.10" size="0.02 0.008 0.035" material="dark"/>
                    <site name="rarm_ee" class="ee"/>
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
    <position name="CHEST_JOINT0" joint="CHEST_JOINT0" ctrlrange="-2.84489 2.84489"/>
    <position name="HEAD_JOINT0" joint="HEAD_JOINT0" ctrlrange="-1.22173 1.22173"/>
    <position name="HEAD_JOINT1" joint="HEAD_JOINT1" ctrlrange="-0.349066 1.22173"/>
    <position name="LARM_JOINT0" joint="LARM_JOINT0" ctrlrange="-1.53589 1.53589"/>
    <position name="LARM_JOINT1" joint="LARM_JOINT1" ctrlrange="-2.44346 1.0472"/>
    <position name="LARM_JOINT2" joint="LARM_JOINT2" ctrlrange="-2.75762 0"/>
    <position name="LARM_JOINT3" joint="LARM_JOINT3" ctrlrange="-1.8326 2.87979"/>
    <position name="LARM_JOINT4" joint="LARM_JOINT4" ctrlrange="-1.74533 1.74533"/>
    <position name="LARM_JOINT5" joint="LARM_JOINT5" ctrlrange="-2.84489 2.84489"/>
    <position name="RARM_JOINT0" joint="RARM_JOINT0" ctrlrange="-1.53589 1.53589"/>
    <position name="RARM_JOINT1" joint="RARM_JOINT1" ctrlrange="-2.44346 1.0472"/>
    <position name="RARM_JOINT2" joint="RARM_JOINT2" ctrlrange="-2.75762 0"/>
    <position name="RARM_JOINT3" joint="RARM_JOINT3" ctrlrange="-2.87979 1.8326"/>
    <position name="RARM_JOINT4" joint="RARM_JOINT4" ctrlrange="-1.74533 1.74533"/>
    <position name="RARM_JOINT5" joint="RARM_JOINT5" ctrlrange="-2.84489 2.84489"/>
  </actuator>
</mujoco>
