"""Reference formulation of the prototype's equations for a stiff ODE solver (checks only).

:func:`reference_solution` writes the same physics as :mod:`.integrator` as a continuous-time ODE
(plain numpy, no shared code with the compiled step) and integrates it with
``scipy.integrate.solve_ivp`` (Radau by default) in the prescribed-speed mode.  It is slow and
meant for small rings, to verify the linearly implicit integrator.  The link force is
max(0, k e + c de/dt) (tension-only), like the integrator's active set.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from chainwatch.conveyor import GRAVITY, Conveyor, ramp_fraction
from chainwatch.prototype.drives import DriveOptions, drive_gains
from chainwatch.prototype.physics import PhysicsOptions, build_params

__all__ = ["reference_solution", "tiny_conveyor"]


def tiny_conveyor(n: int = 8, loop_length_m: float = 12.0, coal_kg_per_m: float = 100.0,
                  pretension_n: float = 20e3, ramp_s: float = 0.2,
                  speed_rad_s: float = 2.56) -> Conveyor:
    """A small double-chain conveyor (48x152 chain) for fast checks."""
    return Conveyor.from_dict({
        "name": "tiny",
        "n_elements": n,
        "num_chains": 2,
        "chain": {"wire_diameter_m": 0.048, "pitch_m": 0.152, "mass_per_m_kg": 48.5,
                  "axial_stiffness_n": 1.9e8},
        "geometry": {"loop_length_m": loop_length_m},
        "damping": {"ratio": 0.05},
        "sprocket": {"teeth": 8},
        "drives": {"head": {"speed_rad_s": speed_rad_s, "ramp_s": ramp_s, "torque_share": 2.0},
                   "tail": {"speed_rad_s": speed_rad_s, "ramp_s": ramp_s, "torque_share": 1.0}},
        "load": {"coal_kg_per_m": coal_kg_per_m, "scraper_mass_kg": 73.0,
                 "scraper_spacing_m": 1.216},
        "friction": {"chain_trough": 0.35, "coal_trough": 0.5},
        "tension": {"pretension_n": pretension_n},
        "sensors": {"left": [1, n // 2], "right": [n // 2], "noise_n": 100.0},
    }, source="tiny_conveyor()")


def _span(xs: np.ndarray, target: float, period: float) -> tuple[int, float]:
    u = np.mod(xs, period)
    order = np.argsort(u)
    us = u[order]
    t = target % period
    k = np.searchsorted(us, t, side="right") - 1
    a = int(order[k % us.size])
    b = (a + 1) % xs.size
    nxt = xs[b] + (period if b == 0 else 0.0)
    gap = nxt - xs[a]
    d = (target - xs[a]) % period
    return a, float(d / gap)


def _interp_points(values: np.ndarray, mids: np.ndarray, points: np.ndarray,
                   period: float) -> np.ndarray:
    out = np.empty(points.size)
    for i, p in enumerate(points):
        a, f = _span(mids, p, period)
        out[i] = values[a] * (1 - f) + values[(a + 1) % values.size] * f
    return out


def reference_solution(conveyor: Conveyor, t_eval: np.ndarray,
                       physics: PhysicsOptions | None = None, method: str = "Radau",
                       rtol: float = 1e-8, atol: float = 1e-10) -> dict[str, np.ndarray]:
    """Integrate the prescribed-speed prototype with ``solve_ivp``; no faults, uniform coal.

    Returns ``time``, ``tension`` (C, T, n) at the contact points, ``torque_head``,
    ``torque_tail`` (T,) and the raw ``solution``.
    """
    p = build_params(conveyor, physics)
    g = drive_gains(conveyor, DriveOptions(mode="prescribed"), 1.0)
    nc, nb, big_l = p.num_chains, p.n_bodies, p.loop_length_m
    lb = p.body_lengths_m[None, :]
    head = p.head_position_m
    coal = p.coal_per_chain_kg_per_m
    sp_pos = np.array([head, 0.0])
    pitch = math.pi / p.teeth
    drives = conveyor.spec.drives
    # the place of each element (fixed to the frame) and its override resistance per metre
    ends = conveyor.contact_point_positions_m
    res = p.resistance_per_m

    def omega_ref(t: float, ramp: float, shape: str) -> float:
        if ramp <= 0 or t >= ramp:
            return g.omega0
        return g.omega0 * float(ramp_fraction(max(t, 0.0) / ramp, shape))

    starts = np.concatenate([[ends[-1] - big_l], ends[:-1]])  # element j's place: [j-1, j)

    def overlap_per_m(sv: np.ndarray, own_per_m: np.ndarray) -> np.ndarray:
        # Coulomb level over each body's span: the override where its place has one
        lo = (sv - lb / 2)[..., None]
        hi = lo + lb[..., None]
        total = np.zeros_like(sv)
        for shift in (-big_l, 0.0, big_l):
            a = np.clip(np.minimum(hi, ends + shift) - np.maximum(lo, starts + shift), 0, None)
            total += np.sum(np.where(res >= 0, a * res, a * own_per_m[..., None]), axis=-1)
        return total

    def r_eff(theta: float) -> float:
        phi = (theta + 0.5 * pitch) % pitch - 0.5 * pitch
        return p.pitch_radius_m * math.cos(phi)

    def carrying(sv: np.ndarray) -> np.ndarray:
        u = np.mod(sv, big_l)
        a, b = u - lb / 2, u + lb / 2
        tot = np.zeros_like(u)
        for lo in (0.0, big_l, -big_l):
            tot += np.clip(np.minimum(b, lo + head) - np.maximum(a, lo), 0, None)
        return tot / lb

    ns = nc * nb

    def unpack(z):
        s = z[:ns].reshape(nc, nb)
        v = z[ns:2 * ns].reshape(nc, nb)
        xi = z[2 * ns:2 * ns + 2 * nc].reshape(2, nc)
        theta = z[2 * ns + 2 * nc:2 * ns + 2 * nc + 2]
        y, yd = z[-2], z[-1]
        return s, v, xi, theta, y, yd

    def forces(t, z):
        s, v, xi, theta, y, yd = unpack(z)
        omega = np.array([omega_ref(t, g.ramp_head_s, drives.head.ramp_shape),
                          omega_ref(t, g.ramp_tail_s, drives.tail.ramp_shape)])
        fr = carrying(s)
        mc = fr * lb * coal
        mass = p.base_mass_kg[None, :] + mc
        mu = fr * p.mu_chain + (1 - fr) * p.mu_chain_return
        normal = (mu * p.friction_mass_kg[None, :] + p.mu_coal * mc) * GRAVITY
        if np.any(res >= 0):
            normal = overlap_per_m(s, normal / lb)
        f = -normal * np.tanh(v / p.v_eps_m_s)
        e = np.roll(s, -1, axis=1) - s - p.link_l0
        e[:, -1] += big_l + 2 * y
        ed = np.roll(v, -1, axis=1) - v
        ed[:, -1] += 2 * yd
        tens = np.where(p.link_k > 0, np.maximum(0.0, p.link_k * e + p.link_c * ed), 0.0)
        f += tens - np.roll(tens, 1, axis=1)
        if nc == 2:
            fs = p.scraper_k * (s[1] - s[0]) + p.scraper_c * (v[1] - v[0])
            f[0] += fs
            f[1] -= fs
        xid = np.zeros((2, nc))
        tooth = np.zeros((2, nc))
        for q in range(2):
            for c in range(nc):
                a, fr_ = _span(s[c], sp_pos[q], big_l)
                b = (a + 1) % nb
                vc = (1 - fr_) * v[c, a] + fr_ * v[c, b]
                xid[q, c] = r_eff(theta[q]) * omega[q] - vc
                ft = p.tooth_k * xi[q, c] + p.tooth_c * xid[q, c]
                tooth[q, c] = ft
                f[c, a] += (1 - fr_) * ft
                f[c, b] += fr_ * ft
        ydd = (p.takeup_f0 - p.takeup_k * y - p.takeup_c * yd - 2 * tens[:, -1].sum()) / p.takeup_m
        return mass, f, xid, omega, ydd, tens, tooth, s

    def rhs(t, z):
        _, v, *_ = unpack(z)
        mass, f, xid, omega, ydd, *_ = forces(t, z)
        return np.concatenate([v.ravel(), (f / mass).ravel(), xid.ravel(), omega,
                               [unpack(z)[5], ydd]])

    z0 = np.zeros(2 * ns + 2 * nc + 4)
    z0[:ns] = np.tile(p.rest_positions_m, nc)
    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), z0, method=method, t_eval=t_eval,
                    rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    tension = np.zeros((nc, t_eval.size, p.n))
    torque = np.zeros((2, t_eval.size))
    for k, t in enumerate(sol.t):
        z = sol.y[:, k]
        *_, tens, tooth, s = forces(t, z)
        theta = unpack(z)[3]
        for q in range(2):
            torque[q, k] = r_eff(theta[q]) * tooth[q].sum()
        for c in range(nc):
            mids = 0.5 * (s[c] + np.roll(s[c], -1))
            mids[-1] += 0.5 * big_l
            tension[c, k] = _interp_points(tens[c], mids, p.point_positions_m, big_l)
    return {"time": sol.t, "tension": tension, "torque_head": torque[0],
            "torque_tail": torque[1], "solution": sol}
