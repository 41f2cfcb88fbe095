<?xml version="1.0"?>
<robot name="test">
  <link name="base"/>
  <link name="a"><inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="j&#10;1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="20" velocity="5"/></joint>
</robot>
