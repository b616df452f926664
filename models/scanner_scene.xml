<!--
  Scanner only (no lever, no contact): the "fast" tier's first pass and the model used for
  identification and control design. UNITS: µm / ms / µg (force nN) - see common.xml.
  twin.model.stage sets RK4 at one step per controller tick for this scene (docs/physics.md#integrators: RK4 with
  one step per tick matches an exact zero-order-hold LTI model to 0.01 nm).
-->
<mujoco model="afm_scanner">
  <include file="common.xml"/>
  <include file="tube_scanner.xml"/>
  <worldbody>
    <light pos="0 0 40" dir="0 0 -1"/>
  </worldbody>
</mujoco>
