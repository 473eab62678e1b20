"""Component ids and the default UDP port map of a formation.

Vehicle index ``i`` (0-based) is system id ``i + 1``. Defaults follow PX4
SITL, where instance ``i`` serves its offboard API on UDP ``14540 + i``:

* companion link: the plant binds ``127.0.0.1:14540 + i`` and answers the
  address its companion sends from;
* camera stream: the plant sends that UAV's camera packets to
  ``127.0.0.1:15540 + i``, where its companion listens;
* TCP (vehicles that serve it, by default the ``ardupilot`` ones): the plant listens
  on ``127.0.0.1:5760 + 10 * i``, as ArduPilot SITL's SERIAL0 does for instance ``i``;
* ground station: ``udpout:127.0.0.1:14550`` (QGroundControl and MAVProxy
  listen there) carries every vehicle, each with its own system id.

With more than ten vehicles the default link ports reach 14550: move
``network.link_base_port`` (validation refuses an overlap with the
ground-station port).
"""

from __future__ import annotations

from mavlink_dialect.generated import formation as mavlink

AUTOPILOT_COMPONENT_ID = int(mavlink.MAV_COMP_ID_AUTOPILOT1)
CAMERA_COMPONENT_ID = int(mavlink.MAV_COMP_ID_CAMERA)
COMPANION_COMPONENT_ID = int(mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)

DEFAULT_HOST = "127.0.0.1"
LINK_BASE_PORT = 14540
CAMERA_BASE_PORT = 15540
GCS_PORT = 14550
TCP_BASE_PORT = 5760
TCP_PORT_STEP = 10
