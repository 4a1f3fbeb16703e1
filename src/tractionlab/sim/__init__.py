"""Layer 3, simulation: the trial simulator, the compiled core, the traction-force loop."""
