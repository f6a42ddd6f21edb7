"""The real autopilot firmware in the loop, lock-step: ArduCopter SITL or PX4 SITL flying the
project's physics.

* :mod:`~sim_vehicle.firmware.arducopter`: finding ArduCopter's binary, running it
  (``ArduCopterProcess``), its ports; ``BridgeLoop``, a firmware and its bridge as one unit
  (``FirmwareLoop`` ArduCopter's);
* :mod:`~sim_vehicle.firmware.bridge`: what every bridge shares (``PhysicsBridge``: truth,
  collisions, camera, summary) and ArduCopter's JSON interface (``FirmwareBridge``);
* :mod:`~sim_vehicle.firmware.jsonlink`: that interface's frames and lines;
* :mod:`~sim_vehicle.firmware.motors`: ArduCopter's motor PWMs as rotorpy rotor speeds, and its
  motor order;
* :mod:`~sim_vehicle.firmware.px4`: finding a PX4 SITL folder, running it (``Px4Process``, system 1
  at any instance), its ports, ``Px4Loop``;
* :mod:`~sim_vehicle.firmware.hil`: the physics behind PX4's simulator_mavlink (``HilBridge``:
  HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION in, HIL_ACTUATOR_CONTROLS out), PX4's rotor geometry;
* :mod:`~sim_vehicle.firmware.sidelink`: the camera's MAVLink link into the firmware (ArduCopter's
  SERIAL1 over TCP, PX4's onboard-payload link over UDP).

docs/sim_vehicle.md, "The real firmware in the loop" and "PX4 in the loop", says how it fits
together and what it costs.
"""
