<!--
  humanoid15: the tree-type upper-body humanoid of the paper on a differential-drive base.
  Single source of truth for MuJoCo and Pinocchio (pinocchio.buildModelFromMJCF loads this file).
  Frames: world x forward, y left, z up. Units: metres, radians, kilograms.
  Link lengths (paper Table 1, read as in method.md 12):
    L1 = 0.438 hip joint -> shoulder line   LH = 0.276 neck joint -> head top
    L3 = 0.196 centre line -> shoulder      L4 = 0.282 shoulder -> elbow
    L5 = 0.152 elbow -> wrist               LE = 0.260 wrist -> hand tip
  At q = 0 (keyframe "home") the upper arms hang down and the forearms point forward.
  The robot must stay the first body under <worldbody>: Pinocchio's MJCF loader keeps only the first one.
  Robot geoms collide with the world (obstacles: contype 1, conaffinity 2) but not with each other;
  self-collision is handled by distance queries in the controller, not by simulated contact.
-->
<mujoco model="humanoid15">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <joint damping="0.5" armature="0.01"/>
    <geom contype="2" conaffinity="1" rgba="0.75 0.77 0.8 1"/>
    <!-- Stiff position servos (Dynamixel-like): gravity sag torque/kp below ~0.01 rad, kv at or above critical
         damping. kv is integrated implicitly, kp is not: arm kp 3000 made the light wrist chain numerically
         sensitive at the 2 ms timestep (0.5-tick goal differences grew to 30 ticks), so arms stay at 1500. -->
    <position kp="8000" kv="300" forcerange="-300 300"/>
    <default class="arm">
      <position kp="1500" kv="30" forcerange="-60 60"/>
    </default>
  </default>

  <worldbody>
    <body name="base_x_link">
      <joint name="base_x" type="slide" axis="1 0 0" limited="false" damping="0"/>
      <inertial pos="0 0 0" mass="0.001" diaginertia="1e-6 1e-6 1e-6"/>
      <body name="base_y_link">
        <joint name="base_y" type="slide" axis="0 1 0" limited="false" damping="0"/>
        <inertial pos="0 0 0" mass="0.001" diaginertia="1e-6 1e-6 1e-6"/>
        <body name="base">
          <joint name="base_yaw" type="hinge" axis="0 0 1" limited="false" damping="0"/>
          <inertial pos="0 0 0.2" mass="40" diaginertia="1.2 1.3 1.6"/>
          <geom name="base_platform" type="box" size="0.25 0.22 0.06" pos="0 0 0.16" rgba="0.3 0.3 0.32 1"/>
          <geom name="base_column" type="capsule" fromto="0 0 0.22 0 0 0.74" size="0.06" rgba="0.3 0.3 0.32 1"/>
          <geom name="left_wheel" type="cylinder" size="0.08 0.02" pos="0 0.25 0.08" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
          <geom name="right_wheel" type="cylinder" size="0.08 0.02" pos="0 -0.25 0.08" zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
          <geom name="front_caster" type="sphere" size="0.04" pos="0.19 0 0.04" rgba="0.1 0.1 0.1 1"/>
          <geom name="rear_caster" type="sphere" size="0.04" pos="-0.19 0 0.04" rgba="0.1 0.1 0.1 1"/>
          <site name="base_center" pos="0 0 0" size="0.01"/>

          <body name="hip_yaw_link" pos="0 0 0.85">
            <joint name="hip_yaw" axis="0 0 1" range="-0.8 0.8"/>
            <inertial pos="0 0 0" mass="0.5" diaginertia="5e-4 5e-4 5e-4"/>
            <body name="hip_pitch_link">
              <joint name="hip_pitch" axis="0 1 0" range="-0.25 0.7"/>
              <inertial pos="0 0 0" mass="0.5" diaginertia="5e-4 5e-4 5e-4"/>
              <body name="torso">
                <joint name="hip_roll" axis="1 0 0" range="-0.35 0.35"/>
                <inertial pos="0 0 0.22" mass="8" diaginertia="0.158 0.158 0.0576"/>
                <geom name="torso" type="capsule" fromto="0 0 0.09 0 0 0.33" size="0.11"/>
                <geom name="shoulder_bar" type="capsule" fromto="0 -0.13 0.438 0 0.13 0.438" size="0.05"/>

                <body name="neck_yaw_link" pos="0 0 0.474">
                  <joint name="neck_yaw" axis="0 0 1" range="-1.2 1.2"/>
                  <inertial pos="0 0 0" mass="0.2" diaginertia="1e-4 1e-4 1e-4"/>
                  <body name="head">
                    <joint name="neck_pitch" axis="0 1 0" range="-0.5 0.7"/>
                    <inertial pos="0 0 0.17" mass="1.5" diaginertia="0.006 0.006 0.006"/>
                    <geom name="neck" type="capsule" fromto="0 0 0 0 0 0.06" size="0.03"/>
                    <geom name="head" type="sphere" size="0.106" pos="0 0 0.17"/>
                    <site name="head_top" pos="0 0 0.276" size="0.01"/>
                    <site name="head_camera" pos="0.09 0 0.17" size="0.01"/>
                  </body>
                </body>

                <body name="right_shoulder_pitch_link" pos="0 -0.196 0.438">
                  <joint name="right_shoulder_pitch" axis="0 1 0" range="-2.6 0.8"/>
                  <inertial pos="0 0 0" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
                  <body name="right_shoulder_roll_link">
                    <joint name="right_shoulder_roll" axis="-1 0 0" range="-0.3 1.6"/>
                    <inertial pos="0 0 0" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
                    <body name="right_upper_arm">
                      <joint name="right_upper_arm_yaw" axis="0 0 -1" range="-1.5 1.5"/>
                      <inertial pos="0 0 -0.141" mass="1.3" diaginertia="0.00927 0.00927 0.00132"/>
                      <geom name="right_upper_arm" type="capsule" fromto="0 0 -0.04 0 0 -0.25" size="0.045"/>
                      <body name="right_forearm" pos="0 0 -0.282">
                        <joint name="right_elbow_pitch" axis="0 1 0" range="-1.3 1.5"/>
                        <inertial pos="0.076 0 0" mass="0.8" diaginertia="0.00064 0.00186 0.00186"/>
                        <geom name="right_forearm" type="capsule" fromto="0.02 0 0 0.125 0 0" size="0.04"/>
                        <body name="right_hand" pos="0.152 0 0">
                          <joint name="right_wrist_pitch" axis="0 1 0" range="-1.2 1.2"/>
                          <inertial pos="0.12 0 0" mass="0.6" diaginertia="0.000368 0.00356 0.00356"/>
                          <geom name="right_hand" type="capsule" fromto="0.03 0 0 0.225 0 0" size="0.035"/>
                          <site name="right_hand_tip" pos="0.26 0 0" size="0.01"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>

                <body name="left_shoulder_pitch_link" pos="0 0.196 0.438">
                  <joint name="left_shoulder_pitch" axis="0 1 0" range="-2.6 0.8"/>
                  <inertial pos="0 0 0" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
                  <body name="left_shoulder_roll_link">
                    <joint name="left_shoulder_roll" axis="1 0 0" range="-0.3 1.6"/>
                    <inertial pos="0 0 0" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
                    <body name="left_upper_arm">
                      <joint name="left_upper_arm_yaw" axis="0 0 1" range="-1.5 1.5"/>
                      <inertial pos="0 0 -0.141" mass="1.3" diaginertia="0.00927 0.00927 0.00132"/>
                      <geom name="left_upper_arm" type="capsule" fromto="0 0 -0.04 0 0 -0.25" size="0.045"/>
                      <body name="left_forearm" pos="0 0 -0.282">
                        <joint name="left_elbow_pitch" axis="0 1 0" range="-1.3 1.5"/>
                        <inertial pos="0.076 0 0" mass="0.8" diaginertia="0.00064 0.00186 0.00186"/>
                        <geom name="left_forearm" type="capsule" fromto="0.02 0 0 0.125 0 0" size="0.04"/>
                        <body name="left_hand" pos="0.152 0 0">
                          <joint name="left_wrist_pitch" axis="0 1 0" range="-1.2 1.2"/>
                          <inertial pos="0.12 0 0" mass="0.6" diaginertia="0.000368 0.00356 0.00356"/>
                          <geom name="left_hand" type="capsule" fromto="0.03 0 0 0.225 0 0" size="0.035"/>
                          <site name="left_hand_tip" pos="0.26 0 0" size="0.01"/>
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
    </body>
    <geom name="floor" type="plane" size="5 5 0.1" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
  </worldbody>

  <actuator>
    <!-- Base: kinematic differential drive tracked by stiff velocity servos (time constant ~1.5 ms; at 4000
         the arms' reaction pushed the base sideways at up to 6 mm/s during a reach). -->
    <velocity name="base_x" joint="base_x" kv="40000" forcerange="-50000 50000"/>
    <velocity name="base_y" joint="base_y" kv="40000" forcerange="-50000 50000"/>
    <velocity name="base_yaw" joint="base_yaw" kv="6000" forcerange="-20000 20000"/>
    <position name="hip_yaw" joint="hip_yaw"/>
    <position name="hip_pitch" joint="hip_pitch"/>
    <position name="hip_roll" joint="hip_roll"/>
    <position name="neck_yaw" joint="neck_yaw" class="arm"/>
    <position name="neck_pitch" joint="neck_pitch" class="arm"/>
    <position name="right_shoulder_pitch" joint="right_shoulder_pitch" class="arm"/>
    <position name="right_shoulder_roll" joint="right_shoulder_roll" class="arm"/>
    <position name="right_upper_arm_yaw" joint="right_upper_arm_yaw" class="arm"/>
    <position name="right_elbow_pitch" joint="right_elbow_pitch" class="arm"/>
    <position name="right_wrist_pitch" joint="right_wrist_pitch" class="arm"/>
    <position name="left_shoulder_pitch" joint="left_shoulder_pitch" class="arm"/>
    <position name="left_shoulder_roll" joint="left_shoulder_roll" class="arm"/>
    <position name="left_upper_arm_yaw" joint="left_upper_arm_yaw" class="arm"/>
    <position name="left_elbow_pitch" joint="left_elbow_pitch" class="arm"/>
    <position name="left_wrist_pitch" joint="left_wrist_pitch" class="arm"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0  0 0 0  0 0  0 0 0 0 0  0 0 0 0 0"/>
  </keyframe>
</mujoco>
