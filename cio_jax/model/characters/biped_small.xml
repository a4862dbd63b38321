<!-- cio_jax biped_small: the biped scaled by 0.6 (0.95 m tall), with arms.
     Free root at the pelvis; per leg hip (3 dofs), knee (1), ankle (2); per arm shoulder (2),
     elbow (1), all actuated; box feet with heel and toe sites at the sole (the candidate
     contact points). The arms touch nothing: what they do comes out of the optimisation. -->
<mujoco model="biped_small">
  <compiler angle="degree"/>
  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <option timestep="0.05" gravity="0 0 -9.81"/>
  <default>
    <joint armature="0.002592" damping="0" limited="true"/>
    <geom density="1000" contype="0" conaffinity="0" rgba="0.75 0.6 0.45 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="25"/>
    <site size="0.0072" rgba="0.9 0.1 0.1 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.55 0.6 0.65" rgb2="0.7 0.75 0.8"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="10 10 0.1" material="grid" contype="1" conaffinity="1"/>
    <body name="pelvis" pos="0 0 0.576">
      <freejoint name="root"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.054 0 0 0.054 0" size="0.042"/>
      <geom name="torso" type="capsule" fromto="0 0 0.03 0 0 0.252" size="0.054"/>
      <geom name="head" type="sphere" pos="0 0 0.348" size="0.054"/>
      <body name="upper_arm_l" pos="0 0.084 0.24">
        <joint name="shoulder_y_l" type="hinge" axis="0 1 0" range="-90 90"/>
        <joint name="shoulder_x_l" type="hinge" axis="1 0 0" range="0 90"/>
        <geom name="upper_arm_l" type="capsule" fromto="0 0 0 0 0 -0.168" size="0.024"/>
        <body name="forearm_l" pos="0 0 -0.168">
          <joint name="elbow_l" type="hinge" axis="0 1 0" range="-140 0"/>
          <geom name="forearm_l" type="capsule" fromto="0 0 0 0 0 -0.156" size="0.021"/>
        </body>
      </body>
      <body name="upper_arm_r" pos="0 -0.084 0.24">
        <joint name="shoulder_y_r" type="hinge" axis="0 1 0" range="-90 90"/>
        <joint name="shoulder_x_r" type="hinge" axis="1 0 0" range="-90 0"/>
        <geom name="upper_arm_r" type="capsule" fromto="0 0 0 0 0 -0.168" size="0.024"/>
        <body name="forearm_r" pos="0 0 -0.168">
          <joint name="elbow_r" type="hinge" axis="0 1 0" range="-140 0"/>
          <geom name="forearm_r" type="capsule" fromto="0 0 0 0 0 -0.156" size="0.021"/>
        </body>
      </body>
      <body name="thigh_l" pos="0 0.06 -0.03">
        <joint name="hip_x_l" type="hinge" axis="1 0 0" range="-30 45"/>
        <joint name="hip_z_l" type="hinge" axis="0 0 1" range="-40 40"/>
        <joint name="hip_y_l" type="hinge" axis="0 1 0" range="-110 40"/>
        <geom name="thigh_l" type="capsule" fromto="0 0 0 0 0 -0.252" size="0.03"/>
        <body name="shin_l" pos="0 0 -0.252">
          <joint name="knee_l" type="hinge" axis="0 1 0" range="0 150"/>
          <geom name="shin_l" type="capsule" fromto="0 0 0 0 0 -0.252" size="0.027"/>
          <body name="foot_l" pos="0 0 -0.252">
            <joint name="ankle_y_l" type="hinge" axis="0 1 0" range="-50 50"/>
            <joint name="ankle_x_l" type="hinge" axis="1 0 0" range="-30 30"/>
            <geom name="foot_l" type="box" pos="0.027 0 -0.03" size="0.06 0.027 0.012"/>
            <site name="heel_in_l" pos="-0.033 -0.024 -0.042"/>
            <site name="heel_out_l" pos="-0.033 0.024 -0.042"/>
            <site name="toe_in_l" pos="0.087 -0.024 -0.042"/>
            <site name="toe_out_l" pos="0.087 0.024 -0.042"/>
          </body>
        </body>
      </body>
      <body name="thigh_r" pos="0 -0.06 -0.03">
        <joint name="hip_x_r" type="hinge" axis="1 0 0" range="-45 30"/>
        <joint name="hip_z_r" type="hinge" axis="0 0 1" range="-40 40"/>
        <joint name="hip_y_r" type="hinge" axis="0 1 0" range="-110 40"/>
        <geom name="thigh_r" type="capsule" fromto="0 0 0 0 0 -0.252" size="0.03"/>
        <body name="shin_r" pos="0 0 -0.252">
          <joint name="knee_r" type="hinge" axis="0 1 0" range="0 150"/>
          <geom name="shin_r" type="capsule" fromto="0 0 0 0 0 -0.252" size="0.027"/>
          <body name="foot_r" pos="0 0 -0.252">
            <joint name="ankle_y_r" type="hinge" axis="0 1 0" range="-50 50"/>
            <joint name="ankle_x_r" type="hinge" axis="1 0 0" range="-30 30"/>
            <geom name="foot_r" type="box" pos="0.027 0 -0.03" size="0.06 0.027 0.012"/>
            <site name="heel_in_r" pos="-0.033 0.024 -0.042"/>
            <site name="heel_out_r" pos="-0.033 -0.024 -0.042"/>
            <site name="toe_in_r" pos="0.087 0.024 -0.042"/>
            <site name="toe_out_r" pos="0.087 -0.024 -0.042"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip_x_l"/>
    <motor joint="hip_z_l"/>
    <motor joint="hip_y_l"/>
    <motor joint="knee_l"/>
    <motor joint="ankle_y_l"/>
    <motor joint="ankle_x_l"/>
    <motor joint="hip_x_r"/>
    <motor joint="hip_z_r"/>
    <motor joint="hip_y_r"/>
    <motor joint="knee_r"/>
    <motor joint="ankle_y_r"/>
    <motor joint="ankle_x_r"/>
    <motor joint="shoulder_y_l" gear="10"/>
    <motor joint="shoulder_x_l" gear="10"/>
    <motor joint="elbow_l" gear="10"/>
    <motor joint="shoulder_y_r" gear="10"/>
    <motor joint="shoulder_x_r" gear="10"/>
    <motor joint="elbow_r" gear="10"/>
  </actuator>
</mujoco>
