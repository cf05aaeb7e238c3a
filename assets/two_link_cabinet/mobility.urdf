<?xml version="1.0" ?>
<robot name="StorageFurniture_two_link_cabinet">
  <link name="base" />
  <link name="link_2">
    <visual name="link_2">
      <geometry>
        <mesh filename="textured_objs/link_2.obj" />
      </geometry>
    </visual>
    <collision>
      <geometry>
        <mesh filename="textured_objs/link_2.obj" />
      </geometry>
    </collision>
  </link>
  <link name="link_0">
    <visual name="link_0">
      <origin xyz="0 -0.3394 -0.25" rpy="0 0 0" />
      <geometry>
        <mesh filename="textured_objs/link_0.obj" />
      </geometry>
    </visual>
    <collision>
      <origin xyz="0 -0.3394 -0.25" rpy="0 0 0" />
      <geometry>
        <mesh filename="textured_objs/link_0.obj" />
      </geometry>
    </collision>
  </link>
  <link name="link_1">
    <visual name="link_1">
      <origin xyz="-0.4 0.205 -0.27" rpy="0 0 0" />
      <geometry>
        <mesh filename="textured_objs/link_1.obj" />
      </geometry>
    </visual>
    <collision>
      <origin xyz="-0.4 0.205 -0.27" rpy="0 0 0" />
      <geometry>
        <mesh filename="textured_objs/link_1.obj" />
      </geometry>
    </collision>
  </link>
  <joint name="joint_2" type="fixed">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 -1.5707963267948966" />
    <parent link="base" />
    <child link="link_2" />
  </joint>
  <joint name="joint_0" type="prismatic">
    <origin xyz="0 0.3394 0.25" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <parent link="link_2" />
    <child link="link_0" />
    <limit lower="0" upper="0.35" effort="100" velocity="10" />
  </joint>
  <joint name="joint_1" type="revolute">
    <origin xyz="0.4 -0.205 0.27" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <parent link="link_2" />
    <child link="link_1" />
    <limit lower="0" upper="1.5707963267948966" effort="100" velocity="10" />
  </joint>
</robot>
