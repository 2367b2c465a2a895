<?xml version="1.0"?>
<!--
  Franka Emika Panda, arm and hand, for Drake (package://ncds_drake_models/panda/panda_arm_hand.urdf).

  Kinematics, limits and inertial parameters are the published franka_description values
  (see /work/shared/panda_facts.md and models/README.md); the geometry is our own coarse
  primitive approximation so the model works offline, without meshes.

  Units: metres, radians, kilograms, kg m^2 (about the link's centre of mass, link frame).

  Conventions:
  * Every revolute axis is the child frame's z axis.
  * Visuals: cylinders between joints (white), joint housings (dark), hand and fingers
    (grey/dark). Collisions: spheres along each link (cheap, robust distance queries) and
    boxes for the finger pads (flat surfaces for grasping).
  * panda_link8 (flange) and panda_tcp carry no inertia: they are welded to massive links,
    which Drake accepts.
  * The two finger joints are independent (no <mimic>), so the model works with every
    discrete contact solver; a controller drives them together if it wants a symmetric grip.
-->
<robot xmlns:drake="http://drake.mit.edu" name="panda">

  <material name="panda_white">
    <color rgba="0.95 0.95 0.95 1"/>
  </material>
  <material name="panda_grey">
    <color rgba="0.72 0.72 0.75 1"/>
  </material>
  <material name="panda_dark">
    <color rgba="0.16 0.16 0.18 1"/>
  </material>

  <!-- ===================================== base ===================================== -->
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.025566 -2.88e-05 0.057332" rpy="0 0 0"/>
      <mass value="2.92"/>
      <inertia ixx="0.00782229" ixy="-1.5619e-05" ixz="-0.00126006"
               iyy="0.0109028" iyz="1.0823e-05" izz="0.0102356"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <!-- Cable connector block behind the base. -->
      <origin xyz="-0.085 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.09 0.11 0.10"/></geometry>
      <material name="panda_grey"/>
    </visual>
    <!-- Sphere centres are at least one radius above z = 0 so a base mounted on a table
         top does not start in contact with it. -->
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.08 -0.03 0.05" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.08 0.03 0.05" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>

  <!-- ================================== shoulder (1) ================================== -->
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.1750" effort="87" drake:acceleration="15"/>
  </joint>

  <link name="panda_link1">
    <inertial>
      <origin xyz="0 -0.0324958 -0.0675818" rpy="0 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="0.0180417" ixy="0" ixz="0"
               iyy="0.0159136" iyz="0.00467584" izz="0.00620691"/>
    </inertial>
    <visual>
      <!-- Column from the top of the base (z = 0.14 in link0) up to the shoulder axis. -->
      <origin xyz="0 0 -0.0965" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.193"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.183" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.02"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.16" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.08" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>

  <!-- ================================== shoulder (2) ================================== -->
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.1750" effort="87" drake:acceleration="7.5"/>
  </joint>

  <link name="panda_link2">
    <inertial>
      <origin xyz="0 -0.06861 0.0322285" rpy="0 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="0.0182856" ixy="0" ixz="0"
               iyy="0.00621358" iyz="-0.00472844" izz="0.0161514"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <!-- Upper arm runs along -y towards joint 3. -->
      <origin xyz="0 -0.11 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.22"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.09 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.18 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>

  <!-- ================================== upper arm (3) ================================= -->
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.1750" effort="87" drake:acceleration="10"/>
  </joint>

  <link name="panda_link3">
    <inertial>
      <origin xyz="0.0469893 0.0316374 -0.031704" rpy="0 0 0"/>
      <mass value="2.38"/>
      <inertia ixx="0.00771377" ixy="-0.00248491" ixz="-0.00332148"
               iyy="0.00989108" iyz="-0.00217796" izz="0.00811724"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.048" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.096"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.063" length="0.02"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <!-- Elbow offset (0.0825 m) out to the joint 4 axis. -->
      <origin xyz="0.04125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.055" length="0.0825"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.07" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>

  <!-- ===================================== elbow (4) ================================== -->
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.1750" effort="87" drake:acceleration="12.5"/>
  </joint>

  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.0360446 0.0336853 0.031882" rpy="0 0 0"/>
      <mass value="2.38"/>
      <inertia ixx="0.00799664" ixy="0.00347096" ixz="-0.00241223"
               iyy="0.00825391" iyz="0.00235774" izz="0.0102515"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <origin xyz="-0.04125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.055" length="0.0825"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="-0.0825 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <!-- Start of the forearm, along +y towards joint 5. -->
      <origin xyz="-0.0825 0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0825 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.0825 0.08 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>

  <!-- ==================================== forearm (5) ================================= -->
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.610" effort="12" drake:acceleration="15"/>
  </joint>

  <link name="panda_link5">
    <inertial>
      <origin xyz="0 0.0610427 -0.104176" rpy="0 0 0"/>
      <mass value="2.74"/>
      <inertia ixx="0.0303714" ixy="6.5028e-07" ixz="-1.0513e-05"
               iyy="0.0288753" iyz="-0.00775653" izz="0.00444134"/>
    </inertial>
    <visual>
      <!-- Forearm from the end of link4 (z = -0.264 here) up to the wrist axis. -->
      <origin xyz="0 0 -0.132" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.264"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.254" rpy="0 0 0"/>
      <geometry><cylinder radius="0.058" length="0.02"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <!-- The forearm's bulge on its +y side (where its centre of mass lies). -->
      <origin xyz="0 0.055 -0.145" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.13"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.24" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 -0.10" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.055 -0.11" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.055 -0.18" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>

  <!-- ===================================== wrist (6) ================================== -->
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.610" effort="12" drake:acceleration="20"/>
  </joint>

  <link name="panda_link6">
    <inertial>
      <origin xyz="0.0510509 0.009108 0.0106343" rpy="0 0 0"/>
      <mass value="1.55"/>
      <inertia ixx="0.00303336" ixy="-0.000437277" ixz="0.000629257"
               iyy="0.0040448" iyz="0.000130472" izz="0.00558234"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.11"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <origin xyz="0.044 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.045" length="0.088"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.05 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
  </link>

  <!-- ===================================== wrist (7) ================================== -->
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.610" effort="12" drake:acceleration="20"/>
  </joint>

  <link name="panda_link7">
    <inertial>
      <origin xyz="0.0109695 0.0107965 0.0650411" rpy="0 0 0"/>
      <mass value="0.54"/>
      <inertia ixx="0.000888869" ixy="-0.000122391" ixz="3.987e-05"
               iyy="0.000888001" iyz="-9.3383e-05" izz="0.000717683"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
      <material name="panda_white"/>
    </visual>
    <visual>
      <!-- Flange disk, ending at the flange plane (z = 0.107). -->
      <origin xyz="0 0 0.0985" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.017"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
  </link>

  <!-- ===================================== flange ===================================== -->
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>

  <!-- No inertial, as in franka_description: it is welded to link7. -->
  <link name="panda_link8"/>

  <!-- ====================================== hand ====================================== -->
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>

  <link name="panda_hand">
    <inertial>
      <origin xyz="0 0.0015244 0.0275912" rpy="0 0 0"/>
      <mass value="0.73"/>
      <inertia ixx="0.0027856" ixy="0" ixz="0"
               iyy="0.000400033" iyz="0" izz="0.00256378"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0042" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.0084"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <visual>
      <!-- Gripper body: 0.2 m wide along the finger (y) axis, up to the finger base. -->
      <origin xyz="0 0 0.0334" rpy="0 0 0"/>
      <geometry><box size="0.06 0.20 0.05"/></geometry>
      <material name="panda_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.06 0.03" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.02 0.03" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.02 0.03" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.06 0.03" rpy="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>

  <!-- Tool centre point between the fingertips; a massless frame for controllers. -->
  <joint name="panda_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>

  <link name="panda_tcp"/>

  <!-- ===================================== fingers ==================================== -->
  <!-- q = 0: closed; q = 0.04: fully open (each finger travels 4 cm). -->
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="20"/>
  </joint>

  <link name="panda_leftfinger">
    <inertial>
      <origin xyz="0 0.0145644 0.0227941" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.0122e-05" ixy="0" ixz="0"
               iyy="2.9587e-05" iyz="0" izz="6.9513e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.011 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.018 0.05"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0.011 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.018 0.05"/></geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="20"/>
  </joint>

  <!-- Mirror image of the left finger in the hand's y = 0 plane (COM y negated; the
       published tensor has no xy/yz products, so it is unchanged by the mirror). -->
  <link name="panda_rightfinger">
    <inertial>
      <origin xyz="0 -0.0145644 0.0227941" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.0122e-05" ixy="0" ixz="0"
               iyy="2.9587e-05" iyz="0" izz="6.9513e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.011 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.018 0.05"/></geometry>
      <material name="panda_dark"/>
    </visual>
    <collision>
      <origin xyz="0 -0.011 0.025" rpy="0 0 0"/>
      <geometry><box size="0.02 0.018 0.05"/></geometry>
      <drake:proximity_properties>
        <drake:mu_dynamic value="1.0"/>
        <drake:mu_static value="1.0"/>
      </drake:proximity_properties>
    </collision>
  </link>

  <!-- ================================== transmissions ================================= -->
  <!-- Drake reads only SimpleTransmission; it creates one actuator per block with the
       joint's effort limit. drake:rotor_inertia and drake:gear_ratio give the reflected
       rotor inertia (gear_ratio^2 * rotor_inertia) that the real drives add. -->
  <transmission name="panda_tran_1">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint1"/>
    <actuator name="panda_motor_1">
      <drake:rotor_inertia value="6.057e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_2">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint2"/>
    <actuator name="panda_motor_2">
      <drake:rotor_inertia value="6.057e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_3">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint3"/>
    <actuator name="panda_motor_3">
      <drake:rotor_inertia value="4.625e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_4">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint4"/>
    <actuator name="panda_motor_4">
      <drake:rotor_inertia value="4.625e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_5">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint5"/>
    <actuator name="panda_motor_5">
      <drake:rotor_inertia value="2.055e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_6">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint6"/>
    <actuator name="panda_motor_6">
      <drake:rotor_inertia value="2.055e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <transmission name="panda_tran_7">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_joint7"/>
    <actuator name="panda_motor_7">
      <drake:rotor_inertia value="2.055e-5"/>
      <drake:gear_ratio value="100"/>
    </actuator>
  </transmission>
  <!-- Finger drives: no published rotor data, so plain force actuators. -->
  <transmission name="panda_tran_finger_1">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_finger_joint1"/>
    <actuator name="panda_finger_motor_1"/>
  </transmission>
  <transmission name="panda_tran_finger_2">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="panda_finger_joint2"/>
    <actuator name="panda_finger_motor_2"/>
  </transmission>

  <!-- The hand, its fingers and the wrist link overlap by construction (the hand spheres
       over-approximate a 6 cm deep body); contact among them is never meaningful. -->
  <drake:collision_filter_group name="panda_hand_group">
    <drake:member link="panda_link7"/>
    <drake:member link="panda_hand"/>
    <drake:member link="panda_leftfinger"/>
    <drake:member link="panda_rightfinger"/>
    <drake:ignored_collision_filter_group name="panda_hand_group"/>
  </drake:collision_filter_group>
</robot>
