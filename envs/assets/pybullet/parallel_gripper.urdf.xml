<!-- A simple parallel gripper, appended to an arm URDF that has none (see envs/pybullet/urdf.py).
     $parent is the arm's flange link; $xyz/$rpy place the palm on it. The palm's z axis is the
     approach direction, the fingers slide along its y axis; farm_tcp lies between the fingertips.
     Finger joint value = how far that finger stands open (0 = closed at the centre, 0.04 = open). -->
<link name="farm_palm">
  <inertial><origin xyz="0 0 0.01"/><mass value="0.2"/>
    <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0002"/></inertial>
  <visual><origin xyz="0 0 0.01"/><geometry><box size="0.04 0.11 0.02"/></geometry>
    <material name="farm_gripper_grey"><color rgba="0.35 0.35 0.38 1"/></material></visual>
  <collision><origin xyz="0 0 0.01"/><geometry><box size="0.04 0.11 0.02"/></geometry></collision>
</link>
<joint name="farm_palm_mount" type="fixed">
  <parent link="$parent"/><child link="farm_palm"/><origin xyz="$xyz" rpy="$rpy"/>
</joint>
<link name="farm_finger_left">
  <inertial><origin xyz="0 0.006 0.025"/><mass value="0.05"/>
    <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.00001"/></inertial>
  <visual><origin xyz="0 0.006 0.025"/><geometry><box size="0.02 0.012 0.05"/></geometry>
    <material name="farm_gripper_dark"><color rgba="0.15 0.15 0.15 1"/></material></visual>
  <collision><origin xyz="0 0.006 0.025"/><geometry><box size="0.02 0.012 0.05"/></geometry></collision>
</link>
<joint name="farm_finger_left_joint" type="prismatic">
  <parent link="farm_palm"/><child link="farm_finger_left"/><origin xyz="0 0 0.02"/>
  <axis xyz="0 1 0"/><limit effort="40" lower="0" upper="0.04" velocity="0.3"/>
</joint>
<link name="farm_finger_right">
  <inertial><origin xyz="0 -0.006 0.025"/><mass value="0.05"/>
    <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.00001"/></inertial>
  <visual><origin xyz="0 -0.006 0.025"/><geometry><box size="0.02 0.012 0.05"/></geometry>
    <material name="farm_gripper_dark"/></visual>
  <collision><origin xyz="0 -0.006 0.025"/><geometry><box size="0.02 0.012 0.05"/></geometry></collision>
</link>
<joint name="farm_finger_right_joint" type="prismatic">
  <parent link="farm_palm"/><child link="farm_finger_right"/><origin xyz="0 0 0.02"/>
  <axis xyz="0 -1 0"/><limit effort="40" lower="0" upper="0.04" velocity="0.3"/>
</joint>
<link name="farm_tcp">
  <inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
</link>
<joint name="farm_tcp_joint" type="fixed">
  <parent link="farm_palm"/><child link="farm_tcp"/><origin xyz="0 0 0.055"/>
</joint>
