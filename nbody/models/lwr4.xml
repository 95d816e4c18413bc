<!-- The built-in 7-DOF LWR4-like arm of reachset (written for this project; see nbody/lwr4.py
     for the kinematics and the approximate link inertias). Loaded by nbody.mjcf.builtin();
     tests/test_mjcf.py checks that it compiles to the same model as nbody.lwr4.model(). -->
<mujoco model="lwr4_like">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" rgba="1 0.5 0.1 1"/>
    <motor ctrllimited="false"/>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <geom type="cylinder" size="0.07 0.055" pos="0 0 0.055"/>
    <body name="link1" pos="0.0 0.0 0.11">
      <joint name="j1" axis="0 0 1"/>
      <inertial pos="0.0 -0.03 0.12" mass="2.7" diaginertia="0.01764 0.01764 0.00486"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.208" size="0.054"/>
      <body name="link2" pos="0.0 0.0 0.2">
        <joint name="j2" axis="0 1 0"/>
        <inertial pos="0.0 0.03 0.08" mass="2.7" diaginertia="0.01764 0.01764 0.00486"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.208" size="0.054"/>
        <body name="link3" pos="0.0 0.0 0.2">
          <joint name="j3" axis="0 0 1"/>
          <inertial pos="0.0 0.03 0.12" mass="2.7" diaginertia="0.01764 0.01764 0.00486"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.208" size="0.054"/>
          <body name="link4" pos="0.0 0.0 0.2">
            <joint name="j4" axis="0 1 0"/>
            <inertial pos="0.0 -0.03 0.08" mass="2.7" diaginertia="0.01764 0.01764 0.00486"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.208" size="0.054"/>
            <body name="link5" pos="0.0 0.0 0.2">
              <joint name="j5" axis="0 0 1"/>
              <inertial pos="0.0 0.0 0.1" mass="1.7" diaginertia="0.00719667 0.00719667 0.00306"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.160" size="0.054"/>
              <body name="link6" pos="0.0 0.0 0.19">
                <joint name="j6" axis="0 1 0"/>
                <inertial pos="0.0 0.0 0.0" mass="1.6" diaginertia="0.00336 0.00336 0.00288"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.096" size="0.054"/>
                <body name="link7" pos="0.0 0.0 0.078">
                  <joint name="j7" axis="0 0 1"/>
                  <inertial pos="0.0 0.0 -0.015" mass="0.3" diaginertia="0.0001425 0.0001425 0.00024"/>
                  <geom type="capsule" fromto="0 0 0 0 0 0.024" size="0.036"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="j1" gear="1"/>
    <motor joint="j2" gear="1"/>
    <motor joint="j3" gear="1"/>
    <motor joint="j4" gear="1"/>
    <motor joint="j5" gear="1"/>
    <motor joint="j6" gear="1"/>
    <motor joint="j7" gear="1"/>
  </actuator>
  <!-- The elastic joints (nbody/mjcf.py): one value per hinge joint, or one for all. -->
  <custom>
    <numeric name="reachset_stiffness" data="200"/>
    <!-- LWR 4+ data sheet: 110 110 128 128 204 184 184 deg/s -->
    <numeric name="reachset_velocity_limit" data="1.9198621771937625 1.9198621771937625 2.234021442552742 2.234021442552742 3.5604716740684323 3.2114058236695664 3.2114058236695664"/>
    <numeric name="reachset_joint_damping" data="0"/>
    <text name="reachset_ee_body" data="link7"/>
  </custom>
  <keyframe>
    <!-- nbody.lwr4.HOME: 0 30 0 -60 0 45 0 deg -->
    <key name="home" qpos="0.0 0.5235987755982988 0.0 -1.0471975511965976 0.0 0.7853981633974483 0.0"/>
  </keyframe>
</mujoco>
