<?xml version="1.0"?>
<robot name="test">
  <link name="base"/>
  <link name="a"><inertial><origin xyz="0 0 0.2"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="f1"><inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="f2"><inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="antenna"><inertial><mass value="1e-6"/><inertia ixx="2.371e-08" ixy="5e-8" ixz="0" iyy="2.833e-08" iyz="0" izz="3.849e-08"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="20" velocity="5"/></joint>
  <joint name="finger_1" type="prismatic"><parent link="a"/><child link="f1"/><axis xyz="1 0 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>
  <joint name="finger_2" type="prismatic"><parent link="a"/><child link="f2"/><axis xyz="-1 0 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/><mimic joint="finger_1"/></joint>
  <joint name="antenna_mount" type="fixed"><parent link="base"/><child link="antenna"/></joint>
</robot>
