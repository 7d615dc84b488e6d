<!-- UR5 arm for the ur5_reach / ur5_grasp envs (envs/ur5.py), written for this project.
     Kinematics: the UR5's standard DH parameters (d1 0.089159, a2 -0.425, a3 -0.39225, d4 0.10915, d5 0.09465,
     d6 0.0823 m): body k is DH frame k-1 rotated about its z by joint k; child pos = (a_k, 0, d_k), quat = Rx(alpha_k).
     Masses: the UR5's published link masses (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879 kg) on capsules.
     Joint ranges: the UR5's +-2 pi (the envs clip their commands to tighter bounds against self-collision).
     Gravity is compensated (gravcomp, as the robot's controller does); position servos track the commanded
     joint angles. No contacts at all (contype 0): the arm never touches the table inside the envs' fingertip
     box, and the suction grasp is kinematic (envs/ur5_grasp.py). The target and the three objects are
     jointless marker bodies; the envs write their transforms into the pipeline state for the html viewer. -->
<mujoco model="ur5">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="Euler" iterations="1" ls_iterations="4"/>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/>
    <joint type="hinge" axis="0 0 1" range="-6.2832 6.2832" damping="170" armature="0.5"/>
    <position kp="1000" ctrlrange="-6.2832 6.2832"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.6 0.6 0.02" rgba="0.55 0.45 0.35 1"/>
    <geom name="base" type="cylinder" pos="0 0 0.03" size="0.07 0.03" mass="4.0"/>
    <body name="shoulder_link" pos="0 0 0" gravcomp="1">
      <joint name="shoulder_pan"/>
      <geom type="capsule" fromto="0 0 0.02 0 0 0.089159" size="0.06" mass="3.7"/>
      <body name="upper_arm_link" pos="0 0 0.089159" quat="0.70710678 0.70710678 0 0" gravcomp="1">
        <joint name="shoulder_lift" damping="210"/>
        <geom type="capsule" fromto="0 0 0 -0.425 0 0" size="0.05" mass="8.393"/>
        <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
          <joint name="elbow" damping="95"/>
          <geom type="capsule" fromto="0 0 0 -0.39225 0 0" size="0.04" mass="2.275"/>
          <body name="wrist_1_link" pos="-0.39225 0 0" gravcomp="1">
            <joint name="wrist_1" damping="13" armature="0.1"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.10915" size="0.04" mass="1.219"/>
            <body name="wrist_2_link" pos="0 0 0.10915" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <joint name="wrist_2" damping="13" armature="0.1"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.09465" size="0.04" mass="1.219"/>
              <body name="wrist_3_link" pos="0 0 0.09465" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                <joint name="wrist_3" damping="13" armature="0.1"/>
                <geom type="cylinder" fromto="0 0 0 0 0 0.0823" size="0.035" mass="0.1879"/>
                <geom name="cup" type="cylinder" fromto="0 0 0.0823 0 0 0.1223" size="0.02" mass="0.05" rgba="0.2 0.2 0.2 1"/>
                <site name="flange" pos="0 0 0.0823" size="0.01"/>
                <site name="fingertip" pos="0 0 0.1223" size="0.01" rgba="1 0 0 1"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="target" pos="0 0 -1">
      <geom type="sphere" size="0.02" rgba="0 0.8 0 0.6"/>
    </body>
    <body name="object_sphere" pos="0 0 -1">
      <geom type="sphere" size="0.025" pos="0 0 0.025" mass="0.05" rgba="0.9 0.3 0.2 1"/>
    </body>
    <body name="object_box" pos="0 0 -1">
      <geom type="box" size="0.025 0.025 0.025" pos="0 0 0.025" mass="0.05" rgba="0.2 0.4 0.9 1"/>
    </body>
    <body name="object_cylinder" pos="0 0 -1">
      <geom type="cylinder" size="0.025 0.035" pos="0 0 0.035" mass="0.05" rgba="0.9 0.8 0.1 1"/>
    </body>
  </worldbody>
  <actuator>
    <position joint="shoulder_pan" kp="4000"/>
    <position joint="shoulder_lift" kp="4000"/>
    <position joint="elbow" kp="2000"/>
    <position joint="wrist_1" kp="400"/>
    <position joint="wrist_2" kp="400"/>
    <position joint="wrist_3" kp="400"/>
  </actuator>
</mujoco>
