"""Polynomial arithmetic that works on floats and casadi expressions alike.

A polynomial is a list of coefficients in ascending powers, ``p[k]`` the
coefficient of ``x**k``. Only ``+``, ``-`` and ``*`` are used on the
coefficients, so the same code builds numeric polynomials (floats) for the
analysis and symbolic ones (casadi ``SX``) for the optimiser: one source of
truth for the controller and the loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = [
    "padd",
    "psub",
    "pmul",
    "pscale",
    "ppow",
    "degree",
    "mobius",
    "routh_column",
]

Poly = list[Any]


def padd(p: Sequence, q: Sequence) -> Poly:
    """Sum of two polynomials."""
    n = max(len(p), len(q))
    return [(p[k] if k < len(p) else 0) + (q[k] if k < len(q) else 0) for k in range(n)]


def psub(p: Sequence, q: Sequence) -> Poly:
    """Difference ``p - q`` of two polynomials."""
    return padd(p, pscale(q, -1.0))


def pscale(p: Sequence, c: Any) -> Poly:
    """Polynomial ``c * p`` for a scalar ``c``."""
    return [c * pk for pk in p]


def pmul(p: Sequence, q: Sequence) -> Poly:
    """Product of two polynomials (a convolution of coefficients)."""
    out: Poly = [0] * (len(p) + len(q) - 1)
    for i, pi in enumerate(p):
        for j, qj in enumerate(q):
            out[i + j] = out[i + j] + pi * qj
    return out


def ppow(p: Sequence, n: int) -> Poly:
    """Polynomial ``p**n`` for an integer ``n >= 0``."""
    out: Poly = [1.0]
    for _ in range(n):
        out = pmul(out, p)
    return out


def degree(p: Sequence) -> int:
    """Formal degree (length minus one); zero coefficients are kept."""
    return len(p) - 1


def mobius(p: Sequence, a: float, b: float, c: float, d: float, n: int | None = None) -> Poly:
    """Substitute ``y = (a*x + b)/(c*x + d)`` into ``p(y)``, cleared of fractions.

    Returns ``(c*x + d)**n * p((a*x + b)/(c*x + d))`` as a polynomial in x.
    Numerator and denominator of a rational function must be substituted with
    the same ``n`` (at least the larger degree) for their ratio to be kept;
    Tustin, backward Euler and the bilinear map to the w-plane are all of this
    form.

    Parameters
    ----------
    p : sequence
        Coefficients of p(y), ascending.
    a, b, c, d : float
        The Moebius map, numeric.
    n : int, optional
        Power of the cleared denominator; default ``degree(p)``.
    """
    n = degree(p) if n is None else n
    if n < degree(p):
        raise ValueError(f"mobius: n={n} is below the degree {degree(p)} of the polynomial")
    out: Poly = [0] * (n + 1)
    num, den = [b, a], [d, c]
    for k, pk in enumerate(p):
        term = pscale(pmul(ppow(num, k), ppow(den, n - k)), pk)
        out = padd(out, term)
    return out


def routh_column(p: Sequence) -> Poly:
    """First column of the Routh array of ``p`` (ascending coefficients).

    All entries are positive exactly when every root of ``p`` has a negative
    real part and the leading coefficient is positive (Routh-Hurwitz). Works
    on casadi expressions; entries after a zero pivot are undefined, so use it
    as a constraint only where the pivots stay away from zero.
    """
    desc = list(reversed(list(p)))
    rows = [desc[0::2], desc[1::2]]
    width = len(rows[0])
    rows = [r + [0] * (width - len(r)) for r in rows]
    column = [rows[0][0], rows[1][0]]
    for _ in range(len(desc) - 2):
        upper, lower = rows[-2], rows[-1]
        pivot = lower[0]
        new = [(pivot * upper[j + 1] - upper[0] * lower[j + 1]) / pivot for j in range(width - 1)] + [0]
        rows.append(new)
        column.append(new[0])
    return column
