<?xml version="1.0"?>
<!-- octotwin reference robot: two identical 4-joint arms (paper Table 1).
     Links 2-4 extend along their x axis, centre of mass at mid-length, isotropic inertia about it.
     Joint limits: position from the reference design, velocity = S_limit, effort = N*Kt*D_limit (peak motor torque at the joint).
     Motor and drive data are in drives.toml beside this file. -->
<robot name="octotwin_dual_arm">
  <link name="world"/>
  <!-- left joint 1: waist -->
  <joint name="left_1" type="revolute">
    <parent link="world"/>
    <child link="left_link1"/>
    <origin xyz="0 0.3 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.5" effort="171.2040"/>
  </joint>
  <link name="left_link1">
    <inertial>
      <origin xyz="0 0 0.265" rpy="0 0 0"/>
      <mass value="17.007"/>
      <inertia ixx="0.268" ixy="0" ixz="0" iyy="0.268" iyz="0" izz="0.268"/>
    </inertial>
  </link>
  <!-- left joint 2: shoulder -->
  <joint name="left_2" type="revolute">
    <parent link="left_link1"/>
    <child link="left_link2"/>
    <origin xyz="0 0 0.53" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.745329" upper="1.745329" velocity="2.0" effort="117.9120"/>
  </joint>
  <link name="left_link2">
    <inertial>
      <origin xyz="0.255 0 0" rpy="0 0 0"/>
      <mass value="9.952"/>
      <inertia ixx="0.124" ixy="0" ixz="0" iyy="0.124" iyz="0" izz="0.124"/>
    </inertial>
  </link>
  <!-- left joint 3: elbow -->
  <joint name="left_3" type="revolute">
    <parent link="left_link2"/>
    <child link="left_link3"/>
    <origin xyz="0.51 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.617994" upper="2.617994" velocity="1.0" effort="145.6560"/>
  </joint>
  <link name="left_link3">
    <inertial>
      <origin xyz="0.18 0 0" rpy="0 0 0"/>
      <mass value="4.2"/>
      <inertia ixx="0.09" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/>
    </inertial>
  </link>
  <!-- left joint 4: wrist_pitch -->
  <joint name="left_4" type="revolute">
    <parent link="left_link3"/>
    <child link="left_link4"/>
    <origin xyz="0.36 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" velocity="2.5" effort="23.8080"/>
  </joint>
  <link name="left_link4">
    <inertial>
      <origin xyz="0.005 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.006"/>
    </inertial>
  </link>
  <!-- tool centre point: 0.10 m beyond the 0.01 m link 4 -->
  <joint name="left_tcp_joint" type="fixed">
    <parent link="left_link4"/>
    <child link="left_tcp"/>
    <origin xyz="0.11 0 0" rpy="0 0 0"/>
  </joint>
  <link name="left_tcp"/>
  <!-- right joint 1: waist -->
  <joint name="right_1" type="revolute">
    <parent link="world"/>
    <child link="right_link1"/>
    <origin xyz="0 -0.3 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.5" effort="171.2040"/>
  </joint>
  <link name="right_link1">
    <inertial>
      <origin xyz="0 0 0.265" rpy="0 0 0"/>
      <mass value="17.07"/>
      <inertia ixx="0.268" ixy="0" ixz="0" iyy="0.268" iyz="0" izz="0.268"/>
    </inertial>
  </link>
  <!-- right joint 2: shoulder -->
  <joint name="right_2" type="revolute">
    <parent link="right_link1"/>
    <child link="right_link2"/>
    <origin xyz="0 0 0.53" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.745329" upper="1.745329" velocity="2.0" effort="117.9120"/>
  </joint>
  <link name="right_link2">
    <inertial>
      <origin xyz="0.255 0 0" rpy="0 0 0"/>
      <mass value="9.952"/>
      <inertia ixx="0.124" ixy="0" ixz="0" iyy="0.124" iyz="0" izz="0.124"/>
    </inertial>
  </link>
  <!-- right joint 3: elbow -->
  <joint name="right_3" type="revolute">
    <parent link="right_link2"/>
    <child link="right_link3"/>
    <origin xyz="0.51 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.617994" upper="2.617994" velocity="1.0" effort="145.6560"/>
  </joint>
  <link name="right_link3">
    <inertial>
      <origin xyz="0.18 0 0" rpy="0 0 0"/>
      <mass value="4.2"/>
      <inertia ixx="0.09" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.09"/>
    </inertial>
  </link>
  <!-- right joint 4: wrist_pitch -->
  <joint name="right_4" type="revolute">
    <parent link="right_link3"/>
    <child link="right_link4"/>
    <origin xyz="0.36 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" velocity="2.5" effort="23.8080"/>
  </joint>
  <link name="right_link4">
    <inertial>
      <origin xyz="0.005 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.006"/>
    </inertial>
  </link>
  <!-- tool centre point: 0.10 m beyond the 0.01 m link 4 -->
  <joint name="right_tcp_joint" type="fixed">
    <parent link="right_link4"/>
    <child link="right_tcp"/>
    <origin xyz="0.11 0 0" rpy="0 0 0"/>
  </joint>
  <link name="right_tcp"/>
</robot>
