"""Rig models and the emulator process that plays the rig on the bus.

Uses drivers, and from hil only the config, schema and MCAP sink (hil.config, hil.schema,
hil.mcapio): never hil.daemon, hil.cli or hil.commands (`hil emulate` depends on this package).
"""
