<?xml version="1.0"?>
<!--
  A planar double pendulum in the x-z plane: two revolute joints about y, two 0.5 m links of
  1 kg each with their mass at mid-length and the inertia of a thin rod (m l^2 / 12 about the
  joint-normal axes). At q = 0 the links hang straight down.
  Effort limits 30 N m: the worst-case gravity load at joint 1 is (1 * 0.25 + 1 * 0.75) * 9.81
  = 9.8 N m. Visual geometry is for the viewer only.
-->
<robot name="double_pendulum">
  <link name="base_link"/>

  <link name="link_1">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0208333" ixy="0" ixz="0" iyy="0.0208333" iyz="0" izz="0.0005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </visual>
  </link>

  <link name="link_2">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0208333" ixy="0" ixz="0" iyy="0.0208333" iyz="0" izz="0.0005"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </visual>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="30" velocity="10"/>
  </joint>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="30" velocity="10"/>
  </joint>
</robot>
