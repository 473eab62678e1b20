"""The wire contract of formation-sitl.

* ``formation.xml`` -- the MAVLink dialect (includes common.xml) with
  ``CAMERA_RELATIVE_BEARING`` and ``FORMATION_STATUS``;
* ``generated/`` -- the Python module mavgen makes of it (never edited);
* ``codec`` -- MAVLink 2 bytes <-> messages without I/O, errors counted;
* ``setpoint`` -- the paper's velocity-frame inputs <-> NED acceleration
  setpoints in ``SET_POSITION_TARGET_LOCAL_NED``;
* ``telemetry`` -- kinematic state <-> ``LOCAL_POSITION_NED`` and ``ATTITUDE``;
* ``modes`` -- PX4-style ``custom_mode`` encoding;
* ``ports`` -- component ids and the default UDP port map.

Both the simulator (``sitl_plant``) and the flight code (``companion``) speak
only through this package.
"""
