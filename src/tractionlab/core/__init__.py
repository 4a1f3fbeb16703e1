"""Layer 0: units, validation errors, atomic files; imports nothing of tractionlab."""
