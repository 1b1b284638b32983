"""`hil replay --check`: simulated seconds checked per wall second (target >= 200x).

The case is the whole command as a user runs it (``hil replay LOG --check --json``, in this
process, imports warm): config and events read, every cycle record read and decoded, the
controller re-run and compared. The baseline, alternated with it run by run, is ``hil sim``
of the same config and length writing its MCAP (what made the log). Also timed on their
own, to say where the time goes: reading the cycle records (hil/replay/fastread.py:
chunk index, decompression, message index), decoding them (orjson), and the controller's
steps alone on the decoded records.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.harness import Comparison, Stats, report
from hil.cli import main as hil_main
from hil.config import load_config
from hil.daemon.controller_builder import build_controller
from hil.daemon.inprocess_rig import run_sim
from hil.mcapio import CONFIG, LogReader, config_record, open_sink
from hil.mcapio.topics import CYCLE
from hil.replay import fastread

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ("ma_hori_stable", "dulf_dc_motor")
SIM_S = 10.0
ROUNDS = 3
TARGET = 200.0


def _sim(cfg, folder: str) -> tuple[Path, float]:
    """A ``hil sim`` of ``cfg`` into ``folder``: its log and the wall time it took."""
    t0 = time.perf_counter()
    sink = open_sink(folder, cfg.logging, run_name=cfg.name, duration_s=SIM_S)
    try:
        sink.put(CONFIG, config_record(cfg, source="bench"), 0)
        run_sim(cfg, sink, duration_s=SIM_S)
    finally:
        res = sink.close()
    return Path(res.path), time.perf_counter() - t0


def _check(log: Path) -> float:
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()) as out:
        rc = hil_main(["replay", str(log), "--check", "--json", "-q"])
    if rc != 0:
        raise RuntimeError(f"--check failed on a fresh log: {out.getvalue()[:500]}")
    return time.perf_counter() - t0


def _parts(cfg, log: Path) -> dict:
    """Wall seconds of the check's parts on their own, per simulated second."""
    reader = LogReader(log)
    t0 = time.perf_counter()
    datas = [d for _, _, d in fastread.messages(reader, [CYCLE])]
    t1 = time.perf_counter()
    recs = [fastread.decode(d) for d in datas]
    t2 = time.perf_counter()
    ctrl = build_controller(cfg)
    for r in recs:
        ctrl.step(
            r["setpoint_rad_s"], r["speed_rad_s"], drive_saturated=bool(r["encoder_status"] & 8)
        )
    t3 = time.perf_counter()
    return {
        "read_ms_per_sim_s": round((t1 - t0) / SIM_S * 1e3, 2),
        "decode_ms_per_sim_s": round((t2 - t1) / SIM_S * 1e3, 2),
        "controller_ms_per_sim_s": round((t3 - t2) / SIM_S * 1e3, 2),
    }


def check_speed() -> list[Comparison]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in CONFIGS:
            cfg = load_config(ROOT / "configs" / f"{name}.yaml")
            log, _ = _sim(cfg, tmp)
            _check(log)  # warm-up (imports, caches)
            checks, sims = [], []
            for _ in range(ROUNDS):
                checks.append(_check(log))
                sims.append(_sim(cfg, tmp)[1])
            rtf_check = SIM_S / float(np.median(checks))
            out.append(
                Comparison(
                    Stats.from_ns(f"replay --check {name} ({SIM_S:g} s)", np.array(checks) * 1e9),
                    Stats.from_ns(f"hil sim {name} ({SIM_S:g} s)", np.array(sims) * 1e9),
                    extra={
                        "check_simulated_s_per_wall_s": round(rtf_check, 1),
                        "sim_simulated_s_per_wall_s": round(SIM_S / float(np.median(sims)), 1),
                        "target": TARGET,
                        "meets_target": rtf_check >= TARGET,
                        **_parts(cfg, log),
                        "runs": ROUNDS,
                    },
                )
            )
    return out


def main() -> None:
    report("replay", check_speed())


if __name__ == "__main__":
    main()
