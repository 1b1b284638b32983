"""`hil design approx`: error peaks found by refinement (issue 14, "Corrections").

The GL realisation of s^-0.95 with a 10 s memory (L/T = 10 000 at T = 1 ms) ripples every
2 pi / (L T) = 0.63 rad/s; a fixed 200-point grid over [0.3, 30] rad/s reported 17.68 dB.
Here the peak is recomputed on a dense grid, independently: the GL weights by their own
recursion, the response by one long FFT (0.0015 rad/s apart) to find the ripple, then a direct sum on
a 1e-6 rad/s grid around it (the peak is sharp: 0.0015 rad/s apart still misses 0.01 dB).
"""

from __future__ import annotations

import math

import numpy as np

from hil.control import approx
from hil.control.fopi import compare_realisations

A, T, L, BAND = -0.95, 1e-3, 10_000, (0.3, 30.0)


def _dense_gl_peak() -> tuple[float, float, float]:
    """(max |mag error| dB, its frequency, max |phase error| deg) on an FFT grid."""
    c = np.empty(L + 1)
    c[0] = 1.0
    for j in range(1, L + 1):  # c_j = c_{j-1} (1 - (a + 1) / j): (1 - z^-1)^a's weights
        c[j] = c[j - 1] * (1.0 - (A + 1.0) / j)
    h = c * T ** (-A)
    m = 1 << 22
    resp = np.fft.rfft(h, m)  # sum_j h_j exp(-i w T j) at w = 2 pi k / (m T)
    w = 2 * math.pi * np.arange(resp.size) / (m * T)
    keep = (w >= BAND[0]) & (w <= BAND[1])
    w, resp = w[keep], resp[keep]
    exact = w**A * np.exp(1j * A * math.pi / 2)
    mag = np.abs(20 * np.log10(np.abs(resp / exact)))
    ph = np.abs(np.degrees(np.angle(resp / exact)))
    i = int(np.argmax(mag))
    fine = np.linspace(w[i] - 0.003, w[i] + 0.003, 6001)
    resp_f = np.exp(-1j * np.outer(fine * T, np.arange(L + 1))) @ h
    mag_f = np.abs(20 * np.log10(np.abs(resp_f / (fine**A * np.exp(1j * A * math.pi / 2)))))
    j = int(np.argmax(mag_f))
    return float(mag_f[j]), float(fine[j]), float(ph.max())


def test_gl_peak_found_by_refinement_matches_a_dense_grid() -> None:
    dense_mag, dense_w, dense_ph = _dense_gl_peak()
    assert abs(dense_w - 0.621) < 0.002  # where issue 14 puts it
    rows = dict(compare_realisations(A, T, band=BAND, memory=L))
    for name in (f"gl L/T={L}", f"constant_cost L/T={L}"):
        e = rows[name]
        assert math.isclose(e.max_mag_db, dense_mag, abs_tol=1e-4), (name, e.max_mag_db)
        assert math.isclose(e.max_phase_deg, dense_ph, abs_tol=2e-3), (name, e.max_phase_deg)
    assert round(rows[f"gl L/T={L}"].max_mag_db, 2) == 18.70


def test_a_fixed_grid_misses_the_peak() -> None:
    """The rule the refinement guards: the old 200-point grid is ~1 dB low here."""
    from hil.control.fractional import GLOperator

    w = approx.band_grid(*BAND, 200)
    op = GLOperator(A, T, L)
    h = approx.fir_response(approx.impulse_response(op, L + 1), w, T)
    coarse = approx.approximation_error(A, h, w, op.primed_gain).max_mag_db
    assert coarse < _dense_gl_peak()[0] - 0.9


def test_smooth_realisations_keep_their_grid_values_within_refinement() -> None:
    """CRONE/Oustaloup errors are smooth: refinement moves their peaks by little, never down."""
    w = approx.band_grid(*BAND, 200)
    rows = dict(compare_realisations(A, T, band=BAND, memory=100))
    for kind in ("crone1", "oustaloup"):
        g = getattr(approx, kind)(A, *BAND, 2)
        grid = approx.approximation_error(A, g.response(w), w, g.dc_gain)
        got = rows[f"{kind} n=2 continuous"]
        assert grid.max_mag_db - 1e-12 <= got.max_mag_db <= grid.max_mag_db + 0.05
        assert grid.max_phase_deg - 1e-12 <= got.max_phase_deg <= grid.max_phase_deg + 0.05
