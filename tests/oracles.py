"""Independent reference solutions used by the tests and the benchmark.

``piecewise_cubic_laplace`` solves the Laplacian editing problem with
uniform weights in a way that shares nothing with the library's solver:
the optimum's displacement is a cubic polynomial in the sample index on
every stretch between consecutive constrained samples (the optimality
conditions are a discrete biharmonic equation), so the problem reduces to
a small least-squares problem in the polynomial coefficients. Every entry
of that small system is computed analytically (second differences of a
cubic are exact second derivatives; differences across a knot are
expanded), so no entry suffers the cancellation that limits solvers working
on the n samples directly. Its accuracy is close to machine precision at
any n, which makes it the "exact" reference.

``dense_laplace`` is the textbook dense least-squares solve (SVD), for
small n.
"""

from __future__ import annotations

import numpy as np


def dense_laplace(points, indices, targets, *, hard=True, omega=1.0, ends="keep",
                  weights=None, laplacian=None):
    """Dense least-squares solution of eq 14 (small n only).

    ``laplacian`` is the dense ``(n, n)`` matrix ``L``; when omitted the
    uniform-weight Laplacian of eq 3 is built here.
    """
    points = np.asarray(points, dtype=float)
    n, d = points.shape
    indices = np.asarray(indices)
    targets = np.asarray(targets, dtype=float)
    if laplacian is None:
        L = np.eye(n)
        for i in range(1, n - 1):
            L[i, i - 1] = L[i, i + 1] = -0.5
        if n > 1:
            L[0, 1] = -1.0
            L[n - 1, n - 2] = -1.0
    else:
        L = np.asarray(laplacian, dtype=float)
    if ends == "free":
        L = L[1:-1]
    delta = L @ points
    if hard:
        free = np.setdiff1d(np.arange(n), indices)
        out = points.copy()
        out[indices] = targets
        if free.size:
            rhs = delta - L[:, indices] @ targets
            out[free] = np.linalg.lstsq(L[:, free], rhs, rcond=None)[0]
        return out
    w = np.ones(len(indices)) if weights is None else np.asarray(weights, dtype=float)
    S = np.zeros((len(indices), n))
    S[np.arange(len(indices)), indices] = omega * w
    A = np.vstack([L, S])
    B = np.vstack([delta, (omega * w)[:, None] * targets])
    return np.linalg.lstsq(A, B, rcond=None)[0]


def piecewise_cubic_laplace(points, indices, targets, *, ends="keep", hard=True, omega=1.0,
                            weights=None):
    """Uniform-weight Laplacian edit via the cubic structure of the optimum.

    Parameters
    ----------
    points : array-like, shape (n, d)
    indices : array-like of int, shape (k,), sorted, unique
    targets : array-like, shape (k, d)
    ends : {"keep", "free"}
    hard : bool
        Hard constraints; otherwise soft rows ``omega * w_c * (p_c - c)`` and
        the knot values become unknowns.
    omega, weights : soft-constraint weights

    Returns
    -------
    ndarray, shape (n, d)
    """
    points = np.asarray(points, dtype=float)
    n, d = points.shape
    knots = np.asarray(indices, dtype=np.int64)
    wanted = np.asarray(targets, dtype=float) - points[knots]
    k = len(knots)
    A, knot_rhs, columns = _cubic_system(n, knots, ends)
    # The rows are linear in the knot shifts V: L D = A theta + M V.
    M = np.column_stack([knot_rhs(np.eye(k)[:, [a]])[:, 0] for a in range(k)])
    if hard:
        shifts = wanted
        theta = _scaled_lstsq(A, -M @ shifts)
    else:
        # For given knot shifts V the best coefficients are theta = Z V; what
        # remains is a small problem in V alone: min ||R V||^2 + ||w (V - wanted)||^2.
        w = omega * (np.ones(k) if weights is None else np.asarray(weights, dtype=float))
        Z = _scaled_lstsq(A, -M)
        R = A @ Z + M
        stacked = np.vstack([R, np.diag(w)])
        rhs = np.vstack([np.zeros((R.shape[0], d)), w[:, None] * wanted])
        shifts = _scaled_lstsq(stacked, rhs)
        theta = Z @ shifts
    return points + _evaluate(n, knots, shifts, columns, theta)


def _scaled_lstsq(A, B):
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0] = 1.0
    return np.linalg.lstsq(A / norms, B, rcond=None)[0] / norms[:, None]


def _cubic_system(n, knots, ends):
    """The rows of L applied to the cubic basis, and a function for knot shifts."""
    k = len(knots)
    # Parameters: for each interior stretch (knots a, a+1) two coefficients of
    # u (1 - u) (b0 + b1 (2u - 1)); for the head and tail stretches three
    # coefficients of v, v^2, v^3 (v = distance from the knot / length).
    columns = []  # list of (kind, stretch, power)
    for a in range(k - 1):
        if knots[a + 1] - knots[a] >= 2:
            columns += [("mid", a, 0), ("mid", a, 1)]
    if knots[0] > 0:
        columns += [("head", 0, p) for p in (1, 2, 3)]
    if knots[-1] < n - 1:
        columns += [("tail", 0, p) for p in (1, 2, 3)]
    rows = np.arange(n) if ends == "keep" else np.arange(1, n - 1)
    A = np.zeros((len(rows), len(columns)))
    rpos = np.full(n, -1)
    rpos[rows] = np.arange(len(rows))

    # Linear interpolation of knot shifts inside interior stretches has zero
    # second difference; only rows at knots and endpoints see knot values.
    def add_row(i, column, value):
        if rpos[i] >= 0:
            A[rpos[i], column] += value

    for c, (kind, a, p) in enumerate(columns):
        if kind == "mid":
            s0, s1 = knots[a], knots[a + 1]
            g = s1 - s0
            i = np.arange(s0 + 1, s1)
            u = (i - s0) / g
            h = 1.0 / g
            # phi(u) = u(1-u) for p = 0, u(1-u)(2u-1) = -2u^3 + 3u^2 - u for p = 1.
            second = -2.0 * np.ones_like(u) if p == 0 else -12.0 * u + 6.0
            # Interior rows: -(1/2) * h^2 * phi''(u) (exact for cubics).
            for ii, val in zip(i, -0.5 * h * h * second, strict=True):
                add_row(ii, c, val)
            # Knot rows: -(1/2) * (phi(h) - phi(0)) at s0, (phi(1-h) - phi(1)) at s1.
            if p == 0:
                near0 = h * (1 - h)
                near1 = (1 - h) * h
            else:
                near0 = h * (1 - h) * (2 * h - 1)
                near1 = (1 - h) * h * (1 - 2 * h)
            _knot_row(add_row, s0, n, c, near0, ends)
            _knot_row(add_row, s1, n, c, near1, ends)
        else:
            if kind == "head":
                s, g, sign = knots[0], knots[0], -1
            else:
                s, g, sign = knots[-1], n - 1 - knots[-1], 1
            h = 1.0 / g
            i = np.arange(1, g)  # distance from the knot, interior of the stretch
            v = i / g
            second = p * (p - 1) * v ** (p - 2) if p >= 2 else np.zeros_like(v)
            for dist, val in zip(i, -0.5 * h * h * second, strict=True):
                add_row(s + sign * dist, c, val)
            # Row at the knot sees phi(h) - phi(0) = h^p.
            _knot_row(add_row, s, n, c, h**p, ends)
            # Row at the path end (distance g): phi(1) - phi(1 - h), endpoint row
            # of eq 3 is D_end - D_neighbour.
            end = s + sign * g
            diff = 1.0 - (1.0 - h) ** p if p > 1 else h
            if p == 3:
                diff = 3 * h - 3 * h * h + h**3
            elif p == 2:
                diff = 2 * h - h * h
            add_row(end, c, diff)
    def knot_rhs(shifts):
        d = shifts.shape[1]
        B = np.zeros((len(rows), d))

        def add_rhs(i, vector):
            if rpos[i] >= 0:
                B[rpos[i]] += vector

        for a in range(k):
            s = knots[a]
            left = shifts[a - 1] if a > 0 else None
            right = shifts[a + 1] if a < k - 1 else None
            gl = s - knots[a - 1] if a > 0 else None
            gr = knots[a + 1] - s if a < k - 1 else None
            # One-sided differences at the knot s: D_{s+1} - D_s and D_{s-1} - D_s.
            dr = (right - shifts[a]) / gr if right is not None else np.zeros(d)
            dl = (left - shifts[a]) / gl if left is not None else np.zeros(d)
            if 0 < s < n - 1:
                add_rhs(s, -0.5 * (dl + dr))
            elif s == 0 and n > 1:
                add_rhs(s, -dr)  # D_0 - D_1
            elif s == n - 1 and n > 1:
                add_rhs(s, -dl)  # D_{n-1} - D_{n-2}
        return B

    return A, knot_rhs, columns


def _evaluate(n, knots, shifts, columns, theta):
    """The displacement at every sample from knot shifts and coefficients."""
    k = len(knots)
    d = shifts.shape[1]
    out = np.empty((n, d))
    for a in range(k - 1):
        s0, s1 = knots[a], knots[a + 1]
        u = (np.arange(s0, s1 + 1) - s0) / (s1 - s0)
        out[s0:s1 + 1] = shifts[a] * (1 - u)[:, None] + shifts[a + 1] * u[:, None]
    out[knots] = shifts
    for c, (kind, a, p) in enumerate(columns):
        if kind == "mid":
            s0, s1 = knots[a], knots[a + 1]
            u = (np.arange(s0 + 1, s1) - s0) / (s1 - s0)
            phi = u * (1 - u) if p == 0 else u * (1 - u) * (2 * u - 1)
            out[s0 + 1:s1] += phi[:, None] * theta[c]
        elif kind == "head":
            g = knots[0]
            i = np.arange(0, g)
            v = (g - i) / g
            if p == 1:
                out[:g] = shifts[0]
            out[:g] += (v**p)[:, None] * theta[c]
        else:
            s, g = knots[-1], n - 1 - knots[-1]
            i = np.arange(s + 1, n)
            v = (i - s) / g
            if p == 1:
                out[s + 1:] = shifts[-1]
            out[s + 1:] += (v**p)[:, None] * theta[c]
    return out


def _knot_row(add_row, s, n, column, near, ends):
    """Add a stretch polynomial's one-sided difference ``near`` to row ``s``."""
    if 0 < s < n - 1:
        add_row(s, column, -0.5 * near)
    else:
        # Endpoint row: D_0 - D_1 = -(D_1 - D_0); D_{n-1} - D_{n-2} = -(D_{n-2} - D_{n-1}).
        add_row(s, column, -near)
