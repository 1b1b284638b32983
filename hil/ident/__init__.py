"""System identification, pure maths (no I/O, no clocks): excitation signals and fits.

- :mod:`hil.ident.excitation`: step, chirp and PRBS commands within limits around an
  operating point, one value per control period;
- :mod:`hil.ident.first_order`: k e^(-s L) / (T s + 1) fitted by output-error least squares,
  with confidence intervals from the residuals' covariance;
- :mod:`hil.ident.frf`: the H1 frequency-response estimate with its coherence, and the two-
  or three-inertia resonance fit from it;
- :mod:`hil.ident.chain`: inertias and stiffnesses from the fitted modes;
- :mod:`hil.ident.openloop`: the feedthrough law and the command table the runs play;
- :mod:`hil.ident.fit_metrics`: the normalised RMS fit on held-out data.

`hil identify` and `hil commission` (hil/commands/) run the experiments and call these.
"""

from hil.ident.excitation import ExcitationError, chirp_signal, prbs_signal, step_signal
from hil.ident.first_order import FirstOrderFit, fit_first_order, simulate_first_order
from hil.ident.fit_metrics import nrmse_fit_pct
from hil.ident.frf import FrfEstimate, ResonanceFit, estimate_frf, fit_resonances

__all__ = [
    "ExcitationError",
    "FirstOrderFit",
    "FrfEstimate",
    "ResonanceFit",
    "chirp_signal",
    "estimate_frf",
    "fit_first_order",
    "fit_resonances",
    "nrmse_fit_pct",
    "prbs_signal",
    "simulate_first_order",
    "step_signal",
]
