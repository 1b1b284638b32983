# The Ma & Hori rig of ma_hori_stable.yaml behind a CANopen CiA 402 drive (rig.profile cia402):
# the same controller, limits and setpoint; the drive in cyclic synchronous torque, node 1, the
# standard CiA 402 object list shipped in the package (docs/cia402.md). `hil emulate` plays the
# drive (its rated torque 0x6076 is half rig.drive.limit, max torque 0x6072 2000 per mille).
schema_version: 1
name: ma_hori_cia402
description: Ma & Hori PID^k of ma_hori_stable on a CiA 402 drive (CANopen, cyclic synchronous torque)
duration_s: 2.5
bus:
  interface: virtual
  channel: hil
timing:
  period_s: 0.001
  cycle_mode: immediate
  plant_clock: lockstep
  computation_delay_s: 0.0002
controller:
  type: pidk
  kp: 0.5
  ki: 72.178
  kd: -0.00278
  k: 0.5
  memory_length: 100
limits:
  command_mode: torque
  output_max: 3.84
rig:
  profile: cia402
  model:
    type: three_inertia
  drive:
    limit: 3.84
setpoint:
  steps: [[0.0, 50.0], [1.0, 100.0], [1.75, 50.0]]
cia402:
  node_id: 1
  eds: null                     # the standard object list (plant_emulator/cia402.eds)
  rated_torque_nm: null         # read from the drive's 0x6076
  polarity: normal
  quick_stop_option_code: 2     # quick stop, then switch on disabled
  heartbeat_ms: 100             # the drive's 0x1017; operation.rig_heartbeat_timeout_s 0.5 s consumes it
