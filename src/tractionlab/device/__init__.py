"""Drive the robot: CiA 402 motor drives over CANopen, their simulation, and the real-time runtime.

``cia402`` is the drive profile's state machine as pure functions; ``config`` reads a drive's
parameters (TOML); ``simdrive`` simulates the drives and the sensor node on a CAN bus
(python-can, lock-step with SYNC); ``master`` is the CANopen master (``canopen``'s
``BaseNode402``); ``clock`` the deadline clock, the real-time set-up and the cycle timing;
``runtime`` runs a prescribed session on the drives with the simulator's blocks
(``docs/device.md``). This layer needs the optional dependencies ``canopen`` and ``python-can``
(``pip install tractionlab[device]``); nothing else in tractionlab imports it.
"""
