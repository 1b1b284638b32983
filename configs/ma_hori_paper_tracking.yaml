# Ma & Hori with the paper's gains as printed (Kp = 18.032, Ki = 72.178, Kd = -0.003, k = 0.5,
# L/T = 100) in the loop setting in which they track: no anti-windup and a 0.1 ms computation
# delay. The loop still chatters between the torque limits (a rigid body alone needs
# Kp < 2J/T = 14 at T = 1 ms), but on average it follows the setpoint: in `hil sim` the 10 ms
# mean of the true motor speed reaches 49-50 rad/s by 1 s and stays between 47.4 and
# 51.7 rad/s over the second half of a 2 s run (just outside a 5 % band at its lowest), with
# the command at a limit in 98 % of the cycles.
# Why ma_hori_paper.yaml does not track: its back-calculation anti-windup (Kt = 1/T) resets
# the integral in every saturated cycle, and its assumed 0.2 ms delay (with it, even without
# anti-windup the loop runs away). Neither is the paper's: it gives no anti-windup and no
# delay. docs/reproduction.md has the grid over k, L/T and the delay.
schema_version: 1
name: ma_hori_paper_tracking
description: Ma & Hori PID^k, paper gains, no anti-windup, 0.1 ms delay - chatters but tracks
duration_s: 2.0
bus:
  interface: virtual
  channel: hil
timing:
  period_s: 0.001
  cycle_mode: immediate
  plant_clock: lockstep
  computation_delay_s: 0.0001
controller:
  type: pidk
  kp: 18.032
  ki: 72.178
  kd: -0.003
  k: 0.5
  memory_length: 100
limits:
  command_mode: torque
  output_max: 3.84
  anti_windup:
    method: none
rig:
  model:
    type: three_inertia
  drive:
    limit: 3.84
setpoint:
  steps: [[0.0, 50.0]]
