<!-- cio_jax swimmer: a free-floating body with four fins of two dofs each (flap about the
     body's long axis, feather about the fin's span), in water. Uniform density 1000 kg/m^3
     makes it neutrally buoyant, so gravity and buoyancy cancel: the model has zero gravity.
     The fins are thin boxes: the fluid model treats each as a flat plate. -->
<mujoco model="swimmer">
  <compiler angle="degree"/>
  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.05" gravity="0 0 0" density="0"/>
  <default>
    <joint armature="0.002" damping="0" limited="true"/>
    <geom density="1000" contype="0" conaffinity="0" rgba="0.3 0.55 0.8 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="20"/>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <body name="torso" pos="0 0 0">
      <freejoint name="root"/>
      <geom name="body" type="capsule" fromto="-0.25 0 0 0.25 0 0" size="0.08"/>
      <geom name="nose" type="sphere" pos="0.3 0 0" size="0.04" rgba="0.9 0.8 0.3 1"/>
      <body name="fin_fl" pos="0.15 0.08 0">
        <joint name="flap_fl" type="hinge" axis="1 0 0" range="-70 70"/>
        <joint name="feather_fl" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="fin_fl" type="box" pos="0 0.12 0" size="0.07 0.12 0.005" rgba="0.9 0.5 0.2 1"/>
      </body>
      <body name="fin_fr" pos="0.15 -0.08 0">
        <joint name="flap_fr" type="hinge" axis="1 0 0" range="-70 70"/>
        <joint name="feather_fr" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="fin_fr" type="box" pos="0 -0.12 0" size="0.07 0.12 0.005" rgba="0.9 0.5 0.2 1"/>
      </body>
      <body name="fin_bl" pos="-0.15 0.08 0">
        <joint name="flap_bl" type="hinge" axis="1 0 0" range="-70 70"/>
        <joint name="feather_bl" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="fin_bl" type="box" pos="0 0.12 0" size="0.07 0.12 0.005" rgba="0.9 0.5 0.2 1"/>
      </body>
      <body name="fin_br" pos="-0.15 -0.08 0">
        <joint name="flap_br" type="hinge" axis="1 0 0" range="-70 70"/>
        <joint name="feather_br" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="fin_br" type="box" pos="0 -0.12 0" size="0.07 0.12 0.005" rgba="0.9 0.5 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="flap_fl"/> <motor joint="feather_fl"/>
    <motor joint="flap_fr"/> <motor joint="feather_fr"/>
    <motor joint="flap_bl"/> <motor joint="feather_bl"/>
    <motor joint="flap_br"/> <motor joint="feather_br"/>
  </actuator>
</mujoco>
