<!-- Tiny test character for cio_jax: a free-floating box torso with two hinged legs and
     one contact site at each foot (nq = 9, nv = 8, C = 2). Small on purpose: solver tests
     jacfwd through MJX, and compile time grows with the model. Joint damping and one
     spring exercise MJX's passive forces in the inverse-dynamics oracle tests.
     Reference pose (qpos0): feet exactly on the ground (torso at z = 0.48), the centre of
     mass above the line through the feet (so two vertical forces can hold it). -->
<mujoco model="hopper3d">
  <compiler angle="degree"/>
  <option timestep="0.05" gravity="0 0 -9.81"/>
  <default>
    <joint armature="0.01" damping="0.2" limited="true" range="-60 60"/>
    <geom density="500" contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <body name="torso" pos="0 0 0.48">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.12 0.1 0.04"/>
      <body name="leg_l" pos="0 0.08 -0.04">
        <joint name="hip_l" type="hinge" axis="0 1 0" stiffness="2"/>
        <geom name="leg_l" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.025"/>
        <site name="foot_l" pos="0 0 -0.44"/>
      </body>
      <body name="leg_r" pos="0 -0.08 -0.04">
        <joint name="hip_r" type="hinge" axis="0.2 1 0"/>
        <geom name="leg_r" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.025"/>
        <site name="foot_r" pos="0 0 -0.44"/>
      </body>
    </body>
  </worldbody>
</mujoco>
