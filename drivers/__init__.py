"""The rig's CAN side: DBC, frame codecs, bus opening, encoder maths. Depends on neither hil nor plant_emulator."""
