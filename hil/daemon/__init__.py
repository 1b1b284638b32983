"""The control daemon: the loop (time and I/O), the supervisor (the cycle's decisions, sans
I/O), the rig layer, and what they are built from. See docs/design.md, "One control cycle"."""
