"""Compiled inner loops of the allocators (numba)."""

from __future__ import annotations

import numpy as np
from numba import njit

from autopilot.linalg import solve_small


@njit(cache=True)
def clip_and_wrench(f, B, f_min, f_max):
    """Clip thrusts to their limits; return (f clipped, B f, saturated flags)."""
    n = f.shape[0]
    out = np.empty(n)
    saturated = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        v = f[i]
        if v > f_max[i]:
            v = f_max[i]
            saturated[i] = True
        elif v < f_min[i]:
            v = f_min[i]
            saturated[i] = True
        out[i] = v
    achieved = np.zeros(6)
    for r in range(6):
        acc = 0.0
        for i in range(n):
            acc += B[r, i] * out[i]
        achieved[r] = acc
    return out, achieved, saturated


@njit(cache=True)
def pinv_forces(P, dofs, tau):
    """f = P tau[dofs] for the cached (weighted) pseudo-inverse P (n × k)."""
    n, k = P.shape
    f = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(k):
            acc += P[i, j] * tau[dofs[j]]
        f[i] = acc
    return f


@njit(cache=True)
def pinv_allocate(P, dofs, tau, B, f_min, f_max):
    """f = P tau[dofs], clipped: (f clipped, B f, saturated flags, tau finite), in one call."""
    total = 0.0
    for i in range(tau.shape[0]):
        total += tau[i]
    f, achieved, saturated = clip_and_wrench(pinv_forces(P, dofs, tau), B, f_min, f_max)
    return f, achieved, saturated, np.isfinite(total)


@njit(cache=True)
def box_qp(H, c, A, b, lo, hi, x0, max_iter):
    """min ½ xᵀ H x - cᵀ x  subject to  A x = b  and  lo <= x <= hi  (H symmetric PSD).

    A primal active-set method (Nocedal & Wright, *Numerical Optimization*, 2nd ed., §16.5)
    from ``x0``, which must satisfy both constraints: solve the equality-constrained problem
    on the free variables (its KKT system, by least squares so that a singular H or a
    redundant A is harmless and the least-norm step is taken), step towards it until the
    first bound is crossed and fix that variable there, or, when the whole step is feasible,
    release the held bound whose multiplier has the wrong sign; stop when none has. Every
    iterate satisfies both constraints. Where the constraints are degenerate (the equalities
    pin variables the bounds also hold) the multipliers are not unique and a released bound
    can block again at once without moving: such a bound is then kept for the rest of the
    solve, which ends the cycle (anti-cycling; the iterate stays feasible either way).
    Returns (x, iterations, converged).
    """
    n = x0.shape[0]
    n_eq = A.shape[0]
    x = x0.copy()
    ws = np.zeros(n, dtype=np.int64)  # 0 free, -1 held at lower bound, +1 held at upper bound
    span = 1.0
    for i in range(n):
        span = max(span, hi[i] - lo[i])
    tol_x = 1e-12 * span
    for i in range(n):
        if x[i] <= lo[i] + tol_x:
            x[i] = lo[i]
            ws[i] = -1
        elif x[i] >= hi[i] - tol_x:
            x[i] = hi[i]
            ws[i] = 1
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(c[i]))
        for j in range(n):
            scale = max(scale, abs(H[i, j]) * span)
    tol_g = 1e-10 * scale
    h_max = 0.0
    for i in range(n):
        h_max = max(h_max, abs(H[i, i]))
    delta = 1e-12 * max(h_max, 1e-300)
    stuck = np.zeros(n, dtype=np.bool_)
    last_released = -1
    for it in range(max_iter):
        free = np.flatnonzero(ws == 0)
        m = free.shape[0]
        size = m + n_eq
        K = np.zeros((size, size))
        rhs = np.zeros(size)
        for a in range(m):
            ia = free[a]
            acc = c[ia]
            for j in range(n):
                if ws[j] != 0:
                    acc -= H[ia, j] * x[j]
            rhs[a] = acc
            for bb in range(m):
                K[a, bb] = H[ia, free[bb]]
            for e in range(n_eq):
                K[a, m + e] = A[e, ia]
                K[m + e, a] = A[e, ia]
        for e in range(n_eq):
            acc = b[e]
            for j in range(n):
                if ws[j] != 0:
                    acc -= A[e, j] * x[j]
            rhs[m + e] = acc
            # quasi-definite KKT: a tiny -delta on the diagonal keeps it regular when the
            # free variables leave equality rows redundant; the rows are re-targeted from the
            # current iterate every time, so the equalities do not drift
            K[m + e, m + e] = -delta
        if size > 0:
            sol, ok = solve_small(K, rhs, 1e-12)
            if not ok:  # not seen with a positive definite H; least squares as the last resort
                sol = np.linalg.lstsq(K, rhs, rcond=1e-12)[0]
        else:
            sol = np.zeros(0)
        # largest feasible step towards the candidate
        alpha = 1.0
        block = -1
        block_side = 0
        for a in range(m):
            i = free[a]
            d = sol[a] - x[i]
            if d > 0.0 and sol[a] > hi[i]:
                step = (hi[i] - x[i]) / d
                if step < alpha:
                    alpha, block, block_side = step, i, 1
            elif d < 0.0 and sol[a] < lo[i]:
                step = (lo[i] - x[i]) / d
                if step < alpha:
                    alpha, block, block_side = step, i, -1
        for a in range(m):
            i = free[a]
            x[i] += alpha * (sol[a] - x[i])
        if block >= 0:
            if block == last_released and alpha <= 1e-12:
                stuck[block] = True
            last_released = -1
            ws[block] = block_side
            x[block] = hi[block] if block_side > 0 else lo[block]
            continue
        # the step was feasible: check the multipliers of the held bounds
        worst = -1
        worst_val = tol_g
        for i in range(n):
            if ws[i] == 0 or stuck[i]:
                continue
            g = -c[i]
            for j in range(n):
                g += H[i, j] * x[j]
            for e in range(n_eq):
                g += A[e, i] * sol[m + e]
            # d(cost)/dx_i must be >= 0 at a lower bound and <= 0 at an upper one
            viol = -g if ws[i] < 0 else g
            if viol > worst_val:
                worst_val = viol
                worst = i
        if worst < 0:
            return x, it + 1, True
        ws[worst] = 0
        last_released = worst
    return x, max_iter, False


@njit(cache=True)
def lexicographic(B_levels, level_of_row, tau_rows, weights, lo, hi, x0, max_iter):
    """Thrusts that meet the wrench rows level by level: level 0 as well as the limits allow,
    then level 1 as well as possible without giving up anything of level 0, and so on; last,
    the least weighted norm ``Σ w_i f_i²`` among all those optima. Rows are ``B_levels``
    (k × n) with their level in ``level_of_row`` and their demand in ``tau_rows``."""
    n = x0.shape[0]
    k = B_levels.shape[0]
    n_levels = 0
    for r in range(k):
        n_levels = max(n_levels, level_of_row[r] + 1)
    x = x0.copy()
    total_iter = 0
    converged = True
    for level in range(n_levels + 1):
        rows = np.flatnonzero(level_of_row == level)
        held = np.flatnonzero(level_of_row < level)
        if level == n_levels:  # least norm with every level held
            held = np.arange(k)
        A = np.empty((held.shape[0], n))
        b = np.empty(held.shape[0])
        for e in range(held.shape[0]):
            acc = 0.0
            for j in range(n):
                A[e, j] = B_levels[held[e], j]
                acc += B_levels[held[e], j] * x[j]
            b[e] = acc
        H = np.zeros((n, n))
        c = np.zeros(n)
        if level == n_levels:
            for i in range(n):
                H[i, i] = weights[i]
        else:
            for r in rows:
                for i in range(n):
                    c[i] += B_levels[r, i] * tau_rows[r]
                    for j in range(n):
                        H[i, j] += B_levels[r, i] * B_levels[r, j]
            # a whisper of least norm inside the level keeps its KKT system regular; it moves
            # the level's optimum by ~1e-10 relative, far below any thrust resolution
            trace = 0.0
            for i in range(n):
                trace += H[i, i]
            for i in range(n):
                H[i, i] += 1e-10 * trace / n * weights[i]
        x, iters, ok = box_qp(H, c, A, b, lo, hi, x, max_iter)
        total_iter += iters
        converged = converged and ok
    return x, total_iter, converged
