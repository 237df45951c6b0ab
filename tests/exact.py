"""Exact rational reference for uniform-weight Laplacian editing (eq 14), any n.

Independent of the library's closed form (which solves moment equations for
the residual at the knots): here the displacement is parametrised directly
as polynomials in the sample index, in exact rational arithmetic
(:class:`fractions.Fraction`), and the least-squares objective is assembled
and minimised exactly:

* inner stretch between knots ``s_a < s_{a+1}`` (gap g):
  ``D(s_a + t) = V_a + (V_{a+1} - V_a) t / g + t (t - g) (e_a + f_a t)``;
* before the first / after the last knot, by distance m from it:
  ``D = V + h_1 m + h_2 m^2 + h_3 m^3``;

with fewer coefficients where a stretch has fewer free samples (so the
parametrisation stays one to one). That the optimum has this form is the
only fact used (the optimality conditions are a discrete biharmonic
equation). Rows of ``L D`` strictly inside a stretch are exact polynomials
in the index, summed in closed form; the O(k) rows at knots and path ends
are expanded. Exact arithmetic means the conditioning of the normal
equations does not matter, so the result is exact at any n (cost O(k^3),
independent of n).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np


def _power_sums(g: int) -> tuple[int, int, int]:
    """sum_{t=1}^{g-1} t^p for p = 0, 1, 2."""
    m = g - 1
    return m, m * (m + 1) // 2, m * (m + 1) * (2 * m + 1) // 6


class ExactLaplace:
    """The exact optimum; :meth:`at` gives the displacement at chosen samples.

    Parameters
    ----------
    n : int
    indices : sequence of int, unique
    shifts : array-like, shape (k, d)
        Targets minus reference at the constrained samples.
    hard : bool
    penalties : sequence of float, shape (k,)
        Soft weights ``omega * w_a`` (soft mode).
    ends : {"keep", "free"}
    """

    def __init__(self, n, indices, shifts, *, hard=True, penalties=None, ends="keep"):
        order = np.argsort(indices)
        self.knots = [int(i) for i in np.asarray(indices)[order]]
        shifts = np.asarray(shifts, dtype=float)[order]
        self.n, self.d, self.ends = n, shifts.shape[1], ends
        k = len(self.knots)
        self.k = k
        # Unknown layout: V_0..V_{k-1}, then per-stretch coefficients.
        self.pieces = []  # (kind, a, first column, number of coefficients)
        col = k
        for a in range(k - 1):
            c = min(2, self.knots[a + 1] - self.knots[a] - 1)
            self.pieces.append(("mid", a, col, c))
            col += c
        head, tail = self.knots[0], n - 1 - self.knots[-1]
        self.head = ("head", 0, col, min(3, head))
        col += self.head[3]
        self.tail = ("tail", k - 1, col, min(3, tail))
        col += self.tail[3]
        size = col
        G = [[Fraction(0)] * size for _ in range(size)]

        def add(form, weight=Fraction(1)):
            items = [(j, v) for j, v in form.items() if v]
            for j, vj in items:
                row = G[j]
                for m, vm in items:
                    row[m] += weight * vj * vm

        # Polynomial rows inside stretches: closed-form sums.
        for _, a, c0, c in self.pieces:
            g = self.knots[a + 1] - self.knots[a]
            if c == 0 or g - 1 < 1:
                continue
            # row = -e - f (3t - g), t = 1..g-1.
            s0, s1, s2 = _power_sums(g)
            q0, q1 = Fraction(s0), Fraction(3 * s1 - g * s0)
            q2 = Fraction(9 * s2 - 6 * g * s1 + g * g * s0)
            G[c0][c0] += q0
            if c == 2:
                G[c0][c0 + 1] += q1
                G[c0 + 1][c0] += q1
                G[c0 + 1][c0 + 1] += q2
        for _, _, c0, c in (self.head, self.tail):
            g = head if c0 == self.head[2] and c == self.head[3] else tail
            if c < 2 or g - 1 < 1:
                continue
            # row = -h2 - 3 h3 m, m = 1..g-1.
            s0, s1, s2 = _power_sums(g)
            G[c0 + 1][c0 + 1] += s0
            if c == 3:
                G[c0 + 1][c0 + 2] += 3 * s1
                G[c0 + 2][c0 + 1] += 3 * s1
                G[c0 + 2][c0 + 2] += 9 * s2
        # Rows at knots and at the path ends, expanded.
        special = set(self.knots) | {0, n - 1}
        for i in special:
            form = self._row(i)
            if form is not None:
                add(form)
        self.size = size
        self.G = G
        if hard:
            self.values = [[Fraction(float(x)) for x in row] for row in shifts]
            free = list(range(k, size))
            rhs = [[-sum(G[j][a] * self.values[a][c] for a in range(k)) for c in range(self.d)]
                   for j in free]
            sub = [[G[j][m] for m in free] for j in free]
            sol = _solve(sub, rhs)
            self.theta = [list(v) for v in self.values] + sol
        else:
            w2 = [Fraction(float(p)) ** 2 for p in np.asarray(penalties, float)[order]]
            rhs = [[Fraction(0)] * self.d for _ in range(size)]
            for a in range(k):
                G[a][a] += w2[a]
                for c in range(self.d):
                    rhs[a][c] = w2[a] * Fraction(float(shifts[a, c]))
            self.theta = _solve(G, rhs)

    # ---------------------------------------------------------- parametrisation

    def _piece(self, i):
        knots, n = self.knots, self.n
        if i < knots[0]:
            return self.head, knots[0] - i
        if i > knots[-1]:
            return self.tail, i - knots[-1]
        a = int(np.searchsorted(knots, i, side="right")) - 1
        if a == len(knots) - 1:
            a -= 1
        return self.pieces[a], i - knots[a] if n else 0

    def _form(self, i):
        """D_i as {unknown: coefficient}."""
        if i in self._knot_pos:
            return {self._knot_pos[i]: Fraction(1)}
        (kind, a, c0, c), t = self._piece(i)
        if kind == "mid":
            g = self.knots[a + 1] - self.knots[a]
            form = {a: Fraction(g - t, g), a + 1: Fraction(t, g)}
            base = Fraction(t * (t - g))
            if c >= 1:
                form[c0] = base
            if c == 2:
                form[c0 + 1] = base * t
            return form
        form = {a: Fraction(1)}
        for p in range(c):
            form[c0 + p] = Fraction(t ** (p + 1))
        return form

    @property
    def _knot_pos(self):
        return {s: a for a, s in enumerate(self.knots)}

    def _row(self, i):
        n = self.n
        if self.ends == "free" and n > 2 and i in (0, n - 1):
            return None
        if i == 0:
            parts = [(0, 1), (1, -1)]
        elif i == n - 1:
            parts = [(n - 1, 1), (n - 2, -1)]
        else:
            parts = [(i, 1), (i - 1, Fraction(-1, 2)), (i + 1, Fraction(-1, 2))]
        form: dict[int, Fraction] = {}
        for j, w in parts:
            for key, v in self._form(j).items():
                form[key] = form.get(key, Fraction(0)) + w * v
        return form

    def at(self, samples) -> np.ndarray:
        """The displacement at ``samples`` (m,), rounded to float, shape (m, d)."""
        out = np.empty((len(samples), self.d))
        for r, i in enumerate(samples):
            form = self._form(int(i))
            for c in range(self.d):
                out[r, c] = float(sum(v * self.theta[j][c] for j, v in form.items()))
        return out


def _solve(A, B):
    """Exact Gaussian elimination: A (m, m) Fractions, B (m, d); returns X (m, d)."""
    m = len(A)
    M = [list(A[i]) + list(B[i]) for i in range(m)]
    for col in range(m):
        pivot = next(r for r in range(col, m) if M[r][col] != 0)
        M[col], M[pivot] = M[pivot], M[col]
        p = M[col][col]
        row = [v / p for v in M[col]]
        M[col] = row
        for r in range(m):
            if r != col and M[r][col] != 0:
                f = M[r][col]
                M[r] = [x - f * y for x, y in zip(M[r], row, strict=True)]
    return [M[i][m:] for i in range(m)]


def exact_laplace(points, indices, targets, *, hard=True, omega=1.0, constraint_weights=None,
                  ends="keep", samples=None):
    """Exact ``P'`` at ``samples`` (default: all), uniform weights.

    Returns
    -------
    samples : ndarray of int, shape (m,)
    values : ndarray, shape (m, d)
        ``P'`` at those samples (the exact optimum rounded once to float).
    """
    points = np.asarray(points, dtype=float)
    n = len(points)
    indices = np.asarray(indices)
    shifts = np.asarray(targets, dtype=float) - points[indices]
    w = np.ones(len(indices)) if constraint_weights is None else np.asarray(constraint_weights)
    solver = ExactLaplace(n, indices, shifts, hard=hard, penalties=None if hard else omega * w,
                          ends=ends)
    samples = np.arange(n) if samples is None else np.asarray(samples)
    # Add the reference exactly before rounding: P' = P + D.
    out = np.empty((len(samples), points.shape[1]))
    for r, i in enumerate(samples):
        form = solver._form(int(i))
        for c in range(points.shape[1]):
            exact = sum(v * solver.theta[j][c] for j, v in form.items())
            out[r, c] = float(Fraction(float(points[i, c])) + exact)
    return samples, out
