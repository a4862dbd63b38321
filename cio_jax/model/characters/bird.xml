<!-- cio_jax bird: the swimmer's body with two opposing two-segment wings, in air. Free root
     at the body (x forward); per wing a shoulder of three dofs (flap about the body's long
     axis x, sweep about z, feather about the wing's span y) and a wrist (flap about x), all
     actuated. The four wing segments are thin boxes: the fluid model (air, 1.2 kg/m^3, the
     spec's medium_density) treats each as a flat plate; 0.35 m^2 of wing in all. Light
     as a bird: density 40 kg/m^3 (0.6 kg). MuJoCo's own fluid model is off (density="0"). -->
<mujoco model="bird">
  <compiler angle="degree"/>
  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.05" gravity="0 0 -9.81" density="0"/>
  <default>
    <joint armature="0.0005" damping="0" limited="true"/>
    <geom density="40" contype="0" conaffinity="0" rgba="0.45 0.45 0.5 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="5"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.55 0.6 0.65" rgb2="0.7 0.75 0.8"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="10 10 0.1" material="grid"/>
    <body name="torso" pos="0 0 1.5">
      <freejoint name="root"/>
      <geom name="body" type="capsule" fromto="-0.25 0 0 0.25 0 0" size="0.08"/>
      <geom name="beak" type="sphere" pos="0.3 0 0" size="0.04" rgba="0.9 0.8 0.3 1"/>
      <body name="arm_l" pos="0 0.08 0.02">
        <joint name="flap_l" type="hinge" axis="1 0 0" range="-80 80"/>
        <joint name="sweep_l" type="hinge" axis="0 0 1" range="-40 40"/>
        <joint name="feather_l" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="arm_l" type="box" pos="0 0.2 0" size="0.12 0.2 0.004" rgba="0.85 0.85 0.9 1" density="8"/>
        <body name="hand_l" pos="0 0.4 0">
          <joint name="wrist_l" type="hinge" axis="1 0 0" range="-60 60"/>
          <geom name="hand_l" type="box" pos="0 0.2 0" size="0.1 0.2 0.004" rgba="0.85 0.85 0.9 1" density="8"/>
        </body>
      </body>
      <body name="arm_r" pos="0 -0.08 0.02">
        <joint name="flap_r" type="hinge" axis="1 0 0" range="-80 80"/>
        <joint name="sweep_r" type="hinge" axis="0 0 1" range="-40 40"/>
        <joint name="feather_r" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="arm_r" type="box" pos="0 -0.2 0" size="0.12 0.2 0.004" rgba="0.85 0.85 0.9 1" density="8"/>
        <body name="hand_r" pos="0 -0.4 0">
          <joint name="wrist_r" type="hinge" axis="1 0 0" range="-60 60"/>
          <geom name="hand_r" type="box" pos="0 -0.2 0" size="0.1 0.2 0.004" rgba="0.85 0.85 0.9 1" density="8"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="flap_l"/> <motor joint="sweep_l"/> <motor joint="feather_l"/> <motor joint="wrist_l"/>
    <motor joint="flap_r"/> <motor joint="sweep_r"/> <motor joint="feather_r"/> <motor joint="wrist_r"/>
  </actuator>
</mujoco>
