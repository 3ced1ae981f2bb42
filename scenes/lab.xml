<!-- lab: an open indoor capture hall (20 m x 16 m, 4 m high) like LiDARHuman26M's room: a
     tripod sensor at one end, a few objects, a cart pushed along a path (mocap), a ball
     rolling under physics (free body), two people walking. Conventions: simlidar/scene.py. -->
<mujoco model="lab">
  <compiler angle="degree"/>
  <option timestep="0.004"/>
  <asset>
    <material name="floor_vinyl" rgba="0.55 0.55 0.5 1"/>
    <material name="plaster" rgba="0.9 0.9 0.88 1"/>
    <material name="wood" rgba="0.6 0.45 0.3 1"/>
    <material name="metal" rgba="0.5 0.5 0.55 1"/>
    <material name="cardboard" rgba="0.7 0.55 0.35 1"/>
    <material name="rubber" rgba="0.8 0.2 0.1 1"/>
    <mesh name="ramp" vertex="0 0 0  1.2 0 0  0 0.8 0  1.2 0.8 0  0 0 0.5  0 0.8 0.5"
          face="0 2 1  1 2 3  0 1 4  2 5 3  0 4 2  2 4 5  1 3 4  3 5 4"/>
  </asset>
  <custom>
    <numeric name="path_cart" data="0.7  -6 -5 0   6 -5 0"/>
    <numeric name="vel_ball" data="1.5 0.6 0  0 0 0"/>
    <numeric name="person_a" data="1.0  -6 3   6 3"/>
    <numeric name="person_b" data="0.8  2.5 -6   2.5 6"/>
  </custom>
  <worldbody>
    <light pos="0 0 3.8" dir="0 0 -1"/>
    <geom name="ground_floor" type="plane" size="10 8 0.1" material="floor_vinyl"/>
    <geom name="building_wall_north" type="box" pos="0 8.1 2" size="10.2 0.1 2" material="plaster"/>
    <geom name="building_wall_south" type="box" pos="0 -8.1 2" size="10.2 0.1 2" material="plaster"/>
    <geom name="building_wall_east" type="box" pos="10.1 0 2" size="0.1 8 2" material="plaster"/>
    <geom name="building_wall_west" type="box" pos="-10.1 0 2" size="0.1 8 2" material="plaster"/>
    <geom name="building_ceiling" type="box" pos="0 0 4.1" size="10.2 8.2 0.1" material="plaster"/>
    <geom name="pole_pillar_1" type="cylinder" pos="-5 -2.5 2" size="0.25 2" material="plaster"/>
    <geom name="pole_pillar_2" type="cylinder" pos="-5 2.5 2" size="0.25 2" material="plaster"/>
    <geom name="clutter_table" type="box" pos="-7.5 5.5 0.375" size="1 0.5 0.375" material="wood"/>
    <geom name="clutter_crate_1" type="box" pos="4 5.8 0.3" size="0.4 0.4 0.3" material="cardboard"/>
    <geom name="clutter_crate_2" type="box" pos="4.1 5.8 0.8" size="0.3 0.3 0.2" euler="0 0 20" material="cardboard"/>
    <geom name="clutter_ramp" type="mesh" mesh="ramp" pos="6 -7 0" material="wood"/>
    <geom name="clutter_stool" type="capsule" pos="-3 6 0.35" size="0.2 0.15" material="metal"/>
    <geom name="clutter_mat" type="ellipsoid" pos="-8 -6 0.02" size="0.8 0.5 0.02" material="rubber"/>
    <body name="cart" mocap="true" pos="-6 -5 0">
      <geom name="clutter_cart_bed" type="box" pos="0 0 0.5" size="0.5 0.3 0.05" material="metal"/>
      <geom name="clutter_cart_load" type="box" pos="0 0 0.75" size="0.4 0.25 0.2" material="cardboard"/>
      <geom name="clutter_cart_post" type="cylinder" pos="-0.45 0 0.75" size="0.02 0.25" material="metal"/>
    </body>
    <body name="ball" pos="-4 -1 0.2">
      <freejoint/>
      <geom name="clutter_ball" type="sphere" size="0.2" material="rubber" mass="0.5"/>
    </body>
    <site name="lidar_tripod" pos="7 0 1.5" euler="0 0 180"/>
    <site name="lidar_corner" pos="-9.5 -7.5 3.2" euler="0 20 37"/>
    <site name="subject_region" type="box" pos="0 0 0" size="2 2 0.01" rgba="0 1 0 0.2"/>
  </worldbody>
</mujoco>
