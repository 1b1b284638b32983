"""The daemon's boot counter: one more at each start, sent in DAEMON_HEARTBEAT.

A rig that sees it change knows the daemon restarted (systemd's Restart=, a crash, a reboot)
and that whatever it had latched about the old one is stale. Persisted per instance in the
state directory (systemd's ``StateDirectory=``), modulo 256 (the heartbeat's byte).

The file is replaced atomically (a temporary file in the same folder, fsync, rename, fsync of
the folder), so a power cut or a SIGKILL leaves the old value or the new one, never a torn
file. A file that cannot be read or written costs a warning, never the start.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path

from hil.schema import ConfigError

#: DAEMON_HEARTBEAT's boot counter is one byte
BOOT_MODULUS = 256
#: an instance names files: the config's `name` rule (hil.config.NAME_PATTERN)
INSTANCE_RULE = "must be 1-64 of A-Z a-z 0-9 . _ -, starting with one of A-Z a-z 0-9"
#: a counter file larger than this is not ours (a counter is at most 4 bytes)
_MAX_FILE_BYTES = 64


def check_instance(instance: str) -> str:
    """The instance name, or a ConfigError naming it: it becomes part of file names."""
    from hil.config import NAME_PATTERN

    if not isinstance(instance, str) or not re.fullmatch(NAME_PATTERN, instance):
        raise ConfigError("--instance", instance, INSTANCE_RULE)
    return instance


def default_state_dir(environ: Mapping[str, str] | None = None) -> Path:
    """``$STATE_DIRECTORY`` (systemd, the first if several), else ``$XDG_STATE_HOME/hil``,
    else ``~/.local/state/hil``; relative values are ignored, as the XDG spec says."""
    env = os.environ if environ is None else environ
    state = env.get("STATE_DIRECTORY", "").split(":")[0]
    if os.path.isabs(state):
        return Path(state)
    xdg = env.get("XDG_STATE_HOME", "")
    if os.path.isabs(xdg):
        return Path(xdg) / "hil"
    return Path.home() / ".local" / "state" / "hil"


def boot_file(instance: str, state_dir: Path | None = None) -> Path:
    """Where ``instance``'s counter lives: ``<state dir>/<instance>.boot``."""
    return (state_dir or default_state_dir()) / f"{check_instance(instance)}.boot"


def next_boot_counter(instance: str, state_dir: Path | None = None) -> tuple[int, str | None]:
    """This start's counter (the stored one plus 1, mod 256; 0 on the first start) and a
    warning when the old file was unreadable or corrupt (then 0) or the new one could not be
    stored (the counter is still used for this run)."""
    path = boot_file(instance, state_dir)
    warnings: list[str] = []
    previous, warning = read_boot_counter(path)
    if warning:
        warnings.append(warning)
    counter = 0 if previous is None else (previous + 1) % BOOT_MODULUS
    try:
        write_atomically(path, f"{counter}\n".encode())
    except OSError as exc:
        warnings.append(f"cannot store the boot counter in {path}: {exc}")
    return counter, "; ".join(warnings) or None


def read_boot_counter(path: Path) -> tuple[int | None, str | None]:
    """The stored counter (None when there is none) and a warning when it is unusable."""
    try:
        with open(path, "rb") as f:
            data = f.read(_MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"boot counter {path} unreadable ({exc}); starting again at 0"
    text = data.decode("ascii", "replace").strip()
    if len(data) > _MAX_FILE_BYTES or not text.isdecimal() or int(text) >= BOOT_MODULUS:
        shown = text[:20] + ("..." if len(text) > 20 else "")
        return None, (
            f"boot counter {path} is corrupt ({shown!r}; expected an integer 0..255); "
            "starting again at 0"
        )
    return int(text), None


def write_atomically(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data``: a temporary file in its folder, fsync, rename, fsync of
    the folder. On error the old file is untouched and the temporary file removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable (best effort: some file systems refuse it)."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
