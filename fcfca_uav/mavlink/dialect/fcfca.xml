<?xml version="1.0"?>
<!-- fcfca-uav formation dialect: ardupilotmega (which includes common) plus the
     formation network messages of the FCFCA companion. Message ids 53100-53105
     (unused by ardupilotmega and its includes). Regenerate the python module with
     `python -m fcfca_uav.mavlink.dialect.generate` after editing. -->
<mavlink>
  <include>ardupilotmega.xml</include>
  <version>2</version>
  <dialect>0</dialect>
  <enums>
    <enum name="FCFCA_PHASE">
      <description>Formation guidance phase (core.guidance.Phase).</description>
      <entry value="0" name="FCFCA_PHASE_FORMED"><description>Holding the slots.</description></entry>
      <entry value="1" name="FCFCA_PHASE_FORECAST"><description>New configuration received, forecasting.</description></entry>
      <entry value="2" name="FCFCA_PHASE_TRANSITION"><description>Flying toward the transition targets.</description></entry>
      <entry value="3" name="FCFCA_PHASE_RESTORATION"><description>Flying toward the final targets.</description></entry>
      <entry value="4" name="FCFCA_PHASE_IDLE"><description>Companion not guiding (not yet offboard / autopilot lost).</description></entry>
    </enum>
    <enum name="FCFCA_STATE_FLAGS" bitmask="true">
      <entry value="1" name="FCFCA_FLAG_AUTOPILOT_OK"><description>Autopilot link alive (telemetry within the timeout).</description></entry>
      <entry value="2" name="FCFCA_FLAG_STREAMING"><description>Setpoint stream running.</description></entry>
      <entry value="4" name="FCFCA_FLAG_OFFBOARD"><description>Autopilot in OFFBOARD (PX4) / GUIDED (ArduPilot).</description></entry>
      <entry value="8" name="FCFCA_FLAG_PLAN_OK"><description>Holds the verified plan of the current epoch.</description></entry>
      <entry value="16" name="FCFCA_FLAG_PEER_STALE"><description>At least one peer state is older than the timeout.</description></entry>
      <entry value="32" name="FCFCA_FLAG_BASELINE"><description>Running the baseline algorithm, not FCFCA.</description></entry>
      <entry value="64" name="FCFCA_FLAG_SIGNED"><description>Formation network signed (MAVLink 2 signing with the formation key; unsigned input dropped).</description></entry>
      <entry value="128" name="FCFCA_FLAG_SIGNING_REJECTED"><description>Formation-network packets were dropped by the signing check (unsigned, bad signature, replayed or stale) since start.</description></entry>
    </enum>
    <enum name="FCFCA_HEALTH_FLAGS" bitmask="true">
      <description>Companion health (FCFCA_STATUS.health): why it holds on its checked path instead of flying on.</description>
      <entry value="1" name="FCFCA_HEALTH_LATE"><description>The guidance loop runs late (a tick late against its period, or slow from reading its inputs to sending): holding.</description></entry>
      <entry value="2" name="FCFCA_HEALTH_INPUT_STALE"><description>An input (own position, a peer state) is older than the bound: holding.</description></entry>
    </enum>
    <enum name="FCFCA_COMMAND">
      <entry value="1" name="FCFCA_COMMAND_NEW_CONFIGURATION"><description>New target slots given for every vehicle in the message.</description></entry>
      <entry value="2" name="FCFCA_COMMAND_SWAP"><description>Exchange the slots of vehicles swap_a and swap_b.</description></entry>
      <entry value="3" name="FCFCA_COMMAND_REFORM_WITHOUT"><description>Re-form without the lost vehicle swap_a: the others keep the shape of their slots, clear of it (an obstacle).</description></entry>
    </enum>
    <enum name="FCFCA_PLAN_STATUS">
      <entry value="0" name="FCFCA_PLAN_TRANSITION"><description>Collision forecast; transition vectors to be flown.</description></entry>
      <entry value="1" name="FCFCA_PLAN_DIRECT"><description>No collision forecast; fly straight to the new slots.</description></entry>
      <entry value="2" name="FCFCA_PLAN_INFEASIBLE"><description>No safe plan; the formation keeps its slots.</description></entry>
      <entry value="3" name="FCFCA_PLAN_REFUSED"><description>Refused (stale peer would have to move, bad command); slots kept.</description></entry>
    </enum>
    <enum name="FCFCA_ACK_RESULT">
      <entry value="0" name="FCFCA_ACK_ACCEPTED"><description>Recomputed and identical; will be flown at t_start.</description></entry>
      <entry value="1" name="FCFCA_ACK_MISMATCH"><description>Recomputed plan differs from the announcement; not flown.</description></entry>
      <entry value="2" name="FCFCA_ACK_OLD_EPOCH"><description>Epoch not newer than the one held.</description></entry>
      <entry value="3" name="FCFCA_ACK_BAD"><description>Malformed (unknown vehicle ids, count mismatch).</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="53100" name="FCFCA_PEER_STATE">
      <description>Time-stamped state of one vehicle, sent by its companion to every peer and the ground station (10 Hz).</description>
      <field type="uint64_t" name="time_usec" units="us">Formation clock time of the sample (scaled clock, microseconds).</field>
      <field type="int32_t" name="lat" units="degE7">Latitude WGS-84.</field>
      <field type="int32_t" name="lon" units="degE7">Longitude WGS-84.</field>
      <field type="int32_t" name="alt" units="mm">Altitude AMSL.</field>
      <field type="float" name="vn" units="m/s">Velocity north.</field>
      <field type="float" name="ve" units="m/s">Velocity east.</field>
      <field type="float" name="vd" units="m/s">Velocity down.</field>
      <field type="uint32_t" name="epoch">Epoch of the configuration this vehicle flies.</field>
      <field type="uint8_t" name="vehicle_id">Formation vehicle id (FORMATION.toml id).</field>
      <field type="uint8_t" name="phase" enum="FCFCA_PHASE">Guidance phase.</field>
      <field type="uint8_t" name="flags" enum="FCFCA_STATE_FLAGS" display="bitmask">State flags.</field>
    </message>
    <message id="53101" name="FCFCA_FORMATION_COMMAND">
      <description>Ground station to companions: a new target configuration (or a swap) with a new epoch. Companions relay it once to their peers.</description>
      <field type="uint32_t" name="epoch">New epoch; must exceed the epoch held or it is ignored.</field>
      <field type="float[8]" name="target_n" units="m">New slot north of each listed vehicle, relative to the formation reference.</field>
      <field type="float[8]" name="target_e" units="m">New slot east.</field>
      <field type="uint8_t" name="command" enum="FCFCA_COMMAND">Command.</field>
      <field type="uint8_t" name="count">Number of vehicles listed (NEW_CONFIGURATION: all of the formation).</field>
      <field type="uint8_t[8]" name="vehicle_ids">Vehicle ids of the rows.</field>
      <field type="uint8_t" name="swap_a">SWAP: first vehicle id.</field>
      <field type="uint8_t" name="swap_b">SWAP: second vehicle id.</field>
      <extensions/>
      <field type="uint8_t" name="offset">Part of a larger formation: row index (formation file order) of the first row here.</field>
      <field type="uint8_t" name="total">Rows of the whole command (0: count, all in this message).</field>
    </message>
    <message id="53102" name="FCFCA_PLAN">
      <description>Coordinator to everyone: the plan of an epoch with the snapshot it was computed from. Receivers recompute it from the snapshot (deterministic) and fly it from t_start only if identical. Repeated until t_start.</description>
      <field type="uint64_t" name="t_snap_usec" units="us">Formation clock time of the snapshot.</field>
      <field type="uint64_t" name="t_start_usec" units="us">Formation clock time from which the plan is flown.</field>
      <field type="uint64_t" name="digest">First 8 bytes (big-endian) of SHA-256 over the plan bytes.</field>
      <field type="uint32_t" name="epoch">Epoch.</field>
      <field type="float[8]" name="pos_n" units="m">Snapshot: position north relative to the formation reference.</field>
      <field type="float[8]" name="pos_e" units="m">Snapshot: position east.</field>
      <field type="float[8]" name="target_n" units="m">Final slot north.</field>
      <field type="float[8]" name="target_e" units="m">Final slot east.</field>
      <field type="float[8]" name="delta_n" units="m">Transition vector north (0 when no transition).</field>
      <field type="float[8]" name="delta_e" units="m">Transition vector east.</field>
      <field type="uint8_t" name="coordinator">Vehicle id of the coordinator.</field>
      <field type="uint8_t" name="status" enum="FCFCA_PLAN_STATUS">Plan status.</field>
      <field type="uint8_t" name="count">Number of vehicles.</field>
      <field type="uint8_t[8]" name="vehicle_ids">Vehicle ids of the rows.</field>
      <extensions/>
      <field type="uint8_t" name="offset">Part of a larger formation: row index of the first row here.</field>
      <field type="uint8_t" name="total">Rows of the whole plan (0: count, all in this message).</field>
      <field type="uint8_t" name="legs">Legs (stages) of the plan: 0 direct, 1 one transition, more: FCFCA_PLAN_STAGE carries legs 2..legs.</field>
      <field type="uint8_t[8]" name="slot">Row of the commanded targets (formation order) that each row's vehicle takes: itself unless the assignment is free.</field>
    </message>
    <message id="53103" name="FCFCA_PLAN_ACK">
      <description>Companion to coordinator and ground station: result of verifying a plan.</description>
      <field type="uint64_t" name="digest">Digest of the recomputed plan.</field>
      <field type="uint32_t" name="epoch">Epoch.</field>
      <field type="uint8_t" name="vehicle_id">Acknowledging vehicle id.</field>
      <field type="uint8_t" name="result" enum="FCFCA_ACK_RESULT">Result.</field>
    </message>
    <message id="53104" name="FCFCA_STATUS">
      <description>FCFCA status of one companion (2 Hz, and at every phase change), for peers and the ground station.</description>
      <field type="uint64_t" name="time_usec" units="us">Formation clock time.</field>
      <field type="uint32_t" name="epoch">Epoch flown.</field>
      <field type="uint32_t" name="plan_epoch">Newest epoch with a verified plan (may start later).</field>
      <field type="float" name="min_distance_m" units="m">Smallest pairwise horizontal distance seen by this companion.</field>
      <field type="float" name="scale">Common guidance scale beta.</field>
      <field type="float" name="loop_dt_ms" units="ms">Last guidance loop latency (state in to setpoint out).</field>
      <field type="uint8_t" name="vehicle_id">Vehicle id.</field>
      <field type="uint8_t" name="phase" enum="FCFCA_PHASE">Guidance phase.</field>
      <field type="uint8_t" name="flags" enum="FCFCA_STATE_FLAGS" display="bitmask">State flags.</field>
      <field type="uint8_t" name="autopilot" enum="MAV_AUTOPILOT">Autopilot detected from its HEARTBEAT (0 = none yet).</field>
      <field type="uint8_t" name="stale_mask">Bit k set: the k-th vehicle of the formation (file order) is stale.</field>
      <field type="uint8_t" name="ack_mask">Bit k set: the k-th vehicle acknowledged plan_epoch (coordinator only; others their own bit).</field>
      <extensions/>
      <field type="uint8_t" name="health" enum="FCFCA_HEALTH_FLAGS" display="bitmask">Companion health flags.</field>
      <field type="uint8_t" name="stage">Leg of the plan flown in TRANSITION (0: the first); the formation switches legs together.</field>
      <field type="uint8_t[32]" name="stale_bits">Bit k (byte k / 8, bit k % 8) set: the k-th vehicle of the formation is stale (stale_mask holds the first 8).</field>
      <field type="uint8_t[32]" name="ack_bits">Bit k set: the k-th vehicle acknowledged plan_epoch (ack_mask holds the first 8).</field>
    </message>
    <message id="53105" name="FCFCA_PLAN_STAGE">
      <description>Coordinator to everyone, with FCFCA_PLAN: leg 2 or later of a plan in stages (the first is FCFCA_PLAN's delta), 24 rows a part. The digest of FCFCA_PLAN covers every leg.</description>
      <field type="uint64_t" name="digest">Digest of the plan (as in FCFCA_PLAN).</field>
      <field type="uint32_t" name="epoch">Epoch.</field>
      <field type="float[24]" name="delta_n" units="m">Stage target minus final slot, north.</field>
      <field type="float[24]" name="delta_e" units="m">Stage target minus final slot, east.</field>
      <field type="uint8_t" name="coordinator">Vehicle id of the coordinator.</field>
      <field type="uint8_t" name="leg">Leg number (2..legs of FCFCA_PLAN).</field>
      <field type="uint8_t" name="offset">Row index (formation order) of the first row here.</field>
      <field type="uint8_t" name="count">Rows in this message.</field>
      <field type="uint8_t" name="total">Rows of the whole plan.</field>
    </message>
  </messages>
</mavlink>
