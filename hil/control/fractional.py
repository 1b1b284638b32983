"""Fractional-order operators on a uniform grid: Grünwald-Letnikov and a constant-cost form.

``D^a`` for any real order ``a`` (a > 0 derivative, a < 0 integral), sampled at period T:

    y_n = T^-a * sum_{j=0}^{m} c_j^(a) x_{n-j},   m = min(n, L)  (L = None: full memory)

with the Grünwald-Letnikov coefficients of Ma & Hori eq. (17),
``c_0 = 1, c_j = (1 - (1 + a)/j) c_{j-1}`` (= (-1)^j binom(a, j)), and the short memory
principle of eqs. (15)-(16): only the last L samples are remembered. Samples before the
first call are zero (the operator starts at rest), unless :meth:`prime` says otherwise.

Every operator here has the same small interface, used by the controllers:

- ``step(x) -> y``: one sample in, one out (Python floats; no array allocation);
- ``feedthrough``: dy_n/dx_n, the part of this step's output due to this step's input;
- ``prime(x)``: set the history as if the input had been constant at ``x``
  (the whole memory for a finite L, the last ``PRIME_LENGTH`` samples for full memory);
  after it, ``step(x)`` returns ``x * primed_gain``;
- ``primed_gain``: that gain; ``reset()``: back to rest.

No clocks, no I/O: numpy and scipy only.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: samples of constant history that :meth:`prime` assumes when the memory is full (L = None)
PRIME_LENGTH = 1024

#: longest single dot product. OpenBLAS runs a dot product of more than 10 000 elements on
#: several threads; on a loaded 2-core machine that made one L/T = 10 000 step cost 80 us
#: instead of 3 us (and 3.5 ms instead of 70 us at 100 000). Shorter blocks stay on one thread.
DOT_BLOCK = 8192


def _blocks(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((s, min(s + DOT_BLOCK, n)) for s in range(0, n, DOT_BLOCK))


def _dot(c: np.ndarray, x: np.ndarray) -> float:
    """c . x in single-threaded blocks (see DOT_BLOCK)."""
    n = c.shape[0]
    if n <= DOT_BLOCK:
        return float(c.dot(x))
    acc = 0.0
    for s, e in _blocks(n):
        acc += float(c[s:e].dot(x[s:e]))
    return acc


def gl_coefficients(a: float, n: int) -> np.ndarray:
    """c_0 .. c_n of order ``a`` by the recursion of Ma & Hori eq. (17)."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    c = np.empty(n + 1)
    c[0] = 1.0
    # cumprod multiplies in order, so this is the recursion itself, rounding included
    np.cumprod(1.0 - (1.0 + a) / np.arange(1, n + 1, dtype=float), out=c[1:])
    return c


def gl_coefficients_closed(a: float, j: np.ndarray) -> np.ndarray:
    """c_j = Gamma(j - a) / (Gamma(-a) Gamma(j + 1)) for large j (a not a non-negative integer).

    Computed through log-gamma, so j may be 10^8 without overflow.
    """
    from scipy.special import gamma, gammaln  # only the constant-cost fit needs it

    j = np.asarray(j, dtype=float)
    return np.exp(gammaln(j - a) - gammaln(j + 1.0)) / gamma(-a)


def _check_grid(period: float, memory: int | None) -> None:
    if period <= 0 or not math.isfinite(period):
        raise ValueError(f"period must be > 0, got {period}")
    if memory is not None and memory < 1:
        raise ValueError(f"memory must be >= 1 sample or None, got {memory}")


def _is_nonneg_integer(a: float) -> bool:
    return a >= 0 and abs(a - round(a)) < 1e-12


class GLOperator:
    """Streaming Grünwald-Letnikov D^a, short memory (``memory`` = L samples) or full memory.

    Short memory: O(L) per step, one dot product over a window of a preallocated buffer of
    length 2(L+1) (each sample is written twice, so the window of the last L+1 samples is
    always contiguous). Full memory: the history grows in a buffer that doubles when full
    (amortised O(1) allocation), the step is O(n): about 0.5 ms per step after 10^6 samples,
    so for long runs use :class:`ConstantCostOperator` with ``memory=None`` instead.
    """

    __slots__ = (
        "a",
        "period",
        "memory",
        "_scale",
        "_coef",
        "_cblocks",
        "_buf",
        "_m1",
        "_p",
        "_n",
        "_cap",
        "_crev",
        "_hist",
        "feedthrough",
        "primed_gain",
    )

    def __init__(self, a: float, period: float, memory: int | None = 100):
        _check_grid(period, memory)
        self.a = float(a)
        self.period = float(period)
        self.memory = memory
        self._scale = period ** (-self.a)
        self.feedthrough = self._scale
        if memory is not None:
            self._m1 = memory + 1
            self._coef = gl_coefficients(self.a, memory) * self._scale
            self._cblocks = tuple((s, e, self._coef[s:e]) for s, e in _blocks(self._m1))
            self._buf = np.zeros(2 * self._m1)
        else:
            self._cap = 0
            self._grow(4096)
        self.primed_gain = _measure_primed_gain(self)

    # -- full memory storage -------------------------------------------------------------
    def _grow(self, cap: int) -> None:
        old = self._hist if self._cap else None
        self._cap = cap
        c = gl_coefficients(self.a, cap - 1) * self._scale
        self._crev = np.ascontiguousarray(c[::-1])
        hist = np.zeros(cap)
        if old is not None:
            hist[: old.size] = old
        self._hist = hist

    def reset(self) -> None:
        """Back to rest: all remembered samples zero."""
        if self.memory is not None:
            self._buf[:] = 0.0
            self._p = 0
        else:
            self._hist[:] = 0.0
            self._n = 0

    def prime(self, x: float) -> None:
        """History constant at ``x`` (all L samples; the last PRIME_LENGTH for full memory)."""
        if self.memory is not None:
            self._buf[:] = x
            self._p = 0
        else:
            if self._cap < 2 * PRIME_LENGTH:
                self._grow(4096)
            self._hist[:] = 0.0
            self._hist[:PRIME_LENGTH] = x
            self._n = PRIME_LENGTH

    def step(self, x: float) -> float:
        if self.memory is not None:
            m1 = self._m1
            p = self._p - 1
            if p < 0:
                p = m1 - 1
            self._p = p
            buf = self._buf
            buf[p] = x
            buf[p + m1] = x
            blocks = self._cblocks
            if len(blocks) == 1:
                return float(self._coef.dot(buf[p : p + m1]))
            acc = 0.0
            for s, e, c in blocks:
                acc += float(c.dot(buf[p + s : p + e]))
            return acc
        n = self._n
        if n >= self._cap:
            self._grow(2 * self._cap)
        self._hist[n] = x
        self._n = n + 1
        cap = self._cap
        return _dot(self._crev[cap - 1 - n :], self._hist[: n + 1])


class ConstantCostOperator:
    """D^a (GL weights, memory L or full) at a cost per step that does not grow with L.

    Method: kernel compression by a sum of exponentials. The first J0 + 1 GL weights are
    applied exactly (a short direct convolution); the tail ``c_j, J0 < j <= L`` is replaced
    by ``sum_k w_k r_k^(j-J0-1)``, so it is carried by M recursive states

        q_k(n) = r_k q_k(n-1) + x_{n-J0-1} - r_k^(L-J0) x_{n-L-1},   tail = sum_k w_k q_k(n)

    (the last term removes the sample that leaves the memory, so the truncation at L is
    exact up to the fit; with L = None it is dropped). The decay rates come from the exact
    integral form of the GL weights, ``c_j = -(sin(pi a)/pi) * int_0^inf
    e^(-(j-a)x) (1-e^(-x))^a dx`` (the Beta integral), sampled on a geometric grid of x
    (step h in log x) from 0.01/L to 40/(J0+1), plus r = 1 for finite L; the weights w_k are
    then fitted by least squares to the exact c_j in the relative sense. h is the coarsest
    of a ladder that meets ``tol``; :attr:`fit_error` is the achieved max relative weight
    error and :attr:`n_exponentials` the M it took. Per step: one short dot, one M x (M+2)
    matrix-vector product and one dot, whatever L is (memory: O(L) floats for the sample
    that leaves a finite memory).

    This is the sum-of-exponentials approximation of a fractional kernel of
    Lubich & Schädle ("Fast convolution for nonreflecting boundary conditions", SIAM J. Sci.
    Comput. 24(1), 2002), Jiang, Zhang, Zhang & Zhang ("Fast evaluation of the Caputo
    fractional derivative and its applications to fractional diffusion equations",
    Commun. Comput. Phys. 21(3), 2017) and Baffet & Hesthaven ("A kernel compression scheme
    for fractional differential equations", SIAM J. Numer. Anal. 55(2), 2017), applied
    here to the discrete GL weights (with the exact head and the sliding-window correction
    for the short memory principle) rather than to the continuous kernel.
    Full memory (L = None) is fitted for j up to ``horizon`` samples (default 10^8, 27.8 h
    at 1 kHz); beyond it the weights are no longer matched.
    """

    __slots__ = (
        "a",
        "period",
        "memory",
        "exact_terms",
        "tol",
        "fit_error",
        "n_exponentials",
        "rates",
        "weights",
        "_scale",
        "_cex",
        "_buf",
        "_j1",
        "_p",
        "_ring",
        "_ri",
        "_rlen",
        "_A",
        "_b",
        "_v",
        "_v2",
        "_out",
        "_out2",
        "_M",
        "feedthrough",
        "primed_gain",
    )

    _H_LADDER = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.45, 0.4)

    def __init__(
        self,
        a: float,
        period: float,
        memory: int | None = 10000,
        *,
        exact_terms: int = 16,
        tol: float = 1e-6,
        horizon: float = 1e8,
    ):
        _check_grid(period, memory)
        self.a = float(a)
        self.period = float(period)
        self.memory = memory
        self.tol = tol
        j0 = exact_terms if memory is None else min(exact_terms, memory)
        self.exact_terms = j0
        self._scale = period ** (-self.a)
        self._j1 = j0 + 1
        self._cex = gl_coefficients(self.a, j0) * self._scale
        self._buf = np.zeros(2 * self._j1)
        self.feedthrough = self._scale
        tail_needed = (memory is None or memory > j0) and not (
            _is_nonneg_integer(self.a) and round(self.a) <= j0
        )
        if tail_needed:
            r, w, err = fit_gl_tail(
                self.a, j0, memory, tol=tol, horizon=horizon, h_ladder=self._H_LADDER
            )
        else:
            r, w, err = np.zeros(0), np.zeros(0), 0.0
        self.rates = r
        self.weights = w * self._scale
        self.fit_error = err
        M = r.size
        self._M = M
        self.n_exponentials = M
        # v = [q (M), x_{n-J0-1}, x_{n-L-1}]; q(n) = A v; tail(n) = b . v with b = A^T w
        A = np.zeros((M, M + 2))
        A[np.arange(M), np.arange(M)] = r
        A[:, M] = 1.0
        if memory is not None and M:
            A[:, M + 1] = -(r ** (memory - j0))
        self._A = A
        self._b = A.T @ self.weights
        self._v = np.zeros(M + 2)
        self._v2 = np.zeros(M + 2)
        self._out = self._v2[:M]
        self._out2 = self._v[:M]
        if memory is not None and M:
            self._rlen = memory + 1
            self._ring = [0.0] * self._rlen
        else:
            self._rlen = 0
            self._ring = None
        self.primed_gain = _measure_primed_gain(self)

    def _prime_states(self, x: float) -> np.ndarray:
        """q_k(n-1) for a history constant at x (the memory, or PRIME_LENGTH samples)."""
        r = self.rates
        if self.memory is not None:
            n_tail = self.memory - self.exact_terms  # j = J0+1 .. L at time n-1
        else:
            n_tail = PRIME_LENGTH - 1 - self.exact_terms  # the block ages: j <= P-1 at n-1
        if r.size == 0 or n_tail <= 0:
            return np.zeros(r.size)
        # sum_{i<n_tail} r^i through expm1: r is within 1e-10 of 1 for the slowest rates,
        # where (1 - r^m)/(1 - r) loses six digits, and the fitted weights are large
        with np.errstate(divide="ignore", invalid="ignore"):
            lr = np.log(r)
            geo = np.where(r < 1.0, np.expm1(n_tail * lr) / np.expm1(lr), float(n_tail))
        return x * geo

    def reset(self) -> None:
        self._buf[:] = 0.0
        self._p = 0
        self._v[:] = 0.0
        self._v2[:] = 0.0
        if self._ring is not None:
            self._ring[:] = [0.0] * self._rlen
        self._ri = 0

    def prime(self, x: float) -> None:
        """History constant at ``x``: see the module docstring."""
        self.reset()
        self._buf[:] = x
        M = self._M
        self._v[:M] = self._prime_states(x)
        if self._ring is not None:
            self._ring[:] = [float(x)] * self._rlen

    def step(self, x: float) -> float:
        j1 = self._j1
        p = self._p - 1
        if p < 0:
            p = j1 - 1
        self._p = p
        buf = self._buf
        x_old = buf[p]
        buf[p] = x
        buf[p + j1] = x
        y = self._cex.dot(buf[p : p + j1])
        M = self._M
        if not M:
            return float(y)
        v = self._v
        v[M] = x_old
        ring = self._ring
        if ring is not None:
            i = self._ri
            v[M + 1] = ring[i]
            ring[i] = x
            i += 1
            self._ri = 0 if i == self._rlen else i
        y += self._b.dot(v)
        self._A.dot(v, out=self._out)
        # swap the two state vectors (and their output views)
        self._v, self._v2 = self._v2, v
        self._out, self._out2 = self._out2, self._out
        return float(y)


def _measure_primed_gain(op) -> float:
    """step(1) after prime(1), then back to rest: the gain a bumpless start divides by."""
    op.prime(1.0)
    g = op.step(1.0)
    op.reset()
    return g


@functools.lru_cache(maxsize=64)
def fit_gl_tail(
    a: float,
    j0: int,
    memory: int | None,
    *,
    tol: float = 1e-6,
    horizon: float = 1e8,
    h_ladder: tuple[float, ...] = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.45, 0.4),
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rates r_k and weights w_k with c_j ~= sum_k w_k r_k^(j-j0-1) for j0 < j <= L.

    Returns (r, w, max relative error over a dense check grid). Tries the step sizes of
    ``h_ladder`` from the coarsest and keeps the first that meets ``tol`` (or the best).
    Takes 0.1-0.5 s, so results are cached (the arrays are shared: do not modify them).
    """
    jmax = float(memory) if memory is not None else float(horizon)
    lo = j0 + 1
    span = int(min(lo + 256, jmax))
    js = np.unique(
        np.concatenate(
            [np.arange(lo, span + 1, dtype=float), np.round(np.geomspace(lo, jmax, 2500))]
        )
    )
    check = np.unique(np.concatenate([js, np.round(np.geomspace(lo, jmax, 12000)), [jmax]]))
    c_fit = gl_coefficients_closed(a, js)
    c_chk = gl_coefficients_closed(a, check)
    best = None
    for h in h_ladder:
        x = np.exp(np.arange(math.log(1e-2 / jmax), math.log(40.0 / lo) + h / 2, h))
        r = np.exp(-x)
        if memory is not None:
            r = np.concatenate([[1.0], r])
        wrow = 1.0 / np.abs(c_fit)
        B = (r[None, :] ** (js[:, None] - lo)) * wrow[:, None]
        sc = np.linalg.norm(B, axis=0)
        sol, *_ = np.linalg.lstsq(B / sc, c_fit * wrow, rcond=1e-15)
        w = sol / sc
        approx = (r[None, :] ** (check[:, None] - lo)) @ w
        err = float(np.max(np.abs(approx - c_chk) / np.abs(c_chk)))
        if best is None or err < best[2]:
            best = (r, w, err)
        if err <= tol:
            return r, w, err
    return best
