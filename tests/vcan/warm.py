"""A warm starter for the fault suite: one Python that has imported hil, drivers and the
plant emulator forks a child per command (test code, not the product).

In the software-emulated VM on a loaded host a cold ``python -m hil run`` spends minutes
importing (numpy, scipy, cantools over 9p); the suite starts a dozen daemons and emulators.
A forked child runs the same entry points (``hil.cli.main``, ``plant_emulator.__main__.main``)
with the same arguments, in a process of its own (its own pid, signals and exit status; the
log writer it starts is a fresh ``python -P`` as always), so what the cases observe is the
real process; only the imports are paid once.

``python tests/vcan/warm.py SOCKET``: requests are JSON lines on a Unix stream socket:
``{"argv": [...], "entry": "hil" | "emulator", "out": FILE, "err": FILE}`` -> ``{"pid": N}``
(``"cgroup": DIR``: the child enters that cgroup v2 group first, so that all it allocates is
charged there: the OOM case);
``{"status": N}`` -> ``{"rc": int | null}`` (negative: killed by that signal).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ENTRIES = {"hil": ("hil.cli", "main"), "emulator": ("plant_emulator.__main__", "main")}
PRELOAD = (
    "numpy",
    "scipy.signal",
    "can",
    "cantools",
    "yaml",
    "hil.cli",
    "hil.commands.run",
    "hil.daemon.loop",
    "hil.daemon.ctl",
    "hil.mcapio.sink",
    "hil.mcapio.reader",
    "hil.config",
    "drivers.bus",
    "drivers.protocol",
    "plant_emulator.__main__",
    "plant_emulator.process",
    "plant_emulator.emulator",
    "plant_emulator.models",
)


def _child(req: dict) -> None:
    """In the forked child: stdio to files, default signals, run the entry, exit with it."""
    rc = 1
    try:
        os.setsid()  # a group of its own: a signal to the starter's group never reaches it
        if req.get("cgroup"):
            Path(req["cgroup"], "cgroup.procs").write_text(str(os.getpid()))
        for fd, name in ((1, "out"), (2, "err")):
            f = os.open(req[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        os.closerange(3, 4096)  # the starter's sockets stay the starter's
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, [])
        sys.stdout = os.fdopen(1, "w", buffering=1)
        sys.stderr = os.fdopen(2, "w", buffering=1)
        os.chdir(req.get("cwd", os.getcwd()))
        module, func = ENTRIES[req["entry"]]
        sys.argv = [module, *req["argv"]]
        rc = int(getattr(sys.modules[module], func)(req["argv"]) or 0)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(rc)


def serve(path: str) -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    listener.bind(path + ".tmp")
    os.rename(path + ".tmp", path)  # it exists only once it listens
    listener.listen(8)
    done: dict[int, int] = {}
    while True:
        conn, _ = listener.accept()
        with conn:
            req = json.loads(conn.makefile().readline())
            if req.get("quit"):
                conn.sendall(b"{}\n")
                return
            if "status" in req:
                pid = int(req["status"])
                with contextlib.suppress(ChildProcessError):
                    while (got := os.waitpid(-1, os.WNOHANG))[0]:
                        done[got[0]] = os.waitstatus_to_exitcode(got[1])
                reply = {"rc": done.get(pid)}
            else:
                pid = os.fork()
                if pid == 0:
                    listener.close()
                    _child(req)
                reply = {"pid": pid}
            conn.sendall(json.dumps(reply).encode() + b"\n")


#: the starter started at collection (tests/vcan/conftest.py), so that its imports (minutes
#: in a loaded VM) overlap the vcan tests that run before the fault suite
_EARLY: list[tuple[subprocess.Popen, Path]] = []


def default_stop_signals() -> None:
    """In a child before exec: SIGINT/SIGTERM at their defaults, unblocked (a suite run in the
    background, ``make test &`` or nohup, ignores SIGINT, and exec keeps SIG_IGN)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))


def launch(sock: Path, cwd: Path) -> subprocess.Popen:
    """A starter serving on ``sock`` (it exists once the imports are done)."""
    cmd = [sys.executable, __file__, str(sock)]
    return subprocess.Popen(cmd, cwd=cwd, preexec_fn=default_stop_signals)


def start_early(cwd: Path) -> None:
    """Start the suite's starter now, in a folder of its own (taken by :func:`starter`)."""
    if not _EARLY:
        sock = Path(tempfile.mkdtemp(prefix="hil-warm-")) / "warm.sock"
        _EARLY.append((launch(sock, cwd), sock))


def starter(folder: Path, cwd: Path) -> tuple[subprocess.Popen, Path]:
    """The early starter if there is one (once), else one started now on ``folder``."""
    if _EARLY:
        return _EARLY.pop()
    sock = folder / "warm.sock"
    return launch(sock, cwd), sock


def stop_early() -> None:
    """An early starter nobody took (the fault suite did not run): stopped."""
    while _EARLY:
        proc, _ = _EARLY.pop()
        proc.kill()
        proc.wait()


def request(path: str | Path, req: dict, timeout_s: float = 60.0) -> dict:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall(json.dumps(req).encode() + b"\n")
        return json.loads(s.makefile().readline())


class WarmProcess:
    """A forked child of the starter, with the parts of subprocess.Popen the suite uses."""

    def __init__(
        self,
        starter: str | Path,
        entry: str,
        argv: list[str],
        folder: Path,
        cwd: Path,
        cgroup: Path | None = None,
    ):
        self.starter = starter
        n = len(list(folder.glob("warm-*.out")))
        self.out_path, self.err_path = folder / f"warm-{n}.out", folder / f"warm-{n}.err"
        req = {"entry": entry, "argv": argv, "out": str(self.out_path)}
        req.update(err=str(self.err_path), cwd=str(cwd), cgroup=str(cgroup or ""))
        self.pid = request(starter, req)["pid"]
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = request(self.starter, {"status": self.pid})["rc"]
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise TimeoutError(f"pid {self.pid} still running after {timeout} s")
            time.sleep(0.05)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        self.wait(timeout)
        return self.out_path.read_text(), self.err_path.read_text()


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS threads across fork
    serve(sys.argv[1])
