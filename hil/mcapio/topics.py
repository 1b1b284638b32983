"""The MCAP topic names: the one place every writer and reader takes them from."""

from __future__ import annotations

CYCLE = "/hil/cycle"  #: one record per control cycle
CAN_RX = "/can/rx"  #: every frame the daemon received
CAN_TX = "/can/tx"  #: every frame the daemon sent
CONFIG = "/hil/config"  #: the resolved config (revision 0 at start)
EVENTS = "/hil/events"  #: state changes, warnings, errors (foxglove.Log)
STATS = "/hil/stats"  #: 1 Hz timing and counter statistics
PLANT_STATE = "/plant/state"  #: the emulator's true plant state, one record per SYNC

TOPICS = (CYCLE, CAN_RX, CAN_TX, CONFIG, EVENTS, STATS, PLANT_STATE)
#: the frame topics that ``logging.frames: false`` leaves out
FRAME_TOPICS = frozenset({CAN_RX, CAN_TX})
#: topics with one record per cycle, keyed by ``seq``
SEQ_TOPICS = (CYCLE, PLANT_STATE)
