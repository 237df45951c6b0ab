"""Where the obstacle loop linearises next: a Newton (SQP) step on the contacts.

The obstacle loop's map "linearise at ``z``, solve the QP" ignores the
obstacles' curvature, so its fixed point is reached only linearly. Near it,
the contacts are known: the last QP's working rows, each a sample or a
segment's inner point on one obstacle (or a tolerance ball's sample on its
sphere, or a linear convex row), with its multiplier ``y_k``. One step of
sequential quadratic programming from the QP's solution ``x`` with those
rows held, each contact linearised at ``x`` and the Lagrangian's Hessian
``H - sum_k y_k grad^2 phi_k`` (``phi_k`` the contact's distance less the
clearance; its Hessian spans the contact's one or two samples), lands
quadratically near the fixed point. Everything but ``H`` lives on the
contacts' samples ``S``: with ``K`` the inverse Hessian's block there (the
Green's columns the QP solve kept), the step is a dense system of
``|S| d + |W|`` unknowns, and the whole path follows from one product
with the Green's columns (:func:`predict`).

The point is only where the obstacles are linearised next (as the
Anderson-accelerated point of :mod:`laptraj.solvers.obstacles` is): every
iterate the loop keeps is still the solution of a QP with valid
half-spaces, and its convergence test is unchanged.

Curvature of the signed distance ``D`` at a point ``q`` outside an
obstacle (nearest point ``q*``, unit normal ``n``): ``(P - n n^T) / rho``
with ``P`` the identity and ``rho = |q - c|`` for a sphere, and ``P`` the
axes on which ``q`` lies outside the box and ``rho = D`` for a box (0 on a
face). A segment's distance ``min_t D((1 - t) p_i + t p_j)`` at an inner
``t`` has, by the implicit function theorem, the Hessian
``F_pp - F_pt F_pt^T / F_tt`` in ``(p_i, p_j)`` (:func:`_segment_hessian`).
"""

from __future__ import annotations

import numpy as np

from laptraj.solvers.active_set import solve_small

#: A segment's inner contact whose ``F_tt`` is below this fraction of ``|e|^2 / rho``
#: (the segment nearly parallel to a flat face) has no well-defined ``t``: no prediction.
FLAT = 1e-9
#: A box's edges and corners are rounded by the clearance: below this fraction of the box's
#: size they are sharp (a kink, no curvature to model), and a contact there has no prediction.
EDGE = 1e-3


def _curvature(field, q: np.ndarray, k: int, clearance: float):
    """``(D, n, grad^2 D)`` of obstacle ``k`` at the point ``q`` (d,), or None inside or on it,
    or off a box's edge or corner nearer than half the clearance or with no clearance to
    speak of (``EDGE``: a contact with the sharp edge itself, whose curvature ``1 / D`` has no
    bound)."""
    d = len(q)
    if field.sphere[k]:
        v = q - field.centre[k]
        rho = float(np.sqrt(v @ v))
        if rho <= field.radius[k]:
            return None
        n = v / rho
        return rho - float(field.radius[k]), n, (np.eye(d) - np.outer(n, n)) / rho
    lo, hi = field.lo[k], field.hi[k]
    v = q - np.minimum(np.maximum(q, lo), hi)
    dist = float(np.sqrt(v @ v))
    if dist <= 1e-12 * max(float(field.size[k]), 1e-300):
        return None
    outside = v != 0
    if int(outside.sum()) > 1 and (dist < 0.5 * clearance
                                   or clearance <= EDGE * float(field.size[k])):
        return None
    n = v / dist
    P = np.diag(outside.astype(float))
    return dist, n, (P - np.outer(n, n)) / dist


def _segment_hessian(t: float, e: np.ndarray, n: np.ndarray, hess: np.ndarray):
    """The Hessian (2d, 2d) in ``(p_i, p_j)`` of ``min_t D((1 - t) p_i + t p_j)`` at an inner
    ``t``; None where ``t`` is not well defined (``F_tt`` too small)."""
    d = len(e)
    he = hess @ e
    ftt = float(e @ he)
    scale = float(e @ e) * float(np.abs(hess).max(initial=0.0))
    if not ftt > FLAT * max(scale, 1e-300):
        return None
    fpt = np.concatenate([(1 - t) * he - n, t * he + n])
    w = np.array([1 - t, t])
    fpp = (np.outer(w, w)[:, None, :, None] * hess[None, :, None, :]).reshape(2 * d, 2 * d)
    return fpp + np.outer(fpt, fpt) / -ftt


class _Contacts:
    """The held rows of the Newton step, on the step ``u = P - base`` (full coordinates):
    each one's samples, gradient (one block of d per sample), right-hand side and the
    Lagrangian's curvature ``-y grad^2 phi`` on its samples (None: a linear row)."""

    def __init__(self, d: int):
        self.d = d
        self.samples: list[list[int]] = []
        self.grads: list[np.ndarray] = []
        self.rhs: list[float] = []
        self.inequality: list[bool] = []
        self.curv: list[np.ndarray | None] = []

    def row(self, samples, grad, rhs: float, inequality: bool = True) -> None:
        self.inequality.append(inequality)
        self.samples.append(list(samples))
        self.grads.append(np.asarray(grad, float))
        self.rhs.append(float(rhs))
        self.curv.append(None)

    def bend(self, block: np.ndarray) -> None:
        """The last row's curvature block (on its samples, in their order)."""
        self.curv[-1] = block


def _twins(merged: dict) -> None:
    """A segment's contact held with its end sample's on the same obstacle: one contact.

    Their rows are nearly dependent near that end (the segment's gradient is its end's
    there): held together, their multipliers come out large and of opposite signs. The
    segment's stays (its point may reach the end), with both multipliers.
    """
    samples = {(key[0], key[2]) for key, _ in merged.values() if key[1] == "sample"}
    for name in [name for name in merged if name[1] == "segment"]:
        key = merged[name][0]
        k, i, o = key[0], key[2], key[3]
        end = (k, o) if (k, o) in samples else (k, i) if (k, i) in samples else None
        if end is None:
            continue
        other = (end[0], "sample", end[1])
        merged[name][1] += merged[other][1]
        del merged[other]
        samples.discard(end)


def predict(qp, field, clearance: float, x: np.ndarray, halfspaces, obstacle_of, info,
            measured=None):
    """The Newton (SQP) point from ``x`` for the working rows of the QP's ``info``, or None.

    ``qp``: the problem's :class:`laptraj.solvers.active_laplace.LaplacianQP` (its factor,
    convex rows and balls); ``halfspaces`` the QP's half-spaces and ``obstacle_of`` the
    obstacle of each; ``info`` that solve's figures (its working rows and multipliers);
    ``measured``: the segments' ``(distance, nearest, t)`` at ``x`` by pair code (obstacle *
    (n - 1) + segment; infinite where not measured), when known (an open path).
    None where a contact is inside an obstacle, a ball's earlier tangent is held, a
    segment's contact point is undefined, or the step's system is singular.
    """
    work, y = info.get("working_rows"), info.get("working_y")
    if work is None or not len(work):
        return None
    n, d = x.shape
    base, factor = qp.base, qp.factor
    first = len(qp.convex.rhs)
    m = len(halfspaces.index)
    ux = (x - base)
    balls = {b.row: b for b in qp.balls}
    contacts = _Contacts(d)
    merged: dict[tuple, list] = {}
    pairs = []   # the working half-spaces: (multiplier, obstacle, sample, other sample)
    for w, yw in zip(np.asarray(work).tolist(), np.asarray(y, float).tolist(), strict=True):
        if w >= first + m:
            return None   # an earlier tangent of a ball (a cut)
        if w < first:
            ball = balls.get(w)
            if ball is None:   # a linear convex row, exact
                cols, vals = qp.convex.cols[w], qp.convex.vals[w]
                samples = sorted({int(c) // d for c, v in zip(cols, vals, strict=True) if v})
                grad = np.zeros(len(samples) * d)
                for c, v in zip(cols.tolist(), vals.tolist(), strict=True):
                    if v:
                        grad[samples.index(c // d) * d + c % d] += v
                contacts.row(samples, grad, float(qp.convex.rhs[w]), not qp.convex.equal[w])
                continue
            i = ball.index
            v = x[i] - (base[i] - ball.offset)
            rho = float(np.sqrt(v @ v))
            if rho == 0:
                return None
            normal = v / rho
            # r - |p_i - c| >= 0, linearised at x, held; its curvature -y grad^2 = y (I - nn^T)/rho
            contacts.row([i], -normal, (rho - ball.radius) - float(normal @ ux[i]))
            contacts.bend(max(yw, 0.0) * (np.eye(d) - np.outer(normal, normal)) / rho)
            continue
        j = w - first
        i = int(halfspaces.index[j])
        o = int(halfspaces.other[j]) if halfspaces.other is not None else i
        pairs.append((yw, int(obstacle_of[j]), i, o))
    segments = [a for a, (_, _, i, o) in enumerate(pairs) if o != i]
    if segments:   # each segment's nearest point at x (measured there, or now)
        ends = np.array([pairs[a][2:] for a in segments], np.intp)
        obs = np.array([pairs[a][1] for a in segments], np.intp)
        if measured is not None:
            dist, near, ts = measured(obs.astype(np.int64) * (len(x) - 1) + ends[:, 0])
            if not np.isfinite(dist).all():
                _, near, ts = field.exact(x[ends[:, 0]], x[ends[:, 1]], obs)
        else:
            _, near, ts = field.exact(x[ends[:, 0]], x[ends[:, 1]], obs)
        at_segment = dict(zip(segments, zip(ts.tolist(), near, strict=True), strict=True))
    for a, (yw, k, i, o) in enumerate(pairs):
        key: tuple
        if o != i:
            t, q = at_segment[a]
            if t <= 0.0:
                key = (k, "sample", i)
            elif t >= 1.0:
                key = (k, "sample", o)
            else:
                key = (k, "segment", i, o, t, q)
        else:
            key = (k, "sample", i)
        name = key[:4] if key[1] == "segment" else key
        if name in merged:
            merged[name][1] += yw
        else:
            merged[name] = [key, yw]
    _twins(merged)
    for key, yw in merged.values():
        k = key[0]
        if key[1] == "sample":
            i = key[2]
            found = _curvature(field, x[i], k, clearance)
            if found is None:
                return None
            dist, normal, hess = found
            contacts.row([i], normal, (clearance - dist) + float(normal @ ux[i]))
            contacts.bend(-max(yw, 0.0) * hess)
            continue
        _, _, i, o, t, q = key
        found = _curvature(field, q, k, clearance)
        if found is None:
            return None
        dist, normal, hess = found
        block = _segment_hessian(t, x[o] - x[i], normal, hess)
        if block is None:
            return None
        grad = np.concatenate([(1 - t) * normal, t * normal])
        moved = float(grad @ np.concatenate([ux[i], ux[o]]))
        contacts.row([i, o], grad, (clearance - dist) + moved)
        contacts.bend(-max(yw, 0.0) * block)
    return _solve(qp, factor, contacts, ux, n, d)


def _solve(qp, factor, contacts: _Contacts, ux: np.ndarray, n: int, d: int):
    """The Newton step's point from its held rows and curvature (see the module).

    None when a contact's multiplier comes out negative: it would leave, and the working
    set is still changing (so is the step's model).
    """
    held = qp.held_samples
    touched = sorted({s for row in contacts.samples for s in row})
    S = np.array([s for s in touched if not held[s]], np.intp)
    if not len(S):
        return None
    place = {int(s): a for a, s in enumerate(S.tolist())}
    ns, nw = len(S), len(contacts.rhs)
    N = ns * d
    G = factor.green_rows(S)                        # (ns, n): A^-1 e_s, H^-1 = A^-1 / 2
    K = np.zeros((N, N))                            # H^-1 on the touched coordinates
    for c in range(d):
        K[c::d, c::d] = 0.5 * G[:, S]
    C = np.zeros((nw, N))
    M = np.zeros((N, N))
    coordinates = np.arange(d)
    for r, (samples, grad, block) in enumerate(zip(contacts.samples, contacts.grads,
                                                   contacts.curv, strict=True)):
        if all(s in place for s in samples):
            cols = (np.array([place[s] for s in samples])[:, None] * d + coordinates).ravel()
            C[r, cols] += grad
            if block is not None:
                M[cols[:, None], cols] += block
            continue
        if block is not None:
            return None   # (a contact's curvature on a held sample)
        for a, s in enumerate(samples):
            if s in place:
                C[r, place[s] * d:(place[s] + 1) * d] += grad[a * d:(a + 1) * d]
    if not np.any(C, axis=1).all():
        return None
    u0 = factor.step.reshape(n, d)
    u0s, uxs = u0[S].ravel(), ux[S].ravel()
    KM = K @ M
    system = np.zeros((N + nw, N + nw))
    system[:N, :N] = np.eye(N) + KM
    system[:N, N:] = -K @ C.T
    system[N:, :N] = C
    rhs = np.concatenate([u0s + KM @ uxs, np.array(contacts.rhs)])
    try:
        sol = solve_small(system, rhs)
    except np.linalg.LinAlgError:
        return None
    us, yy = sol[:N], sol[N:]
    if (np.array(contacts.inequality) & (yy < 0)).any():
        return None
    force = C.T @ yy - M @ (us - uxs)
    u = u0 + 0.5 * (G.T @ force.reshape(ns, d))
    points = qp.base + u
    if len(qp.problem.fixed):
        points[qp.problem.fixed] = qp.problem.fixed_targets
    return points if np.isfinite(points).all() else None
