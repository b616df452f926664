<!--
  Full stage: tube scanner + TGQ1 grating + cantilever in contact (the "full" tier).
  UNITS: µm / ms / µg (force nN) - see common.xml. Timestep 1 µs for stiff contact.
-->
<mujoco model="afm_stage">
  <include file="common.xml"/>
  <include file="tube_scanner.xml"/>
  <include file="cantilever.xml"/>
  <worldbody>
    <light pos="0 0 40" dir="0 0 -1"/>
  </worldbody>
</mujoco>
