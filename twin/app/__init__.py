"""Applications: the scenario-script conventions and parameter sweeps."""
