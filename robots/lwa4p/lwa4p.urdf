<?xml version="1.0"?>
<!--
  Schunk Powerball LWA 4P, kinematics only (no meshes). Frames are all parallel to base_link
  at q = 0 (arm upright). Joint pairs J1/J2, J3/J4, J5/J6 share a centre (the three balls).
  Geometry: ipa320 schunk_description (J1/J2 0.11 m above the arm base, 0.350, 0.305 m);
  the 0.005263 m lateral J5 offset of ipa320 is left out, as in larics. Axis signs follow
  those descriptions (J2 about -y). Ranges: larics; speed 1.26 rad/s (datasheet nominal).
  The flange face is 0.0837 m beyond the wrist centre (our choice, not from those files).
  Masses and inertias are NOT published: estimates, total about 12 kg; balls as spheres,
  tubes as cylinders, centre of mass mid-link. Efforts: ipa320.
-->
<robot name="lwa4p">
  <link name="base_link">  <!-- arm base, estimate -->
    <inertial>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.00178667" ixy="0" ixz="0" iyy="0.00178667" iyz="0" izz="0.00196"/>
    </inertial>
  </link>
  <joint name="arm_1_joint" type="revolute">
    <parent link="base_link"/>
    <child link="arm_1_link"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.947" upper="2.947" velocity="1.26" effort="370"/>
  </joint>
  <link name="arm_1_link">  <!-- shoulder ball, lower half -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.003528" ixy="0" ixz="0" iyy="0.003528" iyz="0" izz="0.003528"/>
    </inertial>
  </link>
  <joint name="arm_2_joint" type="revolute">
    <parent link="arm_1_link"/>
    <child link="arm_2_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.947" upper="2.947" velocity="1.26" effort="370"/>
  </joint>
  <link name="arm_2_link">  <!-- shoulder ball, upper half, upper arm 0.350 m -->
    <inertial>
      <origin xyz="0 0 0.175" rpy="0 0 0"/>
      <mass value="3.2"/>
      <inertia ixx="0.0350867" ixy="0" ixz="0" iyy="0.0350867" iyz="0" izz="0.00484"/>
    </inertial>
  </link>
  <joint name="arm_3_joint" type="revolute">
    <parent link="arm_2_link"/>
    <child link="arm_3_link"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.694" upper="2.694" velocity="1.26" effort="176"/>
  </joint>
  <link name="arm_3_link">  <!-- elbow ball -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.2"/>
      <inertia ixx="0.003168" ixy="0" ixz="0" iyy="0.003168" iyz="0" izz="0.003168"/>
    </inertial>
  </link>
  <joint name="arm_4_joint" type="revolute">
    <parent link="arm_3_link"/>
    <child link="arm_4_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.947" upper="2.947" velocity="1.26" effort="176"/>
  </joint>
  <link name="arm_4_link">  <!-- forearm 0.305 m -->
    <inertial>
      <origin xyz="0 0 0.1525" rpy="0 0 0"/>
      <mass value="2.3"/>
      <inertia ixx="0.0192673" ixy="0" ixz="0" iyy="0.0192673" iyz="0" izz="0.002875"/>
    </inertial>
  </link>
  <joint name="arm_5_joint" type="revolute">
    <parent link="arm_4_link"/>
    <child link="arm_5_link"/>
    <origin xyz="0 0 0.305" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.947" upper="2.947" velocity="1.26" effort="41.6"/>
  </joint>
  <link name="arm_5_link">  <!-- wrist ball -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00081" ixy="0" ixz="0" iyy="0.00081" iyz="0" izz="0.00081"/>
    </inertial>
  </link>
  <joint name="arm_6_joint" type="revolute">
    <parent link="arm_5_link"/>
    <child link="arm_6_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.947" upper="2.947" velocity="1.26" effort="20.1"/>
  </joint>
  <link name="arm_6_link">  <!-- wrist ball outer part up to the flange -->
    <inertial>
      <origin xyz="0 0 0.04185" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000445029" ixy="0" ixz="0" iyy="0.000445029" iyz="0" izz="0.00030625"/>
    </inertial>
  </link>
  <!-- flange face 0.0837 m from the wrist centre along J6 -->
  <joint name="flange_joint" type="fixed">
    <parent link="arm_6_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0.0837" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
</robot>
