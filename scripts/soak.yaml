# The soak's config (scripts/soak.py, `make soak`): the embedded default (ma_hori_stable.yaml)
# paced by the wall clock, with timing limits a loaded 2-core machine holds.
#
# Why wider limits: on the shared 2-core build host (load 5-7) a 1 kHz `hil sim --wall-clock`
# with the default limits FAULTs within a minute (measured: a 135 ms scheduling stall at
# seq 948 tripped the emulator's 50 ms command watchdog, rig EMCY command_timeout). A soak
# looks for leaks, lost records and a mishandled seq wrap over an hour, not for the host's
# scheduling latency, so the limits here tolerate a 0.5 s stall: max_missed_cycles 500
# (0.5 s at 1 ms), the rig's command and SYNC watchdogs 0.5 s, one SYNC's catch-up 1 s,
# the rig's HEARTBEAT (every 0.1 s) missed for 1 s.
# Overruns and skipped deadlines are still counted and reported per 5-minute window.
#
# The loop runs at SCHED_FIFO priority 20 (`hil sim --wall-clock` applies timing.realtime as
# `hil run` does), as a rig PC's daemon would (docs/rig-pc.md): on a shared machine the soak
# then measures the code, not the other jobs' share of the cores. Without root or an rtprio
# limit it is a warning event and the loop runs at normal priority. The log writer keeps
# normal scheduling.
schema_version: 1
name: soak
description: soak of the wall-clock daemon (ma_hori_stable, stall-tolerant timing limits)
duration_s: 3600
bus:
  interface: virtual
  channel: hil
timing:
  period_s: 0.001
  cycle_mode: immediate
  plant_clock: lockstep
  computation_delay_s: 0.0002
  max_missed_cycles: 500
  realtime:
    sched_fifo_priority: 20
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
  watchdog_s: 0.5
  sync_timeout_s: 0.5
  max_sync_catch_up_s: 1.0
setpoint:
  steps: [[0.0, 50.0]]
operation:
  rig_heartbeat_timeout_s: 1.0
