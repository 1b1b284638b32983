# Ma & Hori: PID^k speed control of the three-inertia torsional system with backlash,
# exactly as the paper prints it: Kp retuned to 18.032 for the 3.84 Nm torque limit.
# In SI units at T = 1 ms this gain is above what a rigid body alone tolerates
# (Kp < 2J/T = 14), so the loop chatters at the torque limits. Shipped as it is, on
# purpose; see ma_hori_stable.yaml for a configuration that holds.
# It also never tracks: a 50 rad/s step ends near 0 rad/s (10 ms mean between -4 and 1 rad/s
# at 0.5-1 s in `hil sim`), for two reasons that are this project's choices, not the paper's:
# the default back-calculation anti-windup (Kt = 1/T) resets the integral in every saturated
# cycle, i.e. in almost every cycle here, and the assumed 0.2 ms computation delay (with it the
# loop runs away even without anti-windup). ma_hori_paper_tracking.yaml drops the anti-windup
# and takes 0.1 ms: it still chatters, but tracks on average (docs/reproduction.md).
schema_version: 1
name: ma_hori_paper
description: Ma & Hori PID^k, paper gains (Kp = 18.032), Table 1 rig, k = 0.5, L/T = 100
duration_s: 1.0
bus:
  interface: socketcan
  channel: vcan0
  bitrate: 1000000
timing:
  period_s: 0.001
  cycle_mode: immediate
  plant_clock: lockstep
  computation_delay_s: 0.0002
controller:
  type: pidk
  kp: 18.032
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
encoder:
  pulses_per_rev: 8000
  quadrature: 1
setpoint:
  steps: [[0.0, 50.0]]
