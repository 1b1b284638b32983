# Ma & Hori rig (Table 1, undamped, 0.5 deg backlash) with the CDM structure of eq. (14)
# (set-point-I PID^k, Ki = 72.178, Kd = -0.00278 as corrected in docs/papers.md, "Eq. (14): the CDM gains"), k = 0.5,
# L/T = 100, and Kp retuned from 0.9754 to 0.5. The embedded default of `hil sim`.
#
# Why Kp = 0.5, measured with `hil sim` (lockstep, T = 1 ms, 8000 counts/rev, d = 0.2 ms):
#   Kp = 0.9754 (CDM): a limit cycle, not a stable loop: in the second half of a 2 s run
#     the command swings across the whole +-3.84 Nm (std 2.1 Nm, 8 % of cycles at the
#     limit), the true motor speed spans 17.6 rad/s peak to peak around 50 rad/s and
#     never settles into a 5 % band. In the backlash gap the motor alone
#     (Jm = 0.0007 kg m^2) sees Kp*T/Jm = 1.4 per sample plus the delay and the
#     0.785 rad/s encoder quantisation.
#   Kp = 0.7: settles (5 % in 0.25 s) but a 2 rad/s limit cycle remains.
#   Kp = 0.5: 50 rad/s step: overshoot 9.6 %, rise 0.077 s, 5 % settling 0.14 s (true
#     speed); steady state within +-0.8 rad/s of the setpoint (1.1-1.5 rad/s peak to peak,
#     about two encoder counts per ms), no cycle at the limit after the rise, command std
#     0.17 Nm (the encoder quantisation times Kp). 100 and back to 50 rad/s alike.
#     The 2 % settling time (0.19-0.30 s over the three steps) is FRAGILE: the 2 % band
#     (+-1 rad/s for a 50 rad/s step) is about the size of that ripple, so one ripple peak
#     more or less moves it by tens of ms; read the 5 % figure, which the ripple cannot reach.
# No damping is added to the rig: the model stays Table 1.
schema_version: 1
name: ma_hori_stable
description: Ma & Hori PID^k (CDM Ki, Kd; Kp retuned to 0.5), Table 1 rig, k = 0.5, L/T = 100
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
  model:
    type: three_inertia
  drive:
    limit: 3.84
setpoint:
  steps: [[0.0, 50.0], [1.0, 100.0], [1.75, 50.0]]
