<?xml version="1.0"?>
<!--
  rfsr_panda: a free-floating satellite with four reaction wheels in a pyramid and a
  7-joint Franka Emika Panda arm. Written for rfsr.
  - satellite: the rfsr robot's (assets/rfsr.urdf): solid cuboid 0.6 x 0.6 x 0.5 m,
    20 kg, link frame at its centre of mass, the floating root.
  - four reaction wheels (discs as rfsr.urdf's: 1.5 kg, radius 0.10 m, thickness
    0.04 m, axial inertia 0.0075 kg m^2; 600 rad/s, 2 N m) in the standard pyramid:
    spin axes at azimuths 0, 90, 180 and 270 deg about the base's z axis, each
    tilted up by asin(1/sqrt(3)) = 35.26 deg, so that the four axes' outer products
    sum to (4/3) I: the same momentum authority about every base axis, and any
    three of them still span 3-D. Each wheel's frame has its x axis on its spin
    axis (the joint's origin turns it there), 0.15 m from the base's centre.
  - the Panda: kinematics (joint origins, axes) and joint limits (position,
    velocity, torque) after Franka Emika's published parameters (the modified
    Denavit-Hartenberg table and the limits table of the Franka Control Interface
    documentation, "Robot and interface specifications"; the same joint origins as
    franka_ros's franka_description); link masses, centres of mass and full
    inertia tensors (each in its link's frame) as in MuJoCo Menagerie's
    franka_emika_panda model (panda.xml), the Franka hand as one rigid 0.73 kg
    body (Menagerie's hand inertial, fingers not modelled). Its panda_link0 is
    fixed on the satellite's top face at (0, 0.15, 0.25) m, as the UR5 of
    rfsr.urdf.
  - the tool frame panda_tcp: 0.1034 m beyond the hand's flange (Franka's
    TCP offset), with its x axis along the approach direction (the hand's z) as
    rfsr.urdf's ee_link.
  - collision geometry (assumption, no collision meshes are used): the bus as its
    box, each wheel as its disc; each Panda link a cylinder from its joint to the
    next joint's origin (the forearm's parallel to link 4's y axis, 0.0825 m
    beside the elbow, as the arm folds) and a sphere on its joint, radii after Franka Emika's
    published dimension drawing of the arm (housings about 0.12-0.13 m across,
    thinner toward the wrist); the hand a 0.07 x 0.2 x 0.06 m box and its
    closed fingers a 0.02 x 0.06 x 0.045 m box reaching the TCP.
  Units: m, kg, kg m^2, rad, N m, rad/s.
-->
<robot name="rfsr_panda">
  <link name="satellite">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="1.0166666666666667" ixy="0" ixz="0" iyy="1.0166666666666667" iyz="0" izz="1.2"/>
    </inertial>
    <visual>
      <geometry><box size="0.6 0.6 0.5"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.6 0.6 0.5"/></geometry>
    </collision>
  </link>

  <link name="rw_1_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.00395" iyz="0" izz="0.00395"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="rw_1_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_1_link"/>
    <origin xyz="0.12247448713915889 0 -0.013397459621556126" rpy="0 -0.6154797086703875 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>
  <link name="rw_2_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.00395" iyz="0" izz="0.00395"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="rw_2_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_2_link"/>
    <origin xyz="7.49939943260923e-18 0.12247448713915889 -0.013397459621556126" rpy="0 -0.6154797086703875 1.5707963267948966"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>
  <link name="rw_3_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.00395" iyz="0" izz="0.00395"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="rw_3_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_3_link"/>
    <origin xyz="-0.12247448713915889 1.499879886521846e-17 -0.013397459621556126" rpy="0 -0.6154797086703875 3.141592653589793"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>
  <link name="rw_4_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.00395" iyz="0" izz="0.00395"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="rw_4_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_4_link"/>
    <origin xyz="-2.249819829782769e-17 -0.12247448713915889 -0.013397459621556126" rpy="0 -0.6154797086703875 4.71238898038469"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>

  <!-- Franka Emika Panda -->
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.041018 -0.00014 0.049974" rpy="0 0 0"/>
      <mass value="0.629769"/>
      <inertia ixx="0.00315" ixy="8.2904e-07" ixz="0.00015" iyy="0.00388" iyz="8.2299e-06" izz="0.004285"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.1665" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.333"/></geometry>
    </collision>
  </link>
  <joint name="arm_mount" type="fixed">
    <parent link="satellite"/>
    <child link="panda_link0"/>
    <origin xyz="0 0.15 0.25" rpy="0 0 0"/>
  </joint>
  <link name="panda_link1">
    <inertial>
      <origin xyz="0.003875 0.002081 -0.04762" rpy="0 0 0"/>
      <mass value="4.970684"/>
      <inertia ixx="0.70337" ixy="-0.000139" ixz="0.006772" iyy="0.70661" iyz="0.019169" izz="0.009117"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.065"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link2">
    <inertial>
      <origin xyz="-0.003141 -0.02872 0.003495" rpy="0 0 0"/>
      <mass value="0.646926"/>
      <inertia ixx="0.007962" ixy="-0.003925" ixz="0.010254" iyy="0.02811" iyz="0.000704" izz="0.025995"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.065"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.158 0" rpy="0 1.570796326794897 -1.570796326794897"/>
      <geometry><cylinder radius="0.06" length="0.316"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link3">
    <inertial>
      <origin xyz="0.027518 0.039252 -0.066502" rpy="0 0 0"/>
      <mass value="3.228604"/>
      <inertia ixx="0.037242" ixy="-0.004761" ixz="-0.011396" iyy="0.036155" iyz="-0.012805" izz="0.01083"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.060"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.04125 0 0" rpy="0 1.570796326794897 0"/>
      <geometry><cylinder radius="0.055" length="0.0825"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.05317 0.104419 0.027454" rpy="0 0 0"/>
      <mass value="3.587895"/>
      <inertia ixx="0.025853" ixy="0.007796" ixz="-0.001332" iyy="0.019552" iyz="0.008641" izz="0.028323"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.060"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0825 0.192 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.055" length="0.384"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link5">
    <inertial>
      <origin xyz="-0.011953 0.041065 -0.038437" rpy="0 0 0"/>
      <mass value="1.225946"/>
      <inertia ixx="0.035549" ixy="-0.002117" ixz="-0.004037" iyy="0.029474" iyz="0.000229" izz="0.008627"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_link6">
    <inertial>
      <origin xyz="0.060149 -0.014117 -0.010517" rpy="0 0 0"/>
      <mass value="1.666555"/>
      <inertia ixx="0.001964" ixy="0.000109" ixz="-0.001158" iyy="0.004354" iyz="0.000341" izz="0.005433"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.050"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.044 0 0" rpy="0 1.570796326794897 0"/>
      <geometry><cylinder radius="0.045" length="0.088"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_link7">
    <inertial>
      <origin xyz="0.010517 -0.004252 0.061597" rpy="0 0 0"/>
      <mass value="0.735522"/>
      <inertia ixx="0.012516" ixy="-0.000428" ixz="-0.001196" iyy="0.010027" iyz="-0.000741" izz="0.004815"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.050"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.0535" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.107"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_hand">
    <inertial>
      <origin xyz="-0.01 0 0.03" rpy="0 0 0"/>
      <mass value="0.73"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0025" iyz="0" izz="0.0017"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.07 0.2 0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.0809" rpy="0 0 0"/>
      <geometry><box size="0.02 0.06 0.045"/></geometry>
    </collision>
  </link>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0.107" rpy="0 0 -0.7853981633974483"/>
  </joint>
  <link name="panda_tcp"/>
  <joint name="panda_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 -1.5707963267948966 0"/>
  </joint>
</robot>
