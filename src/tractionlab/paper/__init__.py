"""Layer 6, the paper: scenario files, the three studies and the PID comparison, claims, report."""
