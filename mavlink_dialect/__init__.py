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
only through this package. As the one package both may import, it also holds the
few other pieces they share: ``config_base`` (validated configuration types),
``geodesy``, ``stream`` (MAVLink over a byte stream), ``control_pipe`` (the line
protocol ``formation run`` speaks with its processes) and ``process_stats`` (a
process's age and peak memory for the stats files).
"""
