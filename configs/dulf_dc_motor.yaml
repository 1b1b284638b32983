# Dulf, Susca & Kovacs: FO-PI C(s) = Kp + Ki/s^alpha for the DC motor 194/(0.06025 s + 1),
# designed at w = 3 rad/s, alpha = 0.95, k = 0.95 (Kp = 0.0016004, Ki = 0.044671), in the
# split form: Kp + Ki crone1(s^0.05)/s, a second-order first-generation CRONE approximant of
# s^0.05 over [0.3, 30] rad/s followed by a true integrator. This is NOT the paper's
# approximant (0.0034 s^2 + 0.0627 s + 0.1488)/(s^2 + 3.4955 s + 1.0098), which is
# `split: false` here: continuous loop phase margin 81.35 deg for the split form (near the
# exact FO-PI's 81.72 deg), against 95.51 deg for the paper's approximant.
# Measured with `hil sim` (lockstep, synchronous mode: one period of delay), no retuning:
# 100 rad/s step: no overshoot of the true speed, rise 0.21 s, 5 % settling 0.28 s, 2 %
# 0.40 s, never at the 1.0 input limit (final input 0.515); steady-state error 0.02 rad/s
# at 5 s and 0.000 at 20 s (the s^0.05 part creeps in; the integer integrator removes it).
# tests/test_sim.py checks it against scipy's continuous closed loop with this approximant.
schema_version: 1
name: dulf_dc_motor
description: Dulf FO-PI on the DC motor, setpoint 100 rad/s
duration_s: 5.0
bus:
  interface: virtual
  channel: hil
timing:
  period_s: 0.001
  cycle_mode: synchronous
  plant_clock: lockstep
controller:
  type: fopi
  kp: 0.0016004
  ki: 0.044671
  alpha: 0.95
  realisation: crone1
  split: true
  approx_order: 2
  band_rad_s: [0.3, 30.0]
limits:
  command_mode: voltage
  output_max: 1.0
rig:
  model:
    type: dc_motor
    gain: 194.0
    tau_s: 0.06025
    input_unit: normalised
  drive:
    limit: 1.0
setpoint:
  steps: [[0.0, 100.0]]
