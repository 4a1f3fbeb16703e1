"""Layer 7, the applications: the ``tractionlab`` command and the model demo."""
