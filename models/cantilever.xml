<!--
  Contact-mode AFM cantilever with a spherical tip, held by the (fixed) AFM head.

  UNITS: µm / ms / µg (force nN) - see common.xml. 0.2 N/m = 200 nN/µm, 13 kHz = 13 /ms.

  The lever is lumped as its first flexural mode: one vertical slide joint ("deflection",
  positive = bent upward by the sample) with a spring and light damping, carrying the
  effective mass m = k / (2 pi f0)^2 (~30 ng). The tip is a sphere whose lowest point (the
  apex) sits at the lever body's origin, so apex height = head height + deflection.
  A sphere of radius >= the 20 nm step climbs a vertical wall. In contact the lever is held
  by the stiff contact; after lift-off it rings freely at f0 - the ringing the paper saw.
  Stiffness, damping, mass, tip radius and head height are set by twin.model.stage from
  twin/core/parameters.py (lever.*). With lever.second_mode, twin.model.stage adds the lever's
  second flexural mode in code: a body "lever_tip" on a second slide joint "deflection2" under
  "lever" carries the tip (twin/model/lever_modes.py).

  "lever_force" is a calibration input (nN), zero during scans; tests use it to measure the
  static stiffness. "tip_adhesion" pulls the tip into whatever it touches with the DMT pull-off
  force (zero by default).
-->
<mujoco>
  <worldbody>
    <body name="head" pos="0 0 0">
      <geom name="chip" class="visual" type="box" size="40 15 1" pos="-140 0 3" rgba="0.3 0.3 0.35 0.6"/>
      <body name="lever">
        <inertial pos="0 0 0" mass="0.03" diaginertia="1e-6 1e-6 1e-6"/>
        <joint name="deflection" type="slide" axis="0 0 1" stiffness="0" damping="0"/>
        <geom name="beam" class="visual" type="box" size="50 10 0.5" pos="-50 0 2" rgba="0.75 0.75 0.8 0.6"/>
        <geom name="tip" class="tip" size="0.03" pos="0 0 0.03"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="lever_force" joint="deflection" gear="1"/>
    <!-- DMT adhesion: a constant pull of 4 pi R gamma (nN) into the tip's contacts while it touches,
         as a constant bias (no control); set by twin.model.stage from contact.surface_energy_j_per_m2 -->
    <adhesion name="tip_adhesion" body="lever" ctrlrange="0 1" gain="0"/>
  </actuator>

  <sensor>
    <!-- deflection of the lever (µm); the optical-lever signal chain is in twin/model/sensors.py -->
    <jointpos name="deflection" joint="deflection"/>
  </sensor>
</mujoco>
