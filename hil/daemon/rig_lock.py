"""One daemon per rig: an flock on a file named after the rig (bus and node) in the runtime
directory.

Two daemons commanding one drive would fight over its input at 1 kHz. The lock is
``flock(LOCK_EX | LOCK_NB)`` on ``<runtime dir>/rig-<key>.lock``; the kernel releases it when
the holder's last descriptor closes, however the holder ends (SIGKILL and the OOM killer
included), so there is no stale lock to clean up. The holder's pid is written into the file
for the error message only; the flock alone decides.

The lock excludes the daemons that share a runtime directory: all the instances of the
systemd units (``RuntimeDirectory=hil``, one ``/run/hil``), or one user's own runs.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import stat
from collections.abc import Mapping
from pathlib import Path

from hil.schema import ConfigError

#: characters kept in a lock file's name; anything else becomes "_"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
#: longest key kept readable in a file name (a hash keeps longer ones distinct)
_MAX_KEY_CHARS = 100
#: the default id base (hil.config's bus.id_base): left out of the key
_DEFAULT_ID_BASE = 0x100


#: a path in a message is shown whole up to PATH_MAX (ConfigError cuts values to 80)
_MAX_PATH_SHOWN = 4096


class RigLockError(ConfigError):
    """The lock cannot be taken: names the lock path and why. A ConfigError, so `hil run`
    exits with status 2 before it touches the bus."""

    def _message(self) -> str:
        return f"{self.key_path} {str(self.value)[:_MAX_PATH_SHOWN]}: {self.allowed}"


class RigLockHeld(RigLockError):
    """Another process holds the rig's lock: its pid (None if unknown) and the lock's path."""

    def __init__(self, key: str, lock_path: Path, pid: int | None) -> None:
        self.key = key
        self.lock_path = lock_path
        self.pid = pid
        holder = f"pid {pid}" if pid is not None else "pid unknown"
        super().__init__(
            "rig lock",
            str(lock_path),
            f"rig {key} is already driven by another hil daemon ({holder}); stop it "
            "(`hil ctl shutdown`, systemctl stop) or use another bus or node",
        )


def runtime_dir(environ: Mapping[str, str] | None = None) -> Path:
    """``$RUNTIME_DIRECTORY`` (systemd's RuntimeDirectory, the first if several), else
    ``$XDG_RUNTIME_DIR/hil``, else ``/tmp/hil-<uid>``: where the ctl socket and the locks live."""
    env = os.environ if environ is None else environ
    runtime = env.get("RUNTIME_DIRECTORY", "").split(":")[0]
    if os.path.isabs(runtime):
        return Path(runtime)
    xdg = env.get("XDG_RUNTIME_DIR", "")
    if os.path.isabs(xdg):
        return Path(xdg) / "hil"
    return Path(f"/tmp/hil-{os.geteuid()}")


_default_runtime_dir = runtime_dir  # RigLock's parameter of the same name shadows it


def rig_lock_key(
    interface: str | None, channel: str | None, node_id: int, id_base: int = _DEFAULT_ID_BASE
) -> str:
    """``socketcan-can0-node1``: the rig as the bus sees it. Pass the interface and channel
    in effect (after python-can's config and CAN_* are applied), or two daemons that name
    one bus differently are not kept apart."""
    parts = [interface or "default", channel or "default"]
    if id_base != _DEFAULT_ID_BASE:
        parts.append(f"base{id_base:#x}")
    parts.append(f"node{node_id}")
    return "-".join(str(p) for p in parts)


def rig_lock_key_of_bus(raw_bus, node_id: int, id_base: int = _DEFAULT_ID_BASE) -> str:
    """The lock key of an open python-can bus: its resolved interface (the module that
    implements it) and channel, so the key is the bus in effect, not the config's words."""
    interface = type(raw_bus).__module__.rsplit(".", 1)[-1]
    channel = getattr(raw_bus, "channel", None) or raw_bus.channel_info
    return rig_lock_key(interface, str(channel), node_id, id_base)


def lock_file_name(key: str) -> str:
    """``rig-<key>.lock`` with unsafe characters replaced; a key that had to be changed (or
    cut) gets a hash of the original, so two different keys never share a file."""
    safe = _UNSAFE.sub("_", key)[:_MAX_KEY_CHARS]
    if safe != key or not key:
        safe += "-" + hashlib.sha256(key.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return f"rig-{safe}.lock"


class RigLock:
    """``with RigLock(key): ...`` holds the rig for the block; acquire() raises
    :class:`RigLockHeld` when another daemon has it, :class:`RigLockError` when the
    runtime directory or the file cannot be used."""

    def __init__(self, key: str, runtime_dir: Path | None = None) -> None:
        self.key = key
        self.dir = runtime_dir if runtime_dir is not None else _default_runtime_dir()
        self.path = self.dir / lock_file_name(key)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RigLock:
        if self._fd is not None:
            return self
        ensure_private_dir(self.dir)
        fd = self._open()
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            pid = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise RigLockHeld(self.key, self.path, pid) from None
            raise RigLockError("rig lock", str(self.path), f"cannot lock: {exc}") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        """Give the rig up (idempotent). The file stays: unlinking it would let a waiting
        process lock the old inode while a third creates a new one."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        os.close(fd)  # closing the last descriptor releases the flock

    def __enter__(self) -> RigLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _open(self) -> int:
        flags = os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
        try:
            return os.open(self.path, flags, 0o600)
        except OSError as exc:
            raise RigLockError("rig lock", str(self.path), f"cannot open: {exc}") from None


def ensure_private_dir(folder: Path) -> None:
    """Create ``folder`` (0700) if missing; refuse one that is not a directory of this user
    or that others may write to (in /tmp anyone could have made it first)."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = folder.lstat()
    except OSError as exc:
        raise RigLockError("runtime directory", str(folder), f"cannot create: {exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise RigLockError("runtime directory", str(folder), "is not a directory (a symlink?)")
    if st.st_uid != os.geteuid():
        raise RigLockError(
            "runtime directory",
            str(folder),
            f"belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})",
        )
    if st.st_mode & stat.S_IWOTH:
        raise RigLockError(
            "runtime directory",
            str(folder),
            f"is writable by others (mode {st.st_mode & 0o7777:o})",
        )


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdecimal() else None
