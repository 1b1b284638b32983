# Dulf, Susca & Kovacs: the integer Kessler (optimum-magnitude) controller the paper compares
# the FO-PI with, C(s) = 1/(Ti s), Ti = 2 k T = 23.377 s, on the same DC motor
# 194/(0.06025 s + 1) and the same loop as configs/dulf_dc_motor.yaml (lockstep, synchronous
# mode: one period of delay). Continuous loop: phase margin 65.5 deg (the paper's 65 deg),
# 4.3 % overshoot (damping 1/sqrt 2); the paper measured about 11 % on its rig (Fig. 6).
# `make experiments` runs it against the FO-PI on every rig of the case study
# (docs/reproduction.md).
schema_version: 1
name: dulf_kessler_pi
description: Dulf's Kessler PI 1/(23.377 s) on the DC motor, setpoint 100 rad/s
duration_s: 5.0
bus:
  interface: virtual
  channel: hil
timing:
  period_s: 0.001
  cycle_mode: synchronous
  plant_clock: lockstep
controller:
  type: pi
  kp: 0.0
  ki: 0.04277708859135047  # 1/23.377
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
