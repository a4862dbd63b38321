<!-- Every joint type cio_jax.configuration handles: a free root, a ball, a slide and a
     hinge. Only used by the configuration tests (no MJX compile of dynamics). -->
<mujoco model="joints">
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="sphere" size="0.1" contype="0" conaffinity="0"/>
      <body name="arm" pos="0.2 0 0">
        <joint name="shoulder" type="ball"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" contype="0" conaffinity="0"/>
        <body name="slider" pos="0.3 0 0">
          <joint name="slide" type="slide" axis="1 0 0"/>
          <geom type="box" size="0.05 0.05 0.05" contype="0" conaffinity="0"/>
          <body name="hand" pos="0.1 0 0">
            <joint name="wrist" type="hinge" axis="0 0 1"/>
            <geom type="sphere" size="0.04" contype="0" conaffinity="0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
