<?xml version="1.0"?>
<!--
  formation-sitl MAVLink dialect: the wire contract between the simulated
  vehicles (sitl_plant), their cameras and the companion computers
  (companion). MAVLink 2 only: the message ids are above 255.

  Ids 45500-45501 were chosen from a range that no dialect shipped with
  pymavlink uses (tests/test_dialect_xml.py proves it).

  Frames: NED is the local north-east-down frame of the scenario. The body
  frame of a UAV is its velocity frame (x along the velocity, y to the right
  wing, z completing a right-handed frame, "down" in level flight): the
  kinematic model has no angle of attack, sideslip or roll.
-->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="FORMATION_CAMERA_FLAGS" bitmask="true">
      <description>What a camera frame says about one neighbour.</description>
      <entry value="1" name="FORMATION_CAMERA_FLAGS_DETECTED">
        <description>The neighbour was detected; range and angles are valid.</description>
      </entry>
      <entry value="2" name="FORMATION_CAMERA_FLAGS_OUTSIDE_FOV">
        <description>The neighbour is outside the field of view; range and angles are not valid.</description>
      </entry>
      <entry value="4" name="FORMATION_CAMERA_FLAGS_OUTSIDE_RANGE">
        <description>The neighbour is outside the range limits; range and angles are not valid.</description>
      </entry>
      <entry value="8" name="FORMATION_CAMERA_FLAGS_DROPPED">
        <description>The detection was lost (dropout); range and angles are not valid.</description>
      </entry>
    </enum>
    <enum name="FORMATION_STATE">
      <description>What a companion's formation controller is doing.</description>
      <entry value="0" name="FORMATION_STATE_NO_REFERENCE">
        <description>The reference neighbour has never been seen: flying level at cruise speed.</description>
      </entry>
      <entry value="1" name="FORMATION_STATE_TRACKING">
        <description>Tracking the reference neighbour with fresh camera measurements.</description>
      </entry>
      <entry value="2" name="FORMATION_STATE_COASTING">
        <description>The reference is not seen at the moment: tracking the estimator's prediction.</description>
      </entry>
      <entry value="3" name="FORMATION_STATE_LOST">
        <description>The reference was not seen for longer than the coast time: flying level at cruise speed.</description>
      </entry>
      <entry value="4" name="FORMATION_STATE_LEADER">
        <description>Leader mode: tracking the scenario's desired trajectory; no reference neighbour.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="45500" name="CAMERA_RELATIVE_BEARING">
      <description>One detection of one neighbour by one UAV's camera, in the observer's body (velocity) frame. Azimuth is atan2(y_body, x_body), positive to the right; elevation is atan2(-z_body, hypot(x_body, y_body)), positive up.</description>
      <field type="uint64_t" name="time_usec" units="us">Image time: when the image was taken (time since boot of the observer; simulation time in the SITL).</field>
      <field type="uint32_t" name="frame_id">Camera frame counter of the observer; all detections of one image share it.</field>
      <field type="uint8_t" name="observer_sysid">System id of the UAV that carries the camera.</field>
      <field type="uint8_t" name="detected_sysid">System id of the detected neighbour.</field>
      <field type="float" name="range_m" units="m">Range from observer to neighbour.</field>
      <field type="float" name="azimuth_rad" units="rad">Azimuth of the neighbour in the observer's body frame, in (-pi, pi], positive to the right.</field>
      <field type="float" name="elevation_rad" units="rad">Elevation of the neighbour in the observer's body frame, in [-pi/2, pi/2], positive up.</field>
      <field type="float" name="range_std_m" units="m">1-sigma range noise.</field>
      <field type="float" name="angle_std_rad" units="rad">1-sigma noise of azimuth and of elevation.</field>
      <field type="uint8_t" name="flags" enum="FORMATION_CAMERA_FLAGS" display="bitmask">What this frame says about the neighbour; range and angles are valid only with DETECTED.</field>
    </message>
    <message id="45501" name="FORMATION_STATUS">
      <description>What a companion's estimator and formation controller did in one control step. Accelerations are in the paper's velocity frame: a_x along the velocity, a_y pitches (positive pitches down), a_z turns (positive turns right).</description>
      <field type="uint64_t" name="time_usec" units="us">Time of the control step (time since boot of the vehicle; simulation time in the SITL).</field>
      <field type="uint8_t" name="reference_sysid">System id of the reference neighbour in use (the designated one, or with automatic reference selection the one it follows now); 0 in leader mode.</field>
      <field type="uint8_t" name="state" enum="FORMATION_STATE">What the controller is doing.</field>
      <field type="float[3]" name="ref_pos_ned_m" units="m">Estimated reference position (north, east, down), offset not included.</field>
      <field type="float[3]" name="ref_vel_ned_m_s" units="m/s">Estimated reference velocity (north, east, down).</field>
      <field type="float" name="pos_cov_trace_m2" units="m^2">Trace of the position block of the estimate covariance.</field>
      <field type="float" name="vel_cov_trace_m2_s2">Trace of the velocity block of the estimate covariance, in m^2/s^2.</field>
      <field type="float" name="nis">Normalised innovation squared of the last measurement update (chi-square, 3 degrees of freedom); NaN before the first update.</field>
      <field type="float[3]" name="u_ned_m_s" units="m/s">Virtual input u of the outer loop (paper Eq. 33), NED.</field>
      <field type="float" name="v_d_m_s" units="m/s">Inner reference speed v_d.</field>
      <field type="float" name="chi_d_rad" units="rad">Inner reference course chi_d.</field>
      <field type="float" name="gamma_d_rad" units="rad">Inner reference flight-path angle gamma_d (positive climbing).</field>
      <field type="float" name="s_v_m_s" units="m/s">Sliding surface s_v = v - v_d.</field>
      <field type="float" name="s_chi_rad" units="rad">Sliding surface s_chi = chi - chi_d, wrapped.</field>
      <field type="float" name="s_gamma_rad" units="rad">Sliding surface s_gamma = gamma - gamma_d.</field>
      <field type="float[3]" name="accel_cmd_m_s2" units="m/s/s">Commanded accelerations (a_x, a_y, a_z) in the velocity frame, after saturation.</field>
      <field type="uint32_t" name="solve_time_us" units="us">Wall-clock time the estimator and controller took in this step.</field>
      <field type="uint32_t" name="measurements_rejected">Camera measurements rejected so far by innovation gating.</field>
    </message>
  </messages>
</mavlink>
