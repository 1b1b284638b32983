# Dulf FO-PI (designed on the bare DC motor, as in the paper) on the modular servo with the
# inertia load, damping module and backlash attached (the paper's Fig. 9 set-up).
# The paper gives no values for the modules: the model's defaults are ASSUMED (see
# docs/plant.md for what each means and how to measure it on your rig).
schema_version: 1
name: dulf_modular_servo
description: Dulf FO-PI on the modular servo with inertia load, damping module and backlash, setpoint 100 rad/s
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
    type: modular_servo
    gain: 194.0
    tau_s: 0.06025
    input_unit: normalised
    damping_module: true
    inertia_load: true
    backlash: true
  drive:
    limit: 1.0
setpoint:
  steps: [[0.0, 100.0]]
