"""Layer 2, control: learning controllers and baselines, convergence analysis, traction profiles,
the force controller, the wrench workspace, the safety supervisor."""
