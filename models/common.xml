<!--
  afm-twin shared settings, included first by every scene.

  UNITS inside MuJoCo (all afm-twin models):
    length  µm        (1 nm = 0.001)
    time    ms        (timestep 0.001 = 1 µs; frequency in kHz, angular frequency rad/ms)
    mass    µg        (1 g = 1e6)
    force   nN        (= µg·µm/ms²); stiffness nN/µm (1 N/m = 1000 nN/µm)
  These units keep AFM geometry far above MuJoCo's 1e-6 snapping, ccd and mjMINVAL limits
  (docs/physics.md#units-inside-mujoco). twin/core/units.py is the only place that converts to SI.

  Values marked "set by twin.model.stage" are placeholders: the physical values and their
  provenance live in twin/core/parameters.py, and twin/model/stage.py writes them into the model
  through MjSpec before compiling. Stage.export_xml() writes the configured model.
-->
<mujoco>
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <!-- gravity off: the lateral scanner and the preloaded lever are balanced by springs;
       tolerance 1e-15: a 1 g scanner beside a 30 ng lever must not stop the solver early. -->
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 0" tolerance="1e-15"/>
  <size memory="8M"/>
  <visual>
    <global fovy="30"/>
  </visual>
  <default>
    <!-- geometry for looking at, never colliding -->
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <!-- grating surfaces: frictionless normal contact (condim 1), 2 µs time constant
         (solref set by twin.model.stage from physics.contact_timeconst_us) -->
    <default class="sample_surface">
      <geom type="box" contype="1" conaffinity="2" condim="1" solref="0.002 1" group="2" rgba="0.55 0.6 0.75 1"/>
    </default>
    <default class="tip">
      <geom type="sphere" contype="2" conaffinity="1" condim="1" solref="0.002 1" group="2" rgba="0.9 0.3 0.2 1"/>
    </default>
    <!-- explicit tip-surface contact pairs (the reduced contact model of twin.sim.lever.passes): the
         same frictionless normal contact as the two geom classes above, declared for the pair
         itself, so MuJoCo needs no mixing rule (solref set by twin.model.stage as above) -->
    <default class="tip_surface">
      <pair condim="1" solref="0.002 1"/>
    </default>
  </default>
</mujoco>
