"""Linearly implicit integrator of the prototype, compiled with numba.

Step (size h) for the velocities u = (body speeds, sprocket speeds, take-up speed)::

    [M + h D^T diag(h k + c) D + h G] u^{n+1} = M u^n + h (F_ext - D^T k e^n) - h G u^n
    q^{n+1} = q^n + h u^{n+1},   e^{n+1} = e^n + h D u^{n+1}

D maps velocities to the rates of every spring's stretch (links, scrapers, sprocket tooth
contacts, take-up cylinder), so every spring-damper force k e + c de/dt is taken implicitly at the
end of the step (backward Euler: unconditionally stable, strongly damps the overdamped high
modes).  The smoothed Coulomb friction and the stuck-scraper force are linearised about u^n
(G = their slope, diagonal).  Which links are taut is decided per step by an active-set
iteration: a link is active iff its end-of-step force k e^{n+1} + c de^{n+1}/dt is positive, so a
slack link carries exactly zero and no link force is negative.  Masses (coal on the carrying
strand), sprocket engagement weights and the polygon radius are evaluated at the start of the
step (lagged).

Linear algebra, O(N) per step: the body block is ordered zig-zag round the ring (0, N-1, 1, N-2,
...) and interleaved left/right, which turns the cyclic ring plus scraper coupling into a banded
SPD matrix of half-bandwidth 2 x chains, factored by a banded Cholesky.  The three "border"
unknowns (head and tail sprocket speeds, take-up speed) are eliminated with a 3x3 Schur
complement; in the prescribed-speed mode the sprocket rows are replaced by omega = omega_ref(t).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["advance"]

FAULT_BREAK = 1
FAULT_JAM = 2
FAULT_STUCK = 3

MODE_PI = 0
MODE_PRESCRIBED = 1


@njit(cache=True, fastmath=True)
def _wrap(x, period):
    r = x - period * math.floor(x / period)
    if r >= period:
        r -= period
    return r


@njit(cache=True, fastmath=True)
def find_span(xs, target, period, spacing):
    """Index a and fraction f with xs[a] <= target < xs[a+1] on the cyclic, increasing xs."""
    nn = xs.size
    a = math.floor(_wrap(target - xs[0], period) / spacing) % nn
    for _ in range(2 * nn + 2):
        d = _wrap(target - xs[a], period)
        nxt = xs[a + 1] if a + 1 < nn else xs[0] + period
        gap = nxt - xs[a]
        if 0.0 <= d < gap:
            return a, d / gap
        if d > 0.5 * period:
            a = (a - 1) % nn
        else:
            a = (a + 1) % nn
    return a, 0.0


SHAPE_SMOOTH = 0
SHAPE_LINEAR = 1
SHAPE_SCURVE = 2

#: Integrator codes of the description's ``ramp_shape``.
SHAPE_CODES = {"smooth": SHAPE_SMOOTH, "linear": SHAPE_LINEAR, "s-curve": SHAPE_SCURVE}


@njit(cache=True, fastmath=True)
def ramp_speed(t, omega0, ramp, shape):
    """Start-up omega_ref(t) and its rate: omega0 w(t / ramp), then omega0.

    w(x) = (1 - cos(pi x)) / 2 (``shape`` 0, smooth), x (1, linear) or 10 x^3 - 15 x^4 + 6 x^5
    (2, s-curve).
    """
    if ramp <= 0.0 or t >= ramp:
        return omega0, 0.0
    if t <= 0.0:
        return 0.0, 0.0
    x = t / ramp
    if shape == SHAPE_LINEAR:
        return omega0 * x, omega0 / ramp
    if shape == SHAPE_SCURVE:
        return (omega0 * x * x * x * (10.0 - 15.0 * x + 6.0 * x * x),
                omega0 / ramp * 30.0 * x * x * (1.0 - x) * (1.0 - x))
    y = math.pi * x
    return 0.5 * omega0 * (1.0 - math.cos(y)), 0.5 * omega0 * math.pi / ramp * math.sin(y)


@njit(cache=True, fastmath=True)
def speed_reference(t, omega0, ramp, ch_t, ch_w, ch_r, shape=0):
    """The drive speed reference and its rate at t: the start-up (:func:`ramp_speed` of
    ``shape``), then the speed changes (start ``ch_t``, target ``ch_w`` rad/s, duration
    ``ch_r``; in time order, not overlapping), each a smooth half-cosine from the level before
    it."""
    w, a = ramp_speed(t, omega0, ramp, shape)
    prev = omega0
    for i in range(ch_t.size):
        if t < ch_t[i]:
            break
        x = (t - ch_t[i]) / ch_r[i]
        if x >= 1.0:
            w, a = ch_w[i], 0.0
        else:
            dw = ch_w[i] - prev
            w = prev + 0.5 * dw * (1.0 - math.cos(math.pi * x))
            a = 0.5 * dw * math.pi / ch_r[i] * math.sin(math.pi * x)
        prev = ch_w[i]
    return w, a


@njit(cache=True)
def speed_reference_series(times, omega0, ramp, ch_t, ch_w, ch_r, shape=0):
    """:func:`speed_reference` (the speed only) at every time of ``times``."""
    out = np.empty(times.size)
    for k in range(times.size):
        out[k] = speed_reference(times[k], omega0, ramp, ch_t, ch_w, ch_r, shape)[0]
    return out


@njit(cache=True, fastmath=True)
def polygon_radius(theta, radius, teeth):
    """Effective radius R cos(phi), phi the link angle within its pitch pi/z."""
    pitch = math.pi / teeth
    phi = _wrap(theta + 0.5 * pitch, pitch) - 0.5 * pitch
    return radius * math.cos(phi)


@njit(cache=True, fastmath=True)
def _bracket(grid, v):
    """(i, f): v lies at fraction f between grid[i] and grid[i + 1], clamped at the ends."""
    m = grid.size
    if m == 1 or v <= grid[0]:
        return 0, 0.0
    if v >= grid[m - 1]:
        return m - 2, 1.0
    i = np.searchsorted(grid, v) - 1
    return i, (v - grid[i]) / (grid[i + 1] - grid[i])


@njit(cache=True, fastmath=True)
def coal_at(x, t, c_times, c_pos, c_val):
    """Bilinear interpolation of the coal profile (kg/m per chain), clamped at the ends."""
    nt = c_times.size
    nx = c_pos.size
    if nt == 1 and nx == 1:
        return c_val[0, 0]
    it, ft = _bracket(c_times, t)
    ix, fx = _bracket(c_pos, x)
    it1 = min(it + 1, nt - 1)
    ix1 = min(ix + 1, nx - 1)
    v0 = c_val[it, ix] * (1 - fx) + c_val[it, ix1] * fx
    v1 = c_val[it1, ix] * (1 - fx) + c_val[it1, ix1] * fx
    return v0 * (1 - ft) + v1 * ft


@njit(cache=True, fastmath=True)
def _overlap(a, b, c, d):
    return max(0.0, min(b, d) - max(a, c))


@njit(cache=True, fastmath=True)
def carrying_fraction(s, lb, big_l, h):
    """Part of the body span [s - l/2, s + l/2] on the carrying strand (0, h), in 0..1."""
    u = _wrap(s, big_l)
    a = u - 0.5 * lb
    b = u + 0.5 * lb
    ov = _overlap(a, b, 0.0, h) + _overlap(a, b, big_l, big_l + h)
    ov += _overlap(a, b, -big_l, -big_l + h)
    return ov / lb


@njit(cache=True, fastmath=True)
def _place_resistance(s, length, normal, edges, per_m, big_l, spacing):
    """Coulomb force level (N) of a body at ``s`` standing for ``length`` of chain: over the part
    of its span [s - l/2, s + l/2] in the place of an element with an override (``per_m`` >= 0,
    N per metre; places start at the cyclic increasing ``edges``) that override, elsewhere its
    own ``normal`` spread evenly over its length."""
    own = normal / length
    lo = s - 0.5 * length
    hi = lo + length
    n_el = edges.size
    e, _ = find_span(edges, lo, big_l, spacing)
    covered = lo
    acc = 0.0
    for _ in range(n_el + 1):
        start = covered - _wrap(covered - edges[e], big_l)
        gap = (edges[e + 1] if e + 1 < n_el else edges[0] + big_l) - edges[e]
        seg = min(hi, start + gap) - covered
        if seg > 0.0:
            acc += seg * (per_m[e] if per_m[e] >= 0.0 else own)
            covered += seg
        if covered >= hi:
            break
        e = (e + 1) % n_el
    return acc


@njit(cache=True, fastmath=True)
def _zz(j, nb):
    if j < nb // 2:
        return 2 * j
    return 2 * (nb - 1 - j) + 1


@njit(cache=True, fastmath=True)
def _band_add(ab, i, j, val):
    # lower-band storage ab[row, row - col]
    if i >= j:
        ab[i, i - j] += val
    else:
        ab[j, j - i] += val


@njit(cache=True, fastmath=True)
def _band_cholesky(ab, bw):
    nt = ab.shape[0]
    for i in range(nt):
        j0 = max(0, i - bw)
        for j in range(j0, i):
            acc = ab[i, i - j]
            for m in range(max(j0, j - bw), j):
                acc -= ab[i, i - m] * ab[j, j - m]
            ab[i, i - j] = acc / ab[j, 0]
        acc = ab[i, 0]
        for m in range(j0, i):
            acc -= ab[i, i - m] * ab[i, i - m]
        if acc <= 0.0:
            return False
        ab[i, 0] = math.sqrt(acc)
    return True


@njit(cache=True, fastmath=True)
def _band_solve(ab, bw, rhs):
    nt = ab.shape[0]
    nr = rhs.shape[1]
    for i in range(nt):
        for m in range(max(0, i - bw), i):
            lim = ab[i, i - m]
            for r in range(nr):
                rhs[i, r] -= lim * rhs[m, r]
        for r in range(nr):
            rhs[i, r] /= ab[i, 0]
    for i in range(nt - 1, -1, -1):
        for m in range(i + 1, min(nt, i + bw + 1)):
            lmi = ab[m, m - i]
            for r in range(nr):
                rhs[i, r] -= lmi * rhs[m, r]
        for r in range(nr):
            rhs[i, r] /= ab[i, 0]


@njit(cache=True, fastmath=True)
def _solve3(a, b):
    # Gaussian elimination with partial pivoting, 3x3 (a, b overwritten)
    n = 3
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(a[i, k]) > abs(a[p, k]):
                p = i
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            b[k], b[p] = b[p], b[k]
        for i in range(k + 1, n):
            f = a[i, k] / a[k, k]
            for j in range(k, n):
                a[i, j] -= f * a[k, j]
            b[i] -= f * b[k]
    x = np.zeros(3)
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= a[i, j] * x[j]
        x[i] = acc / a[i, i]
    return x


@njit(cache=True, fastmath=True, nogil=True)
def advance(
    n_steps, step0, dt, sub, out0,
    # state (modified in place)
    s, v, xi, theta, omega, yst, ctrl, active, link_k, link_c, f_res, counters,
    # parameters
    base_mass, fric_mass, link_l0, scraper_k, scraper_c, tooth_k, tooth_c, radius, teeth,
    mu_chain, mu_chain_ret, mu_coal, v_eps, gravity, lb, big_l, body_len, head_pos,
    res_edges, res_per_m,
    tk_k, tk_c, tk_m, tk_f0,
    c_times, c_pos, c_val,
    mode, omega0, ramp_h, ramp_t, shape_h, shape_t, inertia, kp, ki, kd_tail, share, tq_lim,
    j_total, ch_t, ch_w, ch_r,
    f_type, f_side, f_pos, f_time, f_val, f_rise,
    point_pos,
    # outputs
    out_t, out_drive, out_tension,
):
    """Advance ``n_steps`` steps of size ``dt`` from step ``step0``; sample every ``sub`` steps.

    Sample k (global index ``out0 + ...``) is written when the global step number is a multiple
    of ``sub``.  Returns the number of samples written.  See the module docstring for the method.
    """
    nc, nb = s.shape
    nt = nc * nb
    bw = 2 * nc
    n_pts = point_pos.size
    nfault = f_type.size
    sprocket_pos = np.array([head_pos, 0.0])  # head, tail
    n_el = res_edges.size
    any_res = False
    for e in range(n_el):
        if res_per_m[e] >= 0.0:
            any_res = True
    el_len = big_l / n_el
    ab = np.zeros((nt, bw + 1))
    rhs = np.zeros((nt, 4))
    a_ee = np.zeros((3, 3))
    b_e = np.zeros(3)
    mass = np.zeros((nc, nb))
    mcoal = np.zeros((nc, nb))
    gdiag = np.zeros((nc, nb))
    fext = np.zeros((nc, nb))
    e_n = np.zeros((nc, nb))
    t_new = np.zeros((nc, nb))
    dv = np.zeros((nc, nb))
    vnew = np.zeros((nc, nb))
    pos = np.zeros((nc, nb), dtype=np.int64)
    for c in range(nc):
        for j in range(nb):
            pos[c, j] = nc * _zz(j, nb) + c
    w_idx = np.zeros((2, nc, 2), dtype=np.int64)
    w_val = np.zeros((2, nc, 2))
    reff = np.zeros(2)
    tau = np.zeros(2)
    mids = np.zeros(nb)
    tens_row = np.zeros(nb)
    n_out = 0
    for it_step in range(n_steps):
        step = step0 + it_step
        t = step * dt
        # ---------------------------------------------------------------- faults
        for f in range(nfault):
            if f_res[f] < 0 and t >= f_time[f] - 1e-9 * dt:
                c = f_side[f]
                a, frac = find_span(s[c], f_pos[f], big_l, lb)
                if f_type[f] == FAULT_STUCK:
                    if frac >= 0.5:
                        a = (a + 1) % nb
                    f_res[f] = a
                else:
                    f_res[f] = a
                    if f_type[f] == FAULT_BREAK:
                        link_k[c, a] = 0.0
                        link_c[c, a] = 0.0
                    else:
                        link_k[c, a] *= f_val[f]
        # ---------------------------------------------------------------- masses, friction
        for c in range(nc):
            for j in range(nb):
                fr = carrying_fraction(s[c, j], body_len[j], big_l, head_pos)
                mc = 0.0
                if fr > 0.0:
                    x = min(max(_wrap(s[c, j], big_l), 0.0), head_pos)
                    mc = fr * body_len[j] * coal_at(x, t, c_times, c_pos, c_val)
                mcoal[c, j] = mc
                mass[c, j] = base_mass[j] + mc
                mu_ch = mu_chain_ret + (mu_chain - mu_chain_ret) * fr
                normal = (mu_ch * fric_mass[j] + mu_coal * mc) * gravity
                if any_res:
                    normal = _place_resistance(s[c, j], body_len[j], normal, res_edges,
                                               res_per_m, big_l, el_len)
                th = math.tanh(v[c, j] / v_eps)
                ff = -normal * th
                slope = normal / v_eps * (1.0 - th * th)
                gdiag[c, j] = slope
                fext[c, j] = ff + slope * v[c, j]
        for f in range(nfault):
            if f_type[f] == FAULT_STUCK and f_res[f] >= 0:
                c = f_side[f]
                j = f_res[f]
                lev = f_val[f]
                if f_rise[f] > 0.0:
                    lev *= min(1.0, (t - f_time[f]) / f_rise[f])
                th = math.tanh(v[c, j] / v_eps)
                slope = lev / v_eps * (1.0 - th * th)
                gdiag[c, j] += slope
                fext[c, j] += -lev * th + slope * v[c, j]
        # ---------------------------------------------------------------- sprockets
        for q in range(2):
            reff[q] = polygon_radius(theta[q], radius, teeth)
            for c in range(nc):
                a, frac = find_span(s[c], sprocket_pos[q], big_l, lb)
                w_idx[q, c, 0] = a
                w_idx[q, c, 1] = (a + 1) % nb
                w_val[q, c, 0] = 1.0 - frac
                w_val[q, c, 1] = frac
        wref_h, aref_h = speed_reference(t + dt, omega0, ramp_h, ch_t, ch_w, ch_r, shape_h)
        wref_t, _ = speed_reference(t + dt, omega0, ramp_t, ch_t, ch_w, ch_r, shape_t)
        if mode == MODE_PI:
            err = wref_h - omega[0]
            total = j_total * aref_h + kp * err + ki * ctrl[0]
            tau[0] = share[0] * total
            tau[1] = share[1] * total + kd_tail * (wref_t - omega[1])
            sat = False
            for q in range(2):
                if tau[q] > tq_lim[q]:
                    tau[q] = tq_lim[q]
                    sat = sat or err > 0
                elif tau[q] < -tq_lim[q]:
                    tau[q] = -tq_lim[q]
                    sat = sat or err < 0
            if not sat:
                ctrl[0] += err * dt
        else:
            tau[0] = 0.0
            tau[1] = 0.0
        # ---------------------------------------------------------------- stretches at t_n
        for c in range(nc):
            for j in range(nb):
                if j + 1 < nb:
                    e_n[c, j] = s[c, j + 1] - s[c, j] - link_l0[c, j]
                else:
                    e_n[c, j] = s[c, 0] + big_l + 2.0 * yst[0] - s[c, j] - link_l0[c, j]
        # ---------------------------------------------------------------- active-set loop
        n_iter = 0
        for it_as in range(60):
            n_iter = it_as + 1
            ab[:, :] = 0.0
            rhs[:, :] = 0.0
            a_ee[:, :] = 0.0
            b_e[:] = 0.0
            for c in range(nc):
                for j in range(nb):
                    p = pos[c, j]
                    ab[p, 0] += mass[c, j] + dt * gdiag[c, j]
                    rhs[p, 0] += mass[c, j] * v[c, j] + dt * fext[c, j]
            # links
            for c in range(nc):
                for j in range(nb):
                    if not active[c, j]:
                        continue
                    jn = j + 1 if j + 1 < nb else 0
                    g = dt * (dt * link_k[c, j] + link_c[c, j])
                    tel = link_k[c, j] * e_n[c, j]
                    pa = pos[c, j]
                    pb = pos[c, jn]
                    ab[pa, 0] += g
                    ab[pb, 0] += g
                    _band_add(ab, pa, pb, -g)
                    rhs[pa, 0] += dt * tel
                    rhs[pb, 0] -= dt * tel
                    if jn == 0:
                        rhs[pa, 3] += -2.0 * g
                        rhs[pb, 3] += 2.0 * g
                        a_ee[2, 2] += 4.0 * g
                        b_e[2] -= 2.0 * dt * tel
            # scrapers (left-right)
            if nc == 2:
                for j in range(nb):
                    if scraper_k[j] == 0.0:
                        continue
                    g = dt * (dt * scraper_k[j] + scraper_c[j])
                    tel = scraper_k[j] * (s[1, j] - s[0, j])
                    pa = pos[0, j]
                    pb = pos[1, j]
                    ab[pa, 0] += g
                    ab[pb, 0] += g
                    _band_add(ab, pa, pb, -g)
                    rhs[pa, 0] += dt * tel
                    rhs[pb, 0] -= dt * tel
            # sprocket tooth contacts: D row = (+R_eff on omega_q, -w on the two bodies)
            gt = dt * (dt * tooth_k + tooth_c)
            for q in range(2):
                for c in range(nc):
                    tel = tooth_k * xi[q, c]
                    pa = pos[c, w_idx[q, c, 0]]
                    pb = pos[c, w_idx[q, c, 1]]
                    wa = w_val[q, c, 0]
                    wb = w_val[q, c, 1]
                    rhs[pa, 0] += dt * wa * tel
                    rhs[pb, 0] += dt * wb * tel
                    rhs[pa, 1 + q] += -gt * wa * reff[q]
                    rhs[pb, 1 + q] += -gt * wb * reff[q]
                    ab[pa, 0] += gt * wa * wa
                    ab[pb, 0] += gt * wb * wb
                    _band_add(ab, pa, pb, gt * wa * wb)
                    a_ee[q, q] += gt * reff[q] * reff[q]
                    b_e[q] -= dt * reff[q] * tel
            for q in range(2):
                a_ee[q, q] += inertia[q]
                b_e[q] += inertia[q] * omega[q] + dt * tau[q]
            a_ee[2, 2] += tk_m + dt * (dt * tk_k + tk_c)
            b_e[2] += tk_m * yst[1] + dt * (tk_f0 - tk_k * yst[0])
            # solve
            if not _band_cholesky(ab, bw):
                counters[2] += 1
                return n_out
            _band_solve(ab, bw, rhs)
            # Schur complement on the border (B^T Z)
            sch = a_ee.copy()
            rr = b_e.copy()
            # B columns were stored in rhs[:,1..3] before solve; recompute B^T from assembly
            # by re-evaluating the sparse border entries (cheap: only few nonzeros).
            for q in range(2):
                for c in range(nc):
                    for m in range(2):
                        pm = pos[c, w_idx[q, c, m]]
                        bval = -gt * w_val[q, c, m] * reff[q]
                        rr[q] -= bval * rhs[pm, 0]
                        for r in range(3):
                            sch[q, r] -= bval * rhs[pm, 1 + r]
            for c in range(nc):
                if active[c, nb - 1]:
                    g = dt * (dt * link_k[c, nb - 1] + link_c[c, nb - 1])
                    for m in range(2):
                        pm = pos[c, nb - 1] if m == 0 else pos[c, 0]
                        bval = -2.0 * g if m == 0 else 2.0 * g
                        rr[2] -= bval * rhs[pm, 0]
                        for r in range(3):
                            sch[2, r] -= bval * rhs[pm, 1 + r]
            if mode == MODE_PRESCRIBED:
                for q in range(2):
                    for r in range(3):
                        sch[q, r] = 0.0
                    sch[q, q] = 1.0
                rr[0] = wref_h
                rr[1] = wref_t
            xe = _solve3(sch, rr)
            for c in range(nc):
                for j in range(nb):
                    p = pos[c, j]
                    vnew[c, j] = (rhs[p, 0] - rhs[p, 1] * xe[0] - rhs[p, 2] * xe[1]
                                  - rhs[p, 3] * xe[2])
            # end-of-step link forces and active-set consistency
            changed = False
            for c in range(nc):
                for j in range(nb):
                    jn = j + 1 if j + 1 < nb else 0
                    rate = vnew[c, jn] - vnew[c, j]
                    if jn == 0:
                        rate += 2.0 * xe[2]
                    dv[c, j] = rate
                    tf = link_k[c, j] * (e_n[c, j] + dt * rate) + link_c[c, j] * rate
                    t_new[c, j] = tf
                    want = tf > 0.0
                    if it_as >= 3:
                        # after 3 free passes only release links: monotone, so it terminates
                        # (a slack link that would engage now engages one step later)
                        want = want and active[c, j]
                    if want != active[c, j]:
                        changed = True
                        active[c, j] = want
            if not changed:
                break
        for c in range(nc):
            for j in range(nb):
                if active[c, j] and t_new[c, j] < 0.0:
                    counters[0] += 1
        if counters[1] < n_iter:
            counters[1] = n_iter
        # ---------------------------------------------------------------- update state
        for q in range(2):
            for c in range(nc):
                vc = 0.0
                for m in range(2):
                    vc += w_val[q, c, m] * vnew[c, w_idx[q, c, m]]
                xi[q, c] += dt * (reff[q] * xe[q] - vc)
        for c in range(nc):
            for j in range(nb):
                v[c, j] = vnew[c, j]
                s[c, j] += dt * vnew[c, j]
        yst[1] = xe[2]
        yst[0] += dt * xe[2]
        for q in range(2):
            omega[q] = xe[q]
            theta[q] += dt * xe[q]
        # ---------------------------------------------------------------- output
        if (step + 1) % sub == 0:
            k_out = out0 + n_out
            out_t[k_out] = (step + 1) * dt
            for q in range(2):
                ftot = 0.0
                for c in range(nc):
                    vc = 0.0
                    for m in range(2):
                        vc += w_val[q, c, m] * vnew[c, w_idx[q, c, m]]
                    ftot += tooth_k * xi[q, c] + tooth_c * (reff[q] * xe[q] - vc)
                out_drive[k_out, q] = reff[q] * ftot
                out_drive[k_out, 2 + q] = omega[q]
            for c in range(nc):
                for j in range(nb):
                    tens_row[j] = t_new[c, j] if active[c, j] else 0.0
                    if tens_row[j] < 0.0:
                        tens_row[j] = 0.0
                    jn = j + 1 if j + 1 < nb else 0
                    mids[j] = 0.5 * (s[c, j] + s[c, jn] + (big_l if jn == 0 else 0.0))
                a, frac = find_span(mids, point_pos[0], big_l, lb)
                for i in range(n_pts):
                    target = point_pos[i]
                    # walk forward: targets are increasing, the midpoints cyclic increasing
                    for _ in range(nb):
                        an = a + 1 if a + 1 < nb else 0
                        nxt = mids[an] + (big_l if an == 0 else 0.0)
                        d = _wrap(target - mids[a], big_l)
                        gap = nxt - mids[a]
                        if d < gap:
                            frac = d / gap
                            break
                        a = an
                    an = a + 1 if a + 1 < nb else 0
                    out_tension[c, k_out, i] = tens_row[a] * (1.0 - frac) + tens_row[an] * frac
            n_out += 1
    return n_out
