"""The real autopilot firmware in the loop: ArduCopter SITL flying the project's physics, lock-step.

* :mod:`~sim_vehicle.firmware.arducopter`: finding the binary, running it (``FirmwareLoop``,
  ``ArduCopterProcess``), its ports;
* :mod:`~sim_vehicle.firmware.bridge`: the physics behind its JSON interface (``FirmwareBridge``);
* :mod:`~sim_vehicle.firmware.jsonlink`: that interface's frames and lines;
* :mod:`~sim_vehicle.firmware.motors`: its motor PWMs as rotorpy rotor speeds, and the motor order;
* :mod:`~sim_vehicle.firmware.sidelink`: the camera's MAVLink link into it (SERIAL1).

docs/sim_vehicle.md, "The real firmware in the loop", says how it fits together and what it costs.
"""
