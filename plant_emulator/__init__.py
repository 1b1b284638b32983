"""Rig models and the emulator process that plays the rig on the bus. Uses drivers, never hil."""
