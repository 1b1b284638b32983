# Ma & Hori rig (Table 1) with the CDM gains of eq. (14) as corrected in PAPERS.md
# (Kp = 0.9754, Ki = 72.178, Kd = -0.00278), k = 0.5, L/T = 100. The embedded default
# of `hil sim`.
schema_version: 1
name: ma_hori_stable
description: Ma & Hori PID^k with the CDM gains, Table 1 rig, k = 0.5, L/T = 100
duration_s: 1.0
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
  kp: 0.9754
  ki: 72.178
  kd: -0.00278
  k: 0.5
  memory_length: 100
limits:
  command_mode: torque
  output_max: 3.84
rig:
  model:
    type: three_inertia
  drive:
    limit: 3.84
setpoint:
  steps: [[0.0, 50.0]]
