"""`hil replay FILE.mcap --check | --controller CONFIG | --bus ...`: back from the log."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil.commands.common import EXIT_CONFIG, Progress, finite
from hil.replay.window import WindowError, add_window_arguments
from hil.schema import ConfigError

HELP = "re-run a recorded MCAP experiment offline, or put its frames back on a bus"
DESCRIPTION = """\
Back from an MCAP log of `hil sim` or `hil run` (a rotated set is read as one run). One mode:

  --check             re-run the logged controller offline on the logged measurements,
                      setpoints and flags, each /hil/config revision at its seq, and compare
                      every command (applied, raw, integral state) with the logged one, bit
                      for bit; prints the first mismatching cycle, the largest difference and
                      a hint
  --controller CONFIG what-if: CONFIG's experiment with the logged run's setpoint profile and
                      length, in lockstep as `hil sim` runs it; writes a new MCAP (beside
                      FILE, or in --log-dir) and prints both runs' step metrics side by side
  --bus ...           put the logged frames back on a CAN bus (see its options)

--start/--end select the cycles compared (--check: the controller is still re-run from the
run's start) or summarised (--controller); --topics must keep /hil/cycle for those modes.
Exit status: 0 all matched (--check) or the run finished (--controller); 1 a mismatch, a
missing record or revision, or a what-if run that did not finish; 2 bad input (file,
config, options) or a --bus replay refused (nothing sent); 128+N when signal N stops --bus.
Details: docs/replay.md."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="MCAP log (finished or killed; a part of a rotated set)")
    modes = parser.add_mutually_exclusive_group()
    modes.add_argument(
        "--check", action="store_true", help="re-run the controller, compare bit for bit"
    )
    modes.add_argument(
        "--controller", metavar="CONFIG", help="what-if: the same setpoints with CONFIG"
    )
    add_window_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    parser.add_argument(
        "--log-dir", metavar="DIR", help="--controller: the new MCAP's folder (default: FILE's)"
    )
    from hil.replay.play import add_play_arguments

    add_play_arguments(parser)  # --bus and its options (after the shared --json and -q)


def _mode(args: argparse.Namespace) -> str:
    """The one mode asked for (ConfigError for none or several)."""
    chosen = [
        m
        for m, on in (
            ("--check", args.check),
            ("--controller", args.controller is not None),
            ("--bus", getattr(args, "bus", None) not in (None, False)),
        )
        if on
    ]
    if len(chosen) != 1:
        raise ConfigError(
            "mode",
            " ".join(chosen) or "none",
            "choose exactly one of --check, --controller CONFIG, --bus",
        )
    return chosen[0]


def run(args: argparse.Namespace) -> int:
    from hil.replay.window import Window, open_run

    mode = _mode(args)
    try:
        window = Window.from_args(args)
    except WindowError as exc:
        print(f"hil replay: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        reader = open_run(args.file)
    except FileNotFoundError:
        raise ConfigError("FILE", args.file, "no such log") from None
    if mode == "--bus":
        from hil.replay.play import play_main

        return play_main(args, reader, window)
    from hil.mcapio.topics import CYCLE

    if window.topics is not None and CYCLE not in window.topics:
        raise ConfigError("--topics", args.topics, f"{mode} reads {CYCLE}; keep it in the list")
    try:
        return _check(args, reader, window) if mode == "--check" else _whatif(args, reader, window)
    except ValueError as exc:  # not an MCAP file, a damaged one the reader gives up on
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError("FILE", args.file, str(exc)) from None


def _progress(args, label: str) -> Progress:
    """A progress line on a terminal only (stderr), never with --json or -q."""
    return Progress(label, args.quiet or args.json or not sys.stderr.isatty())


# ---- --check ----------------------------------------------------------------------------


def _check(args, reader, window) -> int:
    from hil.config import parse_config
    from hil.mcapio import schemas
    from hil.mcapio.meta import run_metadata
    from hil.mcapio.topics import CONFIG, CYCLE, EVENTS
    from hil.replay import check, fastread

    t0 = time.perf_counter()
    notes: list[str] = []  # chunks the reader skipped
    side = [
        (t, schemas.decode(data))
        for t, _, data in fastread.messages(reader, [CONFIG, EVENTS], notes)
    ]
    try:
        revisions, missing = check.revisions_from_records(
            (r for t, r in side if t == CONFIG),
            lambda d: parse_config(schemas.config_from_log(d), "/hil/config"),
        )
    except check.CheckError as exc:
        raise ConfigError("FILE", args.file, str(exc)) from None
    events = check.revisions_named_in_events(
        str(r.get("message", "")) for t, r in side if t == EVENTS
    )
    lo, hi = (None, None) if window.is_all else window.resolve(reader)
    progress = _progress(args, f"hil replay --check {Path(args.file).name}")
    cycles = _cycles_with_progress(fastread.messages(reader, [CYCLE], notes), progress)
    try:
        res = check.check_cycles(check.with_window(cycles, lo, hi), revisions)
    finally:
        progress.done()
    machine = check.machine_differences(reader.metadata().get("hil", {}), run_metadata())
    hints = (
        []
        if res.ok
        else check.hints(res, missing, events, [r.revision for r in revisions], machine)
    )
    hints += notes
    if res.compared == 0 and not res.problems:
        hints.append("no cycle records in the window: nothing compared")
    out = _check_report(args.file, res, hints, machine, time.perf_counter() - t0, revisions)
    _emit(out, _check_lines, args.json)
    return 0 if res.ok else 1


def _cycles_with_progress(messages, progress):
    """(the check's fields, log_time_ns) of each cycle message; ``progress`` every 1000."""
    from hil.replay.fastread import decode

    for i, (_, t, data) in enumerate(messages):
        if i % 1000 == 0:
            progress(i, None, "checking")
        yield decode(data), t


def _mismatch(m) -> dict | None:
    if m is None:
        return None
    return {
        "seq": m.seq,
        "field": m.field,
        "logged": m.logged,
        "replayed": m.replayed,
        "difference": m.difference,
    }


def _check_report(path, res, hints, machine, wall_s, revisions) -> dict:
    return {
        "file": str(path),
        "ok": res.ok,
        "compared": res.compared,
        "replayed": res.replayed,
        "mismatched": res.mismatched,
        "first_mismatch": _mismatch(res.first),
        "largest_difference": _mismatch(res.largest),
        "revisions_applied": res.revisions_applied,
        "revisions_logged": [r.revision for r in revisions],
        "machine_differences": machine,
        "hints": hints,
        "wall_s": wall_s,
        "simulated_s": res.replayed * revisions[0].config.timing.period_s,
    }


def _check_lines(d: dict) -> list[str]:
    head = f"hil replay --check {d['file']}: "
    if d["ok"]:
        lines = [
            head + f"OK: {d['compared']} cycles, every command bit for bit "
            f"(config revisions {', '.join(map(str, d['revisions_applied']))})"
        ]
    else:
        lines = [head + f"FAILED: {d['mismatched']} of {d['compared']} cycles compared differ"]
        for label, key in (("first mismatch", "first_mismatch"), ("largest", "largest_difference")):
            m = d[key]
            if m is not None:
                lines.append(
                    f"  {label}: seq {m['seq']} {m['field']}: logged {m['logged']!r}, "
                    f"re-run {m['replayed']!r} (difference {m['difference']:.3g})"
                )
        lines += [f"  hint: {h}" for h in d["hints"]]
    if d["ok"] and d["machine_differences"]:
        lines.append("  (written on another machine: " + "; ".join(d["machine_differences"]) + ")")
    return lines


def _emit(d: dict, lines, as_json: bool) -> None:
    if as_json:
        print(json.dumps(finite(d), indent=1, default=str, allow_nan=False))
    else:
        print("\n".join(lines(d)))


# ---- --controller (what-if) -------------------------------------------------------------


def _whatif(args, reader, window) -> int:
    from hil.config import load_config, parse_config
    from hil.mcapio import schemas
    from hil.mcapio.topics import CONFIG, CYCLE
    from hil.replay import whatif

    other = load_config(args.controller)
    rev0 = next((r for r in reader.records(CONFIG) if r.get("revision") == 0), None)
    if rev0 is None:
        raise ConfigError(
            "FILE", args.file, "has no /hil/config revision 0: its setpoints are unknown"
        )
    logged_cfg = parse_config(schemas.config_from_log(rev0["config"]), "/hil/config")
    length = whatif.run_length_s(list(reader.records(CYCLE)), logged_cfg.timing.period_s)
    if length <= 0:
        raise ConfigError("FILE", args.file, "has no /hil/cycle records")
    new_cfg = whatif.whatif_config(logged_cfg, other, length)
    new_log, sim_state = _run_whatif(args, new_cfg)
    from hil.replay.window import open_run

    a = _log_metrics(reader, window, logged_cfg)
    b = _log_metrics(open_run(new_log.path), window, new_cfg)
    out = {
        "file": str(args.file),
        "controller": str(args.controller),
        "whatif_log": str(new_log.path),
        "whatif_log_complete": new_log.complete,
        "whatif_state": sim_state,
        "logged": {"name": logged_cfg.name, **a},
        "whatif": {"name": new_cfg.name, **b},
        "notes": _whatif_notes(logged_cfg, new_cfg),
    }
    _emit(out, _whatif_lines, args.json)
    return 0 if sim_state in ("finished", "stopped") and new_log.whole else 1


def _differing_keys(a: dict, b: dict, prefix: str) -> list[str]:
    """Key paths whose values differ between two nested config dicts."""
    out = []
    for key in sorted(set(a) | set(b)):
        va, vb, path = a.get(key), b.get(key), f"{prefix}.{key}"
        if isinstance(va, dict) and isinstance(vb, dict):
            out.extend(_differing_keys(va, vb, path))
        elif va != vb:
            out.append(path)
    return out


def _whatif_notes(logged_cfg, new_cfg) -> list[str]:
    from hil.config import config_to_dict

    notes = []
    if logged_cfg.rig != new_cfg.rig:
        keys = _differing_keys(
            config_to_dict(logged_cfg)["rig"], config_to_dict(new_cfg)["rig"], "rig"
        )
        shown = ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else "")
        notes.append(
            f"CONFIG's rig differs from the logged run's in {shown}: the runs are not on the "
            "same plant"
        )
    if logged_cfg.timing.period_s != new_cfg.timing.period_s:
        notes.append("CONFIG's period differs from the logged run's")
    return notes


def _run_whatif(args, cfg):
    """``cfg`` through ``hil sim``'s run path into a new MCAP; (its SinkResult, state)."""
    from drivers.protocol import Protocol
    from hil.daemon.busload import checked_bus_load
    from hil.daemon.inprocess_rig import check_sim_config, run_sim
    from hil.mcapio import CONFIG, config_record, open_sink

    check_sim_config(cfg)
    checked_bus_load(cfg, Protocol(cfg.bus.node_id, cfg.bus.id_base))
    folder = args.log_dir or str(Path(args.file).resolve().parent)
    sink = open_sink(
        folder,
        cfg.logging,
        run_name=f"{cfg.name}.whatif",
        duration_s=cfg.duration_s,
        period_s=cfg.timing.period_s,
        metadata={
            "role": "hil replay --controller",
            "config": str(args.controller),
            "replayed_from": str(args.file),
            "argv": " ".join(sys.argv),
        },
    )
    progress = _progress(args, f"hil replay --controller {Path(args.controller).name}")
    try:
        source = f"{args.controller} with the setpoints of {args.file}"
        sink.put(CONFIG, config_record(cfg, source=source), 0)
        sim = run_sim(cfg, sink, on_progress=progress)
    finally:
        progress.done()
        res = sink.close()
    if res.path is None:
        raise ConfigError("logging.enabled", False, "CONFIG must log: the what-if writes an MCAP")
    return res, sim.result.state


def _log_metrics(reader, window, cfg) -> dict:
    """Step metrics of a log's cycles inside the window (and of the true speed)."""
    from hil.mcapio.topics import CYCLE, PLANT_STATE
    from hil.replay import whatif

    cycles = [m.record() for m in window.messages(reader, [CYCLE])]
    plant = {
        r["seq"]: r
        for m in window.messages(reader, [PLANT_STATE])
        if isinstance((r := m.record()).get("seq"), int)
    }
    return whatif.metrics(whatif.traces(cycles, plant or None), cfg.setpoint.steps)


def _whatif_lines(d: dict) -> list[str]:
    from hil.replay.whatif import side_by_side

    names = (f"logged {d['logged']['name']}", f"what-if {d['whatif']['name']}")
    lines = [f"hil replay --controller {d['controller']} on {d['file']}: {d['whatif_state']}"]
    lines.append(
        f"  what-if log {d['whatif_log']}" + ("" if d["whatif_log_complete"] else " (INCOMPLETE)")
    )
    lines += [f"  note: {n}" for n in d["notes"]]
    for label, key in (("measured", "steps"), ("true plant", "steps_true_speed")):
        a, b = d["logged"].get(key), d["whatif"].get(key)
        if a is not None and b is not None:
            lines += ["  " + x for x in side_by_side(a, b, names, label)]
    return lines
