"""Layer 1, the model: robot geometry, kinematics and tensions, leg dynamics, spine, actuators,
patients, systems of class (15), the device's bounds."""
