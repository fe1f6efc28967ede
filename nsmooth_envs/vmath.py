"""sin, cos and exp as plain arithmetic, so that loops over envs calling them vectorize.

numba has no vector math library here (no SVML), and one libm call in a loop body keeps LLVM
from vectorizing that loop; these functions have no calls and no branches (selects are written
as arithmetic), so the same source runs on scalars inside the compiled lane loops, on numpy
arrays, and interpreted (``NUMBA_DISABLE_JIT=1``), with bitwise the same results in each.

* :func:`vsincos`: Cody–Waite reduction by π/2 (exact for |x| < 2**20 · π/2) and fdlibm's
  minimax kernels on [−π/4, π/4]; within a few ulp of libm (tests/test_physics.py).
* :func:`vtanh`: an odd Taylor polynomial below |x| = 1/8, ``(1 − e) / (1 + e)`` with
  ``e = exp(−2|x|)`` above; within a few ulp of libm.
* :func:`vexp`: ``2**k · exp(r)``, ``k = round(x / ln 2)``, a degree-13 Taylor polynomial on
  ``|r| ≤ ln 2 / 2`` and ``2**k`` exact (:func:`pow2`); within a few ulp of libm on the normal
  range.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, overload

from .compiled import jit_inline

__all__ = ["vsincos", "vexp", "vexp_floored", "vtanh", "pow2", "EXP_FLOOR"]

# exp(-50) ~ 2e-22 is zero next to anything it is added to, and below it numpy's exp is ~17x
# slower (underflow): the one floor every caller clamps its argument at (docs/model.md#nonsmooth).
EXP_FLOOR = -50.0

# x + 1.5 · 2**52 − 1.5 · 2**52 rounds x to the nearest integer (|x| < 2**51), without a call.
_ROUND = 6755399441055744.0
_TWO_OVER_PI = 6.36619772367581382433e-01
# π/2 in three parts (fdlibm's pio2_1, pio2_2, pio2_2t): k · _PIO2_1 is exact for |k| < 2**20
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624879595063154e-21
# fdlibm __kernel_sin / __kernel_cos coefficients
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11

_INV_LN2 = 1.44269504088896338700e00
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10  # fdlibm ln2_hi, ln2_lo
_EXP_MIN, _EXP_MAX = -708.0, 709.0  # results stay normal doubles


@jit_inline
def vsincos(x):
    """``(sin x, cos x)`` for a float or an array of floats."""
    k = (x * _TWO_OVER_PI + _ROUND) - _ROUND
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    # quadrant n = k mod 4 taken in {-2, ..., 2}: (sin, cos) = (s, c), (c, -s), (-s, -c), (-c, s)
    n = k - 4.0 * ((k * 0.25 + _ROUND) - _ROUND)
    odd = np.abs(n) == 1.0
    sin_magnitude = odd * c + (1.0 - odd) * s
    cos_magnitude = odd * s + (1.0 - odd) * c
    sin_sign = 1.0 - 2.0 * ((n < 0.0) | (n > 1.5))
    cos_sign = 1.0 - 2.0 * ((n > 0.5) | (n < -1.5))
    return sin_sign * sin_magnitude, cos_sign * cos_magnitude


def pow2(k):
    """``2**k`` for integer-valued ``k`` in [−1022, 1023], exactly (float or array).

    Interpreted: the product of one power of two per binary digit of ``|k|``. Compiled
    (:func:`_pow2_compiled`): the exponent bits ``k + 1023`` put in place with integer
    arithmetic on the float's bits, which vectorizes in a loop over envs (a table look-up
    would be a gather, 15 % slower in :func:`vexp`). Both are exact, so they agree bitwise.
    """
    k = np.asarray(k, dtype=np.float64)
    j, scale = np.abs(k), np.ones_like(k)
    for bit in range(9, -1, -1):
        has = j >= 2.0**bit
        scale = scale * np.where(has, 2.0 ** (2**bit), 1.0)
        j = j - has * 2.0**bit
    out = np.where(k >= 0.0, scale, 1.0 / scale)
    return out if out.ndim else float(out)


@intrinsic
def _bits_as_float(typingctx, bits):
    """The float64 whose IEEE-754 bits are the int64 ``bits`` (an LLVM bitcast)."""
    if not isinstance(bits, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE-754 bits of the float64 ``x`` as an int64 (an LLVM bitcast)."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


# k + 2**52 + 1023 holds the biased exponent k + 1023 in its low mantissa bits, exactly, for
# integer k in [-1022, 1023]: no float-to-int conversion (undefined for NaN), no branch
_BIASED = 4503599627371519.0  # 2**52 + 1023
_BIASED_BITS = 0x4330000000000000  # the bits of 2**52


@jit_inline
def _pow2_bits(k):
    return _bits_as_float((_float_bits(k + _BIASED) - _BIASED_BITS) << 52)


@overload(pow2, inline="always")
def _pow2_compiled(k):
    if isinstance(k, types.Float):
        return lambda k: _pow2_bits(k)
    if isinstance(k, types.Array):

        def elementwise(k):
            out = np.empty_like(k)
            for i in range(k.size):
                out.flat[i] = _pow2_bits(k.flat[i])
            return out

        return elementwise
    return None


@jit_inline
def vexp(x):
    """``exp(x)`` for a float or an array, clamped to [−708, 709] (normal results); NaN stays
    NaN."""
    xc = np.minimum(np.maximum(x, _EXP_MIN), _EXP_MAX)
    k = (xc * _INV_LN2 + _ROUND) - _ROUND
    r = (xc - k * _LN2_HI) - k * _LN2_LO
    p = 1.0 + r * (
        1.0
        + r
        * (
            1.0 / 2
            + r
            * (
                1.0 / 6
                + r
                * (
                    1.0 / 24
                    + r
                    * (
                        1.0 / 120
                        + r
                        * (
                            1.0 / 720
                            + r
                            * (
                                1.0 / 5040
                                + r
                                * (
                                    1.0 / 40320
                                    + r
                                    * (
                                        1.0 / 362880
                                        + r
                                        * (
                                            1.0 / 3628800
                                            + r * (1.0 / 39916800 + r * (1.0 / 479001600 + r / 6227020800.0))
                                        )
                                    )
                                )
                            )
                        )
                    )
                )
            )
        )
    )
    return p * pow2(k)


@jit_inline
def vtanh(x):
    """``tanh(x)`` for a float or an array of floats; NaN stays NaN."""
    z = x * x
    small = x * (
        1.0
        + z
        * (
            -1.0 / 3
            + z
            * (
                2.0 / 15
                + z
                * (
                    -17.0 / 315
                    + z
                    * (
                        62.0 / 2835
                        + z * (-1382.0 / 155925 + z * (21844.0 / 6081075 + z * (-929569.0 / 638512875)))
                    )
                )
            )
        )
    )
    e = vexp(-2.0 * np.abs(x))
    big = (1.0 - 2.0 * (x < 0.0)) * ((1.0 - e) / (1.0 + e))
    use_small = np.abs(x) < 0.125
    return use_small * small + (1.0 - use_small) * big


@jit_inline
def vexp_floored(x):
    """:func:`vexp` of ``max(x, EXP_FLOOR)`` (exp of a Gaussian's exponent, where below the floor
    the result is zero for every purpose)."""
    return vexp(np.maximum(x, EXP_FLOOR))
