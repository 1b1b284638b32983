"""`hil identify` and hil/ident: fits against closed forms and `hil model info`'s model.

The truths are the rig's parameters (the DC motor's k and T, the config's delay) and the
poles and zeros of the linear model (`hil model info`), never the identifier's own output.
Encoder quantisation is the shipped 8000 counts/rev throughout.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal
import yaml

from hil.cli import main
from hil.commands.model import model_info
from hil.config import config_to_dict, load_config, parse_config
from hil.ident import estimate_frf, nrmse_fit_pct, prbs_signal, simulate_first_order
from hil.ident.chain import three_inertia, two_inertia
from plant_emulator.models import chain_from_params

T = 0.001


def _identify(capsys, *argv) -> dict:
    assert main(["identify", *argv, "--sim", "--json", "--no-log", "-q"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["state"], out["reason"]) == ("stopped", "end of the excitation"), out
    return out


def _config_file(tmp_path, base: str, **changes) -> str:
    d = config_to_dict(load_config(f"configs/{base}.yaml"))
    for section, values in changes.items():
        node = d
        for key in section.split("."):
            node = node[key]
        node.update(values)
    parse_config(d)  # valid
    path = tmp_path / f"{base}.yaml"
    path.write_text(yaml.safe_dump(d))
    return str(path)


def test_simulated_first_order_matches_a_fine_continuous_simulation():
    """The exact sampled model against lsim on a 1/200-period grid (ZOH input, delay, mean)."""
    k, tau, delay = 3.0, 0.02, 0.0023
    rng = np.random.default_rng(1)
    u = np.repeat(rng.uniform(-1, 1, 30), 7)
    fine = 200
    t = np.arange(u.size * fine) * (T / fine)
    shift = round(delay / (T / fine))
    u_fine = np.concatenate([np.zeros(shift), np.repeat(u, fine)])[: t.size]
    _, w, _ = scipy.signal.lsim(([k], [tau, 1.0]), u_fine, t, interp=False)
    means = w.reshape(u.size, fine).mean(axis=1)  # mean over each period
    want = np.concatenate([[0.0], means[:-1]])
    got = simulate_first_order(u, T, k, tau, delay)
    assert np.max(np.abs(got - want)) < 2e-3 * np.max(np.abs(want))


def test_nrmse_fit_closed_forms():
    y = np.array([1.0, 2.0, 4.0, 7.0])
    assert nrmse_fit_pct(y, y) == 100.0
    assert nrmse_fit_pct(y, np.full(4, y.mean())) == pytest.approx(0.0)
    assert nrmse_fit_pct(y, y + 1.0) == pytest.approx(100 * (1 - 2 / np.linalg.norm(y - y.mean())))


def test_h1_of_a_known_filter_matches_freqz():
    """H1 of a known discrete filter driven by PRBS equals its frequency response."""
    b, a = [0.2, 0.1], [1.0, -0.7]
    u = prbs_signal(20.0, T, u0=0.0, amplitude=1.0, lower=-1, upper=1, order=12)
    y = scipy.signal.lfilter(b, a, u)
    frf = estimate_frf(u, y, T, nperseg=1024)
    _, h = scipy.signal.freqz(b, a, worN=frf.freq_hz, fs=1 / T)
    assert np.max(np.abs(frf.h - h) / np.abs(h)) < 0.02
    assert np.min(frf.coherence) > 0.99


@pytest.mark.parametrize("excite", ["step", "prbs"])
def test_dulf_motor_k_and_t_within_2_percent(capsys, excite):
    """k = 194 and T = 0.06025 s (the config's parameters) and the one-period delay."""
    extra = ["--bit-s", "0.05"] if excite == "prbs" else []
    out = _identify(capsys, "configs/dulf_dc_motor.yaml", "--excite", excite, *extra)
    fo = out["first_order"]
    assert fo["gain"] == pytest.approx(194.0, rel=0.02)
    assert fo["tau_s"] == pytest.approx(0.06025, rel=0.02)
    assert fo["delay_s"] == pytest.approx(T, abs=0.2 * T)
    assert abs(fo["gain"] - 194.0) < 3 * fo["gain_ci95"] + 0.2  # the interval is honest
    assert out["held_out"]["fit_pct"] > 95.0
    assert fo["describes_rig"] is True and "why_not" not in fo


def test_three_inertia_resonances_within_3_percent_of_model_info(capsys, tmp_path):
    """Ma & Hori's rig with light mesh and shaft damping and no backlash (so the mesh mode
    exists throughout): both resonances within 3 % of `hil model info`'s."""
    cfg_path = _config_file(
        tmp_path, "ma_hori_stable", **{"rig.model": {"backlash_deg": 0.0, "cs": 0.02, "cg": 0.05}}
    )
    cfg = load_config(cfg_path)
    truth = model_info(chain_from_params(cfg.rig.model, cfg.rig.drive))
    frag = tmp_path / "frag.yaml"
    out = _identify(
        capsys,
        cfg_path,
        "--excite",
        "prbs",
        "--amplitude",
        "3",
        "--duration",
        "20",
        "--out",
        str(frag),
    )
    got = out["resonance"]["resonances_rad_s"]
    assert len(got) == 2
    for g, w in zip(got, truth["resonances_rad_s"], strict=True):
        assert g == pytest.approx(w, rel=0.03)
    # the fragment's chain is Table 1's (what `hil design cdm` takes), within 3 %
    model = yaml.safe_load(frag.read_text())["rig"]["model"]
    assert model["type"] == "three_inertia"
    for key in ("jm", "jg", "jl", "kg", "ks"):
        assert model[key] == pytest.approx(getattr(cfg.rig.model, key), rel=0.03), key


def test_chain_from_model_info_frequencies_is_table_1():
    """The inversion (hil/ident/chain.py) against the parameters `hil model info` started from."""
    cfg = load_config("configs/ma_hori_stable.yaml")
    info = model_info(chain_from_params(cfg.rig.model, cfg.rig.drive))
    j_total = 1.0 / info["integrator_gain"]
    chain = three_inertia(j_total, info["antiresonances_rad_s"], info["resonances_rad_s"])[0]
    for key in ("jm", "jg", "jl", "kg", "ks"):
        assert chain[key] == pytest.approx(getattr(cfg.rig.model, key), rel=1e-4), key
    two = two_inertia(0.01, 100.0, 200.0)  # J_l/J_m = 3: J_m = 0.0025, K = J_l wz^2
    assert two == pytest.approx({"jm": 0.0025, "jl": 0.0075, "ks": 75.0})


def test_modular_servo_with_backlash_and_unknown_delay_fits_90_percent(capsys, tmp_path):
    """The shipped servo (backlash, inertia, damping) with a delay the fit is not told
    (0.7 ms computation delay plus a 2 ms drive lag): >= 90 % on the held-out tail."""
    cfg_path = _config_file(
        tmp_path,
        "dulf_modular_servo",
        timing={"cycle_mode": "immediate", "computation_delay_s": 0.0007},
        **{"rig.drive": {"lag_s": 0.002}},
    )
    out = _identify(
        capsys,
        cfg_path,
        "--excite",
        "prbs",
        "--bit-s",
        "0.3",
        "--prbs-order",
        "6",
        "--duration",
        "8",
        "--modes",
        "0",
    )
    assert out["held_out"]["fit_pct"] >= 90.0


def test_excitation_outside_the_limits_is_refused(capsys):
    rc = main(
        [
            "identify",
            "configs/dulf_dc_motor.yaml",
            "--excite",
            "step",
            "--sim",
            "--offset",
            "0.8",
            "--amplitude",
            "0.5",
            "--no-log",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2
    assert "leaves the command limits [-1, 1]" in err and "--step" in err


def test_a_real_rig_needs_arm(capsys):
    rc = main(["identify", "configs/dulf_dc_motor.yaml", "--excite", "step", "--no-log"])
    assert rc == 2
    assert "--arm" in capsys.readouterr().err


def test_fragment_is_a_config_section_hil_design_takes(capsys, tmp_path):
    frag = tmp_path / "frag.yaml"
    _identify(capsys, "configs/dulf_dc_motor.yaml", "--excite", "step", "--out", str(frag))
    model = yaml.safe_load(frag.read_text())["rig"]["model"]
    assert model["type"] == "dc_motor"
    d = config_to_dict(load_config("configs/dulf_dc_motor.yaml"))
    d["rig"]["model"].update(model)
    parse_config(d)  # the fragment merges into a valid config
    assert (
        main(
            [
                "design",
                "kessler",
                "--plant-gain",
                str(model["gain"]),
                "--plant-tau",
                str(model["tau_s"]),
                "--json",
            ]
        )
        == 0
    )


def test_the_bus_path_on_a_virtual_bus_against_the_emulators_serve_loop(capsys, tmp_path):
    """Without --sim: `hil run`'s path (RigBus, the rig lock, --arm) on python-can's virtual
    bus, lockstep, against the emulator's real serve loop in a thread (watchdogs of 30 s:
    this test is about the path, not the wall clock)."""
    import dataclasses
    import threading
    import uuid

    import can

    from drivers.bus import RigBus
    from drivers.protocol import RIG_RX, Protocol
    from plant_emulator.emulator import Emulator, EmulatorSettings, serve
    from plant_emulator.models import make_plant

    cfg = load_config("configs/dulf_dc_motor.yaml")
    settings = dataclasses.replace(
        EmulatorSettings.from_config(cfg, plant_clock="lockstep"),
        watchdog_s=30.0,
        sync_timeout_s=30.0,
    )
    channel = f"ident-{uuid.uuid4().hex}"
    bus = RigBus(
        can.Bus(interface="virtual", channel=channel), can_filters=Protocol().filters(RIG_RX)
    )
    stop = threading.Event()
    emulator = Emulator(settings, make_plant(cfg.rig, cfg.encoder))
    thread = threading.Thread(target=serve, args=(bus, emulator, stop.is_set), daemon=True)
    thread.start()
    try:
        argv = [
            "identify",
            "configs/dulf_dc_motor.yaml",
            "--excite",
            "step",
            "--arm",
            "--lockstep",
            "-i",
            "virtual",
            "-c",
            channel,
            "--duration",
            "1.5",
            "--json",
            "--no-log",
            "-q",
        ]
        assert main(argv) == 0
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()
    out = json.loads(capsys.readouterr().out)
    assert out["mode"] == "rig"
    assert out["first_order"]["gain"] == pytest.approx(194.0, rel=0.02)
    assert out["first_order"]["tau_s"] == pytest.approx(0.06025, rel=0.02)


@pytest.mark.parametrize(("excite", "why"), [("step", "longer than"), ("prbs", "held-out fit")])
def test_a_first_order_that_does_not_fit_is_called_so(capsys, tmp_path, excite, why):
    """The shipped three-inertia rig integrates (no viscous friction). Its step response is a
    ramp that a first order with T far beyond the run fits well, and its PRBS response is
    resonant, which no first order fits: in both the output says the first order does not
    describe the rig, and says why, instead of giving k and T as a model. The DC motor's fit
    (> 95 %, k and T within 2 %: the test above) is called a description."""
    frag = tmp_path / "frag.yaml"
    base = ["identify", "ma_hori_stable", "--excite", excite, "--sim", "--no-log"]
    assert main([*base, "--duration", "2", "--json", "-q", "--out", str(frag)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["first_order"]["describes_rig"] is False
    assert why in out["first_order"]["why_not"]
    assert "type: dc_motor" not in frag.read_text()
    assert main([*base, "--duration", "2", "-q"]) == 0
    assert "does not describe this rig" in capsys.readouterr().out


def test_first_order_why_not_rules():
    from hil.commands.identify import first_order_why_not

    assert first_order_why_not(0.06, 99.0, 2.4) is None
    assert "held-out" in first_order_why_not(0.06, 49.9, 2.4)
    assert "longer" in first_order_why_not(36.0, 82.0, 1.2)
    assert first_order_why_not(float("nan"), 99.0, 2.4) is not None
