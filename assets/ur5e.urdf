<?xml version="1.0"?>
<!--
  Universal Robots UR5e, for urcem's world model (the tool is not in this file: see robotiq_hande.toml).

  Kinematics: the published UR5e DH parameters (d1 0.1625, a2 -0.425, a3 -0.3922, d4 0.1333, d5 0.0997,
  d6 0.0996 m; alpha pi/2, 0, 0, pi/2, -pi/2, 0), laid out the way UR's own ur_description lays out its link
  frames (shoulder_link ... wrist_3_link, flange, tool0). As in ur_description, `base_link` is rotated by pi
  about z relative to the DH base frame; the DH base frame (the frame the UR controller reports poses in, and
  the frame of urcem's scenes) is the link `base`. With q = 0 everywhere, tool0 in `base` equals the DH forward
  kinematics exactly.

  Collision geometry, two kinds per link:
  - <mesh>: UR's official collision mesh of the link (ur_description/, BSD-3), placed as ur_description's
    ur_macro.xacro places it. urcem-sim's truth uses their convex hulls (sim_backend::world::truth).
  - <capsule> (also <cylinder>, read as a capsule, and <sphere>, a capsule of zero length): the planner's model,
    the segment of `length` along the element's local z axis, centred at its origin, swept by `radius`.
    `urcem fit-collision` fits them to the meshes (each mesh inside its link's capsules) and rewrites them here.

  Limits: joint speed pi rad/s each; positions +-2 pi, elbow +-pi. Inertial data is omitted (the world model
  is kinematic).
-->
<robot name="ur5e">
  <link name="base_link"/>

  <link name="base_link_inertia">
    <collision name="base_mesh">
      <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/base.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="base_capsule0">
      <origin xyz="0.000000522 0.00000016 0.037706006" rpy="-2.054704995 0.280811492 -0.459638737"/>
      <geometry><capsule radius="0.08446" length="0.000000367"/></geometry>
    </collision>
  </link>
  <joint name="base_link-base_link_inertia" type="fixed">
    <parent link="base_link"/>
    <child link="base_link_inertia"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>

  <link name="shoulder_link">
    <collision name="shoulder_mesh">
      <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/shoulder.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="shoulder_capsule0">
      <origin xyz="-0.00000106 -0.00861037 -0.003619226" rpy="1.076303672 0.000800315 0.000477724"/>
      <geometry><capsule radius="0.08345" length="0.013206"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link_inertia"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.1625" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
  </joint>

  <link name="upper_arm_link">
    <collision name="upper_arm_mesh">
      <origin xyz="0 0 0.138" rpy="1.5707963267948966 0 -1.5707963267948966"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/upperarm.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="upper_arm_capsule0">
      <origin xyz="-0.218515748 -0.000180121 0.128989724" rpy="0.702248373 1.569447253 0.701377407"/>
      <geometry><capsule radius="0.08972" length="0.411968172"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
  </joint>

  <link name="forearm_link">
    <collision name="forearm_mesh">
      <origin xyz="0 0 0.007" rpy="1.5707963267948966 0 -1.5707963267948966"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/forearm.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="forearm_capsule0">
      <origin xyz="-0.19296699 0.000019478 0.018561373" rpy="0.001938297 1.522822384 0.001847471"/>
      <geometry><capsule radius="0.06627" length="0.38801929"/></geometry>
    </collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_1_link">
    <collision name="wrist_1_mesh">
      <origin xyz="0 0 -0.127" rpy="1.5707963267948966 0 0"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/wrist1.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="wrist_1_capsule0">
      <origin xyz="0.000039772 -0.001421361 -0.013227191" rpy="-2.331078871 -0.016633435 0.038768282"/>
      <geometry><capsule radius="0.06968" length="0.004650081"/></geometry>
    </collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.3922 0 0.1333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_2_link">
    <collision name="wrist_2_mesh">
      <origin xyz="0 0 -0.0997" rpy="0 0 0"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/wrist2.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="wrist_2_capsule0">
      <origin xyz="-0.000050496 0.001176012 -0.002279546" rpy="-1.423971688 -0.021351209 0.018426006"/>
      <geometry><capsule radius="0.05745" length="0.017508834"/></geometry>
    </collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.0997 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_3_link">
    <collision name="wrist_3_mesh">
      <origin xyz="0 0 -0.0989" rpy="1.5707963267948966 0 0"/>
      <geometry><mesh filename="ur_description/meshes/ur5e/collision/wrist3.stl"/></geometry>
    </collision>
    <!-- fitted by urcem fit-collision: inset 0.5 mm, at most 2 capsules, tolerance 10 % -->
    <collision name="wrist_3_capsule0">
      <origin xyz="-0.000112908 -0.000592531 -0.027572962" rpy="-1.473429001 0.081135939 -0.073604168"/>
      <geometry><capsule radius="0.04205" length="0.002706013"/></geometry>
    </collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.0996 0" rpy="1.5707963267948966 3.141592653589793 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>

  <!-- ROS-convention frames of ur_description -->
  <link name="base"/>
  <joint name="base_link-base_fixed_joint" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>
  <link name="flange"/>
  <joint name="wrist_3-flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0" rpy="0 -1.5707963267948966 -1.5707963267948966"/>
  </joint>
  <link name="tool0"/>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 1.5707963267948966"/>
  </joint>

</robot>
