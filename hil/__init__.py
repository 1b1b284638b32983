"""HIL controller daemon over CAN: fractional-order control at 1 kHz against a rig or its emulator."""

__version__ = "0.1.0"
