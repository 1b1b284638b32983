"""Matrix products rounded the same on every CPU: each entry summed in one fixed order.

Why: numpy hands a float64 product to BLAS. OpenBLAS picks its kernel per CPU (Prescott,
Sandybridge, Haswell, SkylakeX, ...; ``OPENBLAS_CORETYPE`` forces one) and each kernel
sums in its own order, some with FMA. The last bits differ, and the undamped three-inertia
rig with backlash amplifies them into different traces (tests/test_plant_portable.py).
scipy's ``expm`` calls BLAS too, so only the tests use it, to check the flow matrices.

Every product here forms ``sum_k a[i, k] b[k, j]`` from k = 0 up, starting at +0.0, with
one rounded multiply and one rounded add at a time: plain IEEE arithmetic, the same bits
on every CPU and under every ``NPY_DISABLE_CPU_FEATURES``.

- Precomputed matrices (:func:`matmul`): elementwise products, then ``np.add.accumulate``
  along k, which is sequential by definition.
- The per-step products (:func:`matvec`, :func:`matvec_into`, :func:`vecmat`), which must
  cost about what BLAS does: numpy's ``matmul`` of a matrix with a vector runs its own
  loop, in exactly that order, when the matrix has neither unit row nor unit column stride
  (BLAS cannot take it; numpy 2.4 copies such operands to BLAS for a matrix-matrix product,
  not for a matrix-vector one). :func:`fixed` lays a matrix out that way (every other
  column of a buffer twice as wide); a result used again as a matrix (``p @ W``) is
  written into a :func:`strided_vector`, so that ``W`` cannot go to BLAS either. Whether
  this numpy still sums so is probed once at import on inputs whose sum changes with the
  order or with FMA (:func:`sums_in_order`); if not, loops of elementwise products give
  the same bits, slower.

A matrix-vector product of a one-row matrix is a dot, which numpy gives to BLAS even
strided: :func:`fixed` refuses it. Another architecture's numpy may contract the loop to
FMA (then its CPUs agree among themselves, not with x86-64).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from itertools import accumulate, repeat
from operator import mul

import numpy as np

Product = Callable[[np.ndarray, np.ndarray], np.ndarray]
ProductInto = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def fixed(a: np.ndarray) -> np.ndarray:
    """A copy of matrix ``a`` that numpy's matrix-vector ``matmul`` sums in order."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or min(a.shape) < 2:
        raise ValueError(f"fixed-order products need a matrix of at least 2 x 2, got {a.shape}")
    rows, cols = a.shape
    view = np.zeros((rows, 2 * cols))[:, ::2]
    view[...] = a
    return view


def strided_vector(size: int) -> np.ndarray:
    """A vector of stride 2 items: a reshaped slice of it is a matrix numpy cannot hand
    to BLAS (an operand of :func:`vecmat`), and :func:`matvec_into` can fill it."""
    return np.empty(2 * size)[::2]


def _matvec_into_numpy(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> np.ndarray:
    return np.matmul(a, x, out=out)


def _matvec_loop(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    acc = np.zeros(a.shape[0])
    for k, xk in enumerate(x.tolist()):
        acc = acc + a[:, k] * xk
    return acc


def _matvec_into_loop(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> np.ndarray:
    out[...] = _matvec_loop(a, x)
    return out


def _vecmat_loop(x: np.ndarray, a: np.ndarray) -> np.ndarray:
    acc = np.zeros(a.shape[1])
    for k, xk in enumerate(x.tolist()):
        acc = acc + a[k] * xk
    return acc


def sequential(a: list[list[float]], x: list[float]) -> list[float]:
    """The reference: each ``sum_k a[i][k] x[k]`` in Python floats, from k = 0 up."""
    out = []
    for row in a:
        acc = 0.0
        for u, v in zip(row, x, strict=True):
            acc += u * v
        out.append(acc)
    return out


def _probe() -> tuple[np.ndarray, np.ndarray]:
    """A matrix and vector whose products change with the summation order or with FMA:
    row 0 adds 2^-53 fourteen times to 1 (in order: 1 each time; pairwise, blocked or
    reversed: more), row 1 is -1 + (1 + 2^-27)(1 - 2^-27) (rounded product then sum: 0;
    FMA: -2^-54)."""
    cols = 16
    x = np.ones(cols)
    x[1] = 1.0 - 2.0**-27
    a = np.zeros((2, cols))
    a[0, 0] = 1.0
    a[0, 2:] = 2.0**-53
    a[1, 0] = -1.0
    a[1, 1] = 1.0 + 2.0**-27
    return a, x


def sums_in_order(
    matvec: Product = operator.matmul,
    matvec_into: ProductInto = _matvec_into_numpy,
    vecmat: Product = operator.matmul,
) -> bool:
    """Whether these products of :func:`fixed` operands give :func:`sequential`'s bits."""
    a, x = _probe()
    want = sequential(a.tolist(), x.tolist())
    into = matvec_into(fixed(a), x, strided_vector(a.shape[0]))
    got = [matvec(fixed(a), x).tolist(), into.tolist()]
    strided = strided_vector(a.size)  # a.T, laid out as matvec_into leaves a result
    strided[...] = a.T.ravel()
    got.append(vecmat(x, strided.reshape(a.shape[1], a.shape[0])).tolist())
    return all(g == want for g in got)


#: numpy's own loop sums in order (probed at import); else the elementwise loop
SEQUENTIAL_NUMPY = sums_in_order()

#: ``a @ x`` for a :func:`fixed` ``a`` (at least 2 rows), summed from k = 0 up
matvec: Product = operator.matmul if SEQUENTIAL_NUMPY else _matvec_loop
#: the same into ``out``, a :func:`strided_vector` (so that its slices are vecmat operands)
matvec_into: ProductInto = _matvec_into_numpy if SEQUENTIAL_NUMPY else _matvec_into_loop
#: ``x @ a`` for ``a`` :func:`fixed` or a reshaped slice of a :func:`strided_vector`
vecmat: Product = operator.matmul if SEQUENTIAL_NUMPY else _vecmat_loop


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` of two matrices (or stacks of them), each entry summed from k = 0 up
    (precomputation)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim < 2 or b.ndim < 2 or a.shape[-1] != b.shape[-2]:
        raise ValueError(f"matmul needs (m, k) and (k, n) matrices, got {a.shape} {b.shape}")
    # accumulate is sequential by definition; + 0.0 turns a sum of signed zeros into the
    # +0.0 that a sum started at +0.0 gives
    terms = a[..., :, :, None] * b[..., None, :, :]
    return np.add.accumulate(terms, axis=-2)[..., -1, :] + 0.0


def dot(row: np.ndarray, x: np.ndarray) -> float:
    """``row . x`` rounded once (math.fsum of the rounded products): no BLAS, no order."""
    return math.fsum(map(mul, row.tolist(), x.tolist()))


def powers(x: float, order: int) -> list[float]:
    """[1, x, x^2, ..., x^order] by repeated multiplication (``x ** j`` calls libm's pow,
    whose last bit may depend on the CPU's FMA)."""
    return list(accumulate(repeat(x, order), mul, initial=1.0))


def polynomial(coefficients: list[np.ndarray], x: float) -> np.ndarray:
    """``sum_j coefficients[j] x^j``, elementwise, highest order first (fixed order)."""
    p = powers(x, len(coefficients) - 1)
    acc = coefficients[-1] * p[-1]
    for c, xj in zip(reversed(coefficients[:-1]), reversed(p[:-1]), strict=True):
        acc = acc + c * xj
    return acc
