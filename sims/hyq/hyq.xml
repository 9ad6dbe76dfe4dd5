<!-- HyQ (IIT Dynamic Legged Systems lab) for MuJoCo / MJX.
     Written for this project from the numbers of hyq_no_sensors.urdf (example-robot-data 6.0.0,
     upstream iit-DLSLab/hyq-description, Apache-2.0); see README.md next to this file.
     Frames are the URDF's: every body sits in its joint's URDF origin (euler = URDF rpy, which is
     MuJoCo's extrinsic "XYZ" sequence), every joint turns about its local z axis, and the inertials
     are the URDF's link inertials (fullinertia = ixx iyy izz ixy ixz iyz).
     Collision: foot spheres (condim 3). Feet have contype 1 / conaffinity 0 and terrain
     geoms contype 0 / conaffinity 1, so the robot never collides with itself. The trunk capsule
     and one capsule per shin (class "bumper") do not collide in this file;
     jaxsmpc.physics.sim.load makes the shins collide like the feet (SimConfig.shin_collisions),
     and jaxsmpc.physics.sim.non_foot_clearance measures the trunk's and shins' distance to the
     terrain. All other geoms are visual only. -->
<mujoco model="hyq">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>

  <!-- Defaults of jaxsmpc.sim.SimConfig; load() writes the config's values over these. -->
  <option timestep="0.002" iterations="4" ls_iterations="8" solver="Newton" cone="pyramidal"/>

  <default>
    <geom solref="0.01 1" solimp="0.9 0.99 0.01 0.5 2"/>
    <joint axis="0 0 1" damping="0.1" limited="true"/>
    <motor ctrlrange="-150 150" ctrllimited="true"/>
    <default class="haa">
      <joint range="-1.2217304764 0.436332312999"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0" rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.02175" contype="1" conaffinity="0" condim="3" group="3"
            friction="1.0 0.005 0.0001" density="0" rgba="0.05 0.05 0.05 1"/>
    </default>
    <default class="bumper">
      <geom contype="0" conaffinity="0" condim="1" group="3" density="0" rgba="0.8 0.3 0.2 0.4"/>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.5775">
      <freejoint name="root"/>
      <inertial pos="0.056 0.0215 0.00358" mass="60.96"
                fullinertia="1.5725937 8.5015928 9.1954911 0.028375 -0.203139 -0.004462"/>
      <geom class="visual" type="box" size="0.45 0.16 0.09" rgba="0.6 0.6 0.65 1"/>
      <geom name="trunk" class="bumper" type="capsule" fromto="-0.36 0 0 0.36 0 0" size="0.09"/>
      <site name="trunk" size="0.01"/>
      <body name="trunk_imu" pos="0.290 0.000 0.0999214" euler="0 -3.14159265359 0">
        <inertial pos="-0.00020 0.00010 0.00110" mass="0.018" diaginertia="1e-7 1e-7 1e-7"/>
        <site name="imu" size="0.01"/>
      </body>
      <!-- LF leg -->
      <body name="lf_hipassembly" pos="0.3735 0.207 0" euler="0 1.57079632679 3.14159265359">
        <joint name="lf_haa_joint" class="haa"/>
        <inertial pos="0.04263 0.0 0.16931" mass="2.93" fullinertia="0.05071 0.05486 0.00571 -4e-05 -0.00159 -5e-05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0.08 0 0" size="0.045"/>
        <body name="lf_upperleg" pos="0.08 0 0" euler="1.57079632679 0 0">
          <joint name="lf_hfe_joint" range="-0.872664625997 1.2217304764"/>
          <inertial pos="0.15074 -0.02625 0.0" mass="2.638" fullinertia="0.00368 0.02719 0.02811 -0.00302 0.0001 2e-05"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0.35 0 0" size="0.035"/>
          <body name="lf_lowerleg" pos="0.35 0 0">
            <joint name="lf_kfe_joint" range="-2.44346095279 -0.349065850399"/>
            <inertial pos="0.1254 4e-05 -0.0001" mass="0.881" fullinertia="0.00047 0.01256 0.01233 6e-05 -1e-05 0.0"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.346 0 0" size="0.02"/>
            <geom name="lf_shin" class="bumper" type="capsule" fromto="0 0 0 0.296 0 0" size="0.02"/>
            <geom name="lf_foot" class="foot" pos="0.346 0 0"/>
            <site name="lf_foot" pos="0.346 0 0" euler="1.57079632679 0 -1.57079632679" size="0.01"/>
          </body>
        </body>
      </body>
      <!-- RF leg -->
      <body name="rf_hipassembly" pos="0.3735 -0.207 0" euler="0 1.57079632679 0">
        <joint name="rf_haa_joint" class="haa"/>
        <inertial pos="0.04263 0.0 -0.16931" mass="2.93" fullinertia="0.05071 0.05486 0.00571 4e-05 0.00159 -5e-05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0.08 0 0" size="0.045"/>
        <body name="rf_upperleg" pos="0.08 0 0" euler="-1.57079632679 0 0">
          <joint name="rf_hfe_joint" range="-0.872664625997 1.2217304764"/>
          <inertial pos="0.15074 -0.02625 0.0" mass="2.638" fullinertia="0.00368 0.02719 0.02811 -0.00302 0.0001 2e-05"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0.35 0 0" size="0.035"/>
          <body name="rf_lowerleg" pos="0.35 0 0">
            <joint name="rf_kfe_joint" range="-2.44346095279 -0.349065850399"/>
            <inertial pos="0.1254 4e-05 -0.0001" mass="0.881" fullinertia="0.00047 0.01256 0.01233 6e-05 -1e-05 0.0"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.346 0 0" size="0.02"/>
            <geom name="rf_shin" class="bumper" type="capsule" fromto="0 0 0 0.296 0 0" size="0.02"/>
            <geom name="rf_foot" class="foot" pos="0.346 0 0"/>
            <site name="rf_foot" pos="0.346 0 0" euler="1.57079632679 0 -1.57079632679" size="0.01"/>
          </body>
        </body>
      </body>
      <!-- LH leg -->
      <body name="lh_hipassembly" pos="-0.3735 0.207 0" euler="0 1.57079632679 3.14159265359">
        <joint name="lh_haa_joint" class="haa"/>
        <inertial pos="0.04263 0.0 -0.16931" mass="2.93" fullinertia="0.05071 0.05486 0.00571 4e-05 0.00159 -5e-05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0.08 0 0" size="0.045"/>
        <body name="lh_upperleg" pos="0.08 0 0" euler="1.57079632679 0 0">
          <joint name="lh_hfe_joint" range="-1.2217304764 0.872664625997"/>
          <inertial pos="0.15074 0.02625 0.0" mass="2.638" fullinertia="0.00368 0.02719 0.02811 0.00302 -0.0001 2e-05"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0.35 0 0" size="0.035"/>
          <body name="lh_lowerleg" pos="0.35 0 0">
            <joint name="lh_kfe_joint" range="0.349065850399 2.44346095279"/>
            <inertial pos="0.1254 -4e-05 0.0001" mass="0.881" fullinertia="0.00047 0.01256 0.01233 -6e-05 1e-05 0.0"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.346 0 0" size="0.02"/>
            <geom name="lh_shin" class="bumper" type="capsule" fromto="0 0 0 0.296 0 0" size="0.02"/>
            <geom name="lh_foot" class="foot" pos="0.346 0 0"/>
            <site name="lh_foot" pos="0.346 0 0" euler="1.57079632679 0 -1.57079632679" size="0.01"/>
          </body>
        </body>
      </body>
      <!-- RH leg -->
      <body name="rh_hipassembly" pos="-0.3735 -0.207 0" euler="0 1.57079632679 0">
        <joint name="rh_haa_joint" class="haa"/>
        <inertial pos="0.04263 0.0 0.16931" mass="2.93" fullinertia="0.05071 0.05486 0.00571 -4e-05 -0.00159 -5e-05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0.08 0 0" size="0.045"/>
        <body name="rh_upperleg" pos="0.08 0 0" euler="-1.57079632679 0 0">
          <joint name="rh_hfe_joint" range="-1.2217304764 0.872664625997"/>
          <inertial pos="0.15074 0.02625 0.0" mass="2.638" fullinertia="0.00368 0.02719 0.02811 0.00302 -0.0001 2e-05"/>
          <geom class="visual" type="capsule" fromto="0 0 0 0.35 0 0" size="0.035"/>
          <body name="rh_lowerleg" pos="0.35 0 0">
            <joint name="rh_kfe_joint" range="0.349065850399 2.44346095279"/>
            <inertial pos="0.1254 -4e-05 0.0001" mass="0.881" fullinertia="0.00047 0.01256 0.01233 -6e-05 1e-05 0.0"/>
            <geom class="visual" type="capsule" fromto="0 0 0 0.346 0 0" size="0.02"/>
            <geom name="rh_shin" class="bumper" type="capsule" fromto="0 0 0 0.296 0 0" size="0.02"/>
            <geom name="rh_foot" class="foot" pos="0.346 0 0"/>
            <site name="rh_foot" pos="0.346 0 0" euler="1.57079632679 0 -1.57079632679" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="lf_haa" joint="lf_haa_joint"/>
    <motor name="lf_hfe" joint="lf_hfe_joint"/>
    <motor name="lf_kfe" joint="lf_kfe_joint"/>
    <motor name="rf_haa" joint="rf_haa_joint"/>
    <motor name="rf_hfe" joint="rf_hfe_joint"/>
    <motor name="rf_kfe" joint="rf_kfe_joint"/>
    <motor name="lh_haa" joint="lh_haa_joint"/>
    <motor name="lh_hfe" joint="lh_hfe_joint"/>
    <motor name="lh_kfe" joint="lh_kfe_joint"/>
    <motor name="rh_haa" joint="rh_haa_joint"/>
    <motor name="rh_hfe" joint="rh_hfe_joint"/>
    <motor name="rh_kfe" joint="rh_kfe_joint"/>
  </actuator>
</mujoco>
