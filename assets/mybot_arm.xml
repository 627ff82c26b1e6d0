<!--
  MyBot 7-DOF humanoid arm (Park, Hong, Lee, Kim: "Generating optimal trajectory of humanoid arm
  that minimizes torque variation using DDP", Table I).

  Frames: the base frame {0} is at joint 1 (SHY). With all joints at zero, link 1
  (0.1 m) runs along +y from joint 1 and links 3, 5 and 7 (0.2, 0.2, 0.05 m) hang along -z, so the
  end-effector site sits at exactly [0, 0.1, -0.45]. Joint axes follow the names: SHY about y,
  SHX about x, SHZ about z, ELY about y, WRZ about z, WRY about y, WRX about x.

  Masses, centre-of-mass offsets and inertia tensors (with products of inertia) are Table I's.
  Table I's tensors of links 4-7 are not physical (their principal moments break A + B >= C);
  they are replaced by the closest physical tensor with the same principal axes: the principal
  moments are moved by the Euclidean projection onto A + B = C (see
  mybot_env/arm_parameters.py, which documents the moments before and after and is the code
  that computes these numbers; tests/test_model.py checks that this file agrees with it).

  State and control are the paper's (Sec. IV): each joint has an integrator actuator, so
  MuJoCo's state (qpos, qvel, act) is x = [q, qdot, tau] and act is the joint torque. The torque
  is held constant over a step and then advanced by the torque rate (eqs. 15-16): see
  mybot_env/dynamics.py. Contacts are disabled: the paper models no collisions.

  Joint ranges (the paper gives only q4 <= 0, "ELY cannot bend backward"): wide, human-like
  ranges documented in mybot_env/arm_parameters.py (JOINT_RANGES); keep the two in sync.
-->
<mujoco model="mybot_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>

  <default>
    <joint type="hinge" damping="0" armature="0" limited="true"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
    <general dyntype="integrator" gaintype="fixed" gainprm="1" biastype="none"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.45 0.5 0.55" rgb2="0.3 0.35 0.4"
             width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
    <material name="link" rgba="0.8 0.8 0.85 1"/>
    <material name="joint" rgba="0.25 0.45 0.8 1"/>
  </asset>

  <worldbody>
    <light pos="0.5 -1 1.5" dir="-0.3 0.6 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.9" size="2 2 0.1" material="grid"/>
    <!-- A torso stand-in: shows where the arm is mounted; it has no dynamics. -->
    <geom name="torso" type="box" pos="0 -0.12 -0.15" size="0.08 0.1 0.2" rgba="0.35 0.35 0.4 1"/>
    <!-- side: looks along -y at the arm's plane of motion (+x to the left); front: along -x -->
    <camera name="side" pos="0.12 1.15 -0.12" xyaxes="-1 0 0 0 -0.15 1" fovy="45"/>
    <camera name="front" pos="1.2 0.1 -0.12" xyaxes="0 1 0 -0.15 0 1" fovy="45"/>

    <body name="link1" pos="0 0 0">
      <joint name="SHY" axis="0 1 0" range="-3.1 1.0"/>
      <inertial pos="0 0.05 0" mass="1.0" fullinertia="0.1 0.05 0.1 0.01 0.01 0.01"/>
      <geom type="capsule" fromto="0 0 0 0 0.1 0" size="0.03" material="link"/>
      <geom type="sphere" size="0.04" material="joint"/>
      <body name="link2" pos="0 0.1 0">
        <joint name="SHX" axis="1 0 0" range="-0.5 3.1"/>
        <inertial pos="0 0 0" mass="0.8" fullinertia="0.03 0.08 0.08 0.005 0.005 0.005"/>
        <geom type="sphere" size="0.04" material="joint"/>
        <body name="link3" pos="0 0 0">
          <joint name="SHZ" axis="0 0 1" range="-1.6 1.6"/>
          <inertial pos="0 0 -0.1" mass="1.0" fullinertia="0.15 0.15 0.05 0.01 0.01 0.01"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.03" material="link"/>
          <body name="link4" pos="0 0 -0.2">
            <joint name="ELY" axis="0 1 0" range="-2.6 0"/>
            <inertial pos="0 0 0" mass="0.5"
                      fullinertia="0.0500166367 0.0106900293 0.0500166367 0.0048466602 0.004293334 0.0048466602"/>
            <geom type="sphere" size="0.035" material="joint"/>
            <body name="link5" pos="0 0 0">
              <joint name="WRZ" axis="0 0 1" range="-2.0 2.0"/>
              <inertial pos="0 0 -0.1" mass="0.5"
                        fullinertia="0.0400133093 0.0400133093 0.0085520234 0.0034346672 0.0038773281 0.0038773281"/>
              <geom type="capsule" fromto="0 0 0 0 0 -0.2" size="0.025" material="link"/>
              <body name="link6" pos="0 0 -0.2">
                <joint name="WRY" axis="0 1 0" range="-2.6 2.6"/>
                <inertial pos="0 0 0" mass="0.3"
                          fullinertia="0.030009982 0.0064140176 0.030009982 0.0029079961 0.0025760004 0.0029079961"/>
                <geom type="sphere" size="0.03" material="joint"/>
                <body name="link7" pos="0 0 0">
                  <joint name="WRX" axis="1 0 0" range="-1.6 1.6"/>
                  <inertial pos="0 0 -0.05" mass="0.2"
                            fullinertia="0.0064140176 0.030009982 0.030009982 0.0029079961 0.0029079961 0.0025760004"/>
                  <geom type="box" pos="0 0 -0.025" size="0.015 0.03 0.025" material="link"/>
                  <site name="end_effector" pos="0 0 -0.05" size="0.012" rgba="0.9 0.2 0.2 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="SHY" joint="SHY"/>
    <general name="SHX" joint="SHX"/>
    <general name="SHZ" joint="SHZ"/>
    <general name="ELY" joint="ELY"/>
    <general name="WRZ" joint="WRZ"/>
    <general name="WRY" joint="WRY"/>
    <general name="WRX" joint="WRX"/>
  </actuator>
</mujoco>
