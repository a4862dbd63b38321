<!-- cio_jax dog: a dog-like quadruped. Free root at the body (a capsule along x, the head
     forward); per leg hip (abduction about x, flexion about y) and knee (about y: the front
     knees bend backward, the hind ones forward), all actuated; a foot sphere at each shin's
     end with a site at its bottom (the four candidate contact points). Standing: legs
     straight down, the body 0.52 m above the ground. -->
<mujoco model="dog">
  <compiler angle="degree"/>
  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.05" gravity="0 0 -9.81"/>
  <default>
    <joint armature="0.01" damping="0" limited="true"/>
    <geom density="1000" contype="0" conaffinity="0" rgba="0.6 0.45 0.3 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="80"/>
    <site size="0.012" rgba="0.9 0.1 0.1 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.55 0.6 0.65" rgb2="0.7 0.75 0.8"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="10 10 0.1" material="grid" contype="1" conaffinity="1"/>
    <body name="torso" pos="0 0 0.52">
      <freejoint name="root"/>
      <geom name="torso" type="capsule" fromto="-0.3 0 0 0.3 0 0" size="0.1"/>
      <geom name="head" type="sphere" pos="0.45 0 0.12" size="0.08"/>
      <body name="thigh_fl" pos="0.25 0.12 -0.05">
        <joint name="hip_x_fl" type="hinge" axis="1 0 0" range="-30 30"/>
        <joint name="hip_y_fl" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="thigh_fl" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.04"/>
        <body name="shin_fl" pos="0 0 -0.22">
          <joint name="knee_fl" type="hinge" axis="0 1 0" range="0 130"/>
          <geom name="shin_fl" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.03"/>
          <geom name="foot_fl" type="sphere" pos="0 0 -0.22" size="0.03"/>
          <site name="foot_fl" pos="0 0 -0.25"/>
        </body>
      </body>
      <body name="thigh_fr" pos="0.25 -0.12 -0.05">
        <joint name="hip_x_fr" type="hinge" axis="1 0 0" range="-30 30"/>
        <joint name="hip_y_fr" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="thigh_fr" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.04"/>
        <body name="shin_fr" pos="0 0 -0.22">
          <joint name="knee_fr" type="hinge" axis="0 1 0" range="0 130"/>
          <geom name="shin_fr" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.03"/>
          <geom name="foot_fr" type="sphere" pos="0 0 -0.22" size="0.03"/>
          <site name="foot_fr" pos="0 0 -0.25"/>
        </body>
      </body>
      <body name="thigh_hl" pos="-0.25 0.12 -0.05">
        <joint name="hip_x_hl" type="hinge" axis="1 0 0" range="-30 30"/>
        <joint name="hip_y_hl" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="thigh_hl" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.04"/>
        <body name="shin_hl" pos="0 0 -0.22">
          <joint name="knee_hl" type="hinge" axis="0 1 0" range="-130 0"/>
          <geom name="shin_hl" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.03"/>
          <geom name="foot_hl" type="sphere" pos="0 0 -0.22" size="0.03"/>
          <site name="foot_hl" pos="0 0 -0.25"/>
        </body>
      </body>
      <body name="thigh_hr" pos="-0.25 -0.12 -0.05">
        <joint name="hip_x_hr" type="hinge" axis="1 0 0" range="-30 30"/>
        <joint name="hip_y_hr" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="thigh_hr" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.04"/>
        <body name="shin_hr" pos="0 0 -0.22">
          <joint name="knee_hr" type="hinge" axis="0 1 0" range="-130 0"/>
          <geom name="shin_hr" type="capsule" fromto="0 0 0 0 0 -0.22" size="0.03"/>
          <geom name="foot_hr" type="sphere" pos="0 0 -0.22" size="0.03"/>
          <site name="foot_hr" pos="0 0 -0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip_x_fl"/>
    <motor joint="hip_y_fl"/>
    <motor joint="knee_fl"/>
    <motor joint="hip_x_fr"/>
    <motor joint="hip_y_fr"/>
    <motor joint="knee_fr"/>
    <motor joint="hip_x_hl"/>
    <motor joint="hip_y_hl"/>
    <motor joint="knee_hl"/>
    <motor joint="hip_x_hr"/>
    <motor joint="hip_y_hr"/>
    <motor joint="knee_hr"/>
  </actuator>
</mujoco>
