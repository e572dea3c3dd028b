<?xml version="1.0"?>
<!--
  rfsr: rotation-floating space robot. Written for rfsr from the facts in SPEC.md §2.
  - satellite: solid cuboid 0.6 x 0.6 x 0.5 m, 20 kg (assumption: size and mass),
    link frame at its centre of mass. It is the floating root (6-DOF free flyer).
  - three reaction wheels (discs: 1.5 kg, radius 0.10 m, thickness 0.04 m, axial
    inertia 0.0075 kg m^2; 600 rad/s, 2 N m; assumption) on continuous joints about
    the satellite's x, y and z axes, inside the box.
  - UR5 kinematics and inertials after the ros-industrial description, with the
    ROS 2 wrist inertias (the legacy file's are 100x too big). Its base_link is fixed
    on the satellite's top face at (0, 0.15, 0.25) m (assumption: mount point,
    chosen so the target pose is reachable with margin).
  - collision geometry (assumption, no collision meshes are used): the bus as its
    box, each wheel as its disc; each UR5 link a cylinder about the segment it
    carries, radii after Universal Robots' UR5 technical specification drawing
    (base 0.149 m across; shoulder and elbow housings about 0.12 m, upper arm
    0.11 m, forearm and wrists 0.09 m) and lengths from the kinematics above;
    the tool (ee_link) a 0.07 m x 0.05 m cylinder on the flange.
  Units: m, kg, kg m^2, rad, N m, rad/s.
-->
<robot name="rfsr">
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

  <link name="rw_x_link">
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
  <link name="rw_y_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.00395" ixy="0" ixz="0" iyy="0.0075" iyz="0" izz="0.00395"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>
  <link name="rw_z_link">
    <inertial>
      <mass value="1.5"/>
      <inertia ixx="0.00395" ixy="0" ixz="0" iyy="0.00395" iyz="0" izz="0.0075"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.04"/></geometry>
    </collision>
  </link>

  <joint name="rw_x_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_x_link"/>
    <origin xyz="0.15 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>
  <joint name="rw_y_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_y_link"/>
    <origin xyz="0 -0.15 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>
  <joint name="rw_z_joint" type="continuous">
    <parent link="satellite"/>
    <child link="rw_z_link"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="2.0" velocity="600.0"/>
  </joint>

  <!-- UR5 -->
  <link name="base_link">
    <inertial>
      <mass value="4.0"/>
      <inertia ixx="0.00443333156" ixy="0" ixz="0" iyy="0.00443333156" iyz="0" izz="0.0072"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.086"/></geometry>
    </collision>
  </link>
  <joint name="arm_mount" type="fixed">
    <parent link="satellite"/>
    <child link="base_link"/>
    <origin xyz="0 0.15 0.25" rpy="0 0 0"/>
  </joint>

  <link name="shoulder_link">
    <inertial>
      <mass value="3.7"/>
      <inertia ixx="0.010267495893" ixy="0" ixz="0" iyy="0.010267495893" iyz="0" izz="0.00666"/>
    </inertial>
    <collision>
      <origin xyz="0 0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.15"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0 0.28" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.22689067591" ixy="0" ixz="0" iyy="0.22689067591" iyz="0" izz="0.0151074"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.2125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.425"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="forearm_link">
    <inertial>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.049443313556" ixy="0" ixz="0" iyy="0.049443313556" iyz="0" izz="0.004095"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.196125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.39225"/></geometry>
    </collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150.0" velocity="3.15"/>
  </joint>

  <link name="wrist_1_link">
    <inertial>
      <mass value="1.219"/>
      <inertia ixx="0.00201389" ixy="0" ixz="0" iyy="0.00201389" iyz="0" izz="0.0021942"/>
    </inertial>
    <collision>
      <origin xyz="0 0.05 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
    </collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.5707963267948966 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
  </joint>

  <link name="wrist_2_link">
    <inertial>
      <mass value="1.219"/>
      <inertia ixx="0.00183104" ixy="0" ixz="0" iyy="0.00183104" iyz="0" izz="0.0021942"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
    </collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
  </joint>

  <link name="wrist_3_link">
    <inertial>
      <mass value="0.1879"/>
      <inertia ixx="8.0625e-5" ixy="0" ixz="0" iyy="8.0625e-5" iyz="0" izz="1.32117e-4"/>
    </inertial>
    <collision>
      <origin xyz="0 0.045 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.2"/>
  </joint>

  <!-- Tool frame: x is the approach axis (wrist_3's y axis, the flange normal). -->
  <link name="ee_link">
    <collision>
      <origin xyz="0.025 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.05"/></geometry>
    </collision>
  </link>
  <joint name="ee_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="ee_link"/>
    <origin xyz="0 0.0823 0" rpy="0 0 1.5707963267948966"/>
  </joint>
</robot>
