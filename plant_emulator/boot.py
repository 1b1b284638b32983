"""The rig's boot counter: persisted across emulator runs, sent in every HEARTBEAT.

A daemon that sees it change knows the rig restarted (its latched state is gone).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def default_boot_file(node_id: int) -> Path:
    """``$XDG_STATE_HOME/hil/emulator-nodeN.boot`` (``~/.local/state`` without XDG_STATE_HOME)."""
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return state / "hil" / f"emulator-node{node_id}.boot"


def next_boot_counter(path: Path, modulus: int = 256) -> int:
    """Read, increment (mod ``modulus``: HEARTBEAT.boot_counter's range) and store the boot
    counter; 0 on the first boot. A file that cannot be written is a warning, not an error.
    """
    try:
        previous = int(path.read_text().strip())
        counter = (previous + 1) % modulus
    except (OSError, ValueError):
        counter = 0
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(f"{counter}\n")
        os.replace(tmp, path)
    except OSError as exc:
        print(
            f"hil emulate: warning: cannot store the boot counter in {path}: {exc}", file=sys.stderr
        )
    return counter
