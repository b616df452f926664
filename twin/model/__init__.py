"""The stage model: MJCF build and stepping, sensors, the sample, state layout, the LTI twin, the paper's models."""
