"""Layer 4, the clinic: prescriptions and supervised sessions."""
