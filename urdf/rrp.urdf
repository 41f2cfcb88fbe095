<?xml version="1.0"?>
<!--
  RRP arm of the seed paper's Section IV (Table 1):
    m1 = 2 kg, m2 = 1 kg, m3 = 0.3 kg; l1 = 1 m, l2 = 0.2 m, l3 = 1 m;
    I1 = 0.5e-3 kg m^2, I2 = 0.1e-3 kg m^2.
  Kinematics chosen so that the joint-space inertia matrix is exactly eq. (56):
    joint_1: revolute about the world z axis (q1 [rad]);
    joint_2: revolute about link_1's y axis (q2 [rad], measured from the vertical);
    joint_3: prismatic along link_2's z axis, origin offset -l2 along y (q3 [m]).
  Link 1 carries m1 on the z axis with Izz = I1; link 2 carries m2 at l1 along
  joint_2's axis with Iyy = I2 only; link 3 is a point mass m3 at the slider's origin.
  With gravity along -z this gives G = [0, -m3 g q3 sin q2, m3 g cos q2].

  The link inertias are degenerate (principal moments break the triangle
  inequality, and link 3 has none): Pinocchio accepts them, other engines may not.
  Effort limits are the magnitudes of the paper's bounds (58)-(60): 13 N m, 13 N m, 13 N.

  The <visual> elements (a base, the turning column, the elevation shaft with the slider's
  guide, and the sliding rod with the point mass m3 at its middle) only draw the arm: they have
  no effect on the dynamics, and M still equals eq. (56) exactly.
-->
<robot name="rrp">
  <material name="base_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="column_blue"><color rgba="0.20 0.45 0.80 1"/></material>
  <material name="shaft_orange"><color rgba="0.95 0.55 0.15 1"/></material>
  <material name="slider_white"><color rgba="0.90 0.90 0.90 1"/></material>
  <material name="mass_red"><color rgba="0.85 0.15 0.15 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 -1.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.25" length="0.1"/></geometry>
      <material name="base_grey"/>
    </visual>
  </link>

  <link name="link_1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0.5e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="1.0"/></geometry>
      <material name="column_blue"/>
    </visual>
  </link>

  <link name="link_2">
    <inertial>
      <origin xyz="0 1.0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.1e-3" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.1 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.28"/></geometry>
      <material name="shaft_orange"/>
    </visual>
    <visual>
      <origin xyz="0 -0.2 0" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.3"/></geometry>
      <material name="shaft_orange"/>
    </visual>
  </link>

  <link name="link_3">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.04 0.04 1.2"/></geometry>
      <material name="slider_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
      <material name="mass_red"/>
    </visual>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="13" velocity="10"/>
  </joint>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="13" velocity="10"/>
  </joint>

  <joint name="joint_3" type="prismatic">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 -0.2 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="1.0" effort="13" velocity="5"/>
  </joint>
</robot>
