"""The virtual prototype honours every field of a conveyor description.

The fields of :class:`~chainwatch.conveyor.ConveyorSpec` are walked recursively; each leaf field
must have a check here (changing it changes the prototype's result as physics says) or be listed
in ``NO_EFFECT`` with the reason it does not act on the prototype.  A field added to the schema
without either fails :func:`test_every_field_has_a_check`.

The physics each check uses, all from the description, none from the prototype's code:

* steady running: the tension rises along the carrying strand by the Coulomb resistance per
  metre g (mu_c m + mu_coal m_coal) and along the return strand by g mu_r m, at the contact
  points' positions along the loop (``Conveyor.contact_point_positions_m``); an element's
  resistance override f_j makes the tension jump f_j v0 across the element; a pretension change
  shifts every tension by the same amount (the loop's stretch is conserved);
* the steady drive torques sum to the mean polygon radius R sin(a)/a (a = pi / 2z) times the
  total resistance, and split by the torque shares;
* dynamics: the lowest carrying-strand mode of the linear model with both sprocket elements
  held (prescribed drive speeds) gives the frequency and damping ratio of the prototype's
  ringing after a quick start-up (stiffness, mass and damping fields and their overrides);
* drives: with prescribed speeds the sprockets follow omega0 w(t / ramp_s), w the ramp shape;
* sensors: the measured columns are the true tension at the listed points plus noise of the
  stated deviation, quantised in steps of the breaking force / 2^16, at the stated rate.

Short runs on a 16- and a 24-element ring keep the file within about a minute on one core.
"""

from __future__ import annotations

import copy
import math
import types
import typing
from collections.abc import Callable

import numpy as np
import pytest
import scipy.linalg as sla
from pydantic import BaseModel

from chainwatch.conveyor import GRAVITY, Conveyor, ConveyorSpec
from chainwatch.prototype import DriveOptions, simulate

pytestmark = pytest.mark.xdist_group("description_honoured")

# --------------------------------------------------------------------- base descriptions
#: Steady-running base: a 40 m double-chain loop of 16 elements with coal.
BASE: dict = {
    "name": "honoured",
    "description": "base of tests/test_description_honoured.py",
    "n_elements": 16,
    "num_chains": 2,
    "chain": {"wire_diameter_m": 0.048, "pitch_m": 0.152, "mass_per_m_kg": 48.5,
              "axial_stiffness_n": 1.9e8},
    "geometry": {"loop_length_m": 40.0},
    "damping": {"ratio": 0.05},
    "sprocket": {"teeth": 8},
    "drives": {"head": {"speed_rad_s": 2.56, "ramp_s": 0.3, "torque_share": 2.0},
               "tail": {"speed_rad_s": 2.56, "ramp_s": 0.3, "torque_share": 1.0}},
    "load": {"coal_kg_per_m": 200.0, "scraper_mass_kg": 73.0, "scraper_spacing_m": 1.216},
    "friction": {"chain_trough": 0.35, "coal_trough": 0.5},
    "tension": {"pretension_n": 60e3},
    "sensors": {"left": [2, 5, 8, 12, 15], "right": [5], "noise_n": 500.0,
                "sample_rate_hz": 500.0},
}

#: Dynamic base: 24 elements, a quick start-up at a low speed on a 40-tooth sprocket (weak
#: polygon forcing), light damping and a high pretension, so the strands ring cleanly.
DYN: dict = copy.deepcopy(BASE)
DYN.update(n_elements=24)
DYN["drives"] = {"head": {"speed_rad_s": 1.0, "ramp_s": 0.01, "torque_share": 2.0},
                 "tail": {"speed_rad_s": 1.0, "ramp_s": 0.01, "torque_share": 1.0}}
DYN["sprocket"] = {"teeth": 40, "pitch_radius_m": 0.39}
DYN["load"]["coal_kg_per_m"] = 100.0
DYN["damping"] = {"ratio": 0.01}
DYN["tension"] = {"pretension_n": 200e3}

STEADY_S = 2.0  # run length (s); whole tooth periods of the last second are averaged
DYN_S = 0.8
DYN_RATE = 4000.0
DYN_STEP = 2.5e-5  # small steps: backward Euler's own damping omega h / 2 stays ~0.003


def _changed(base: dict, **changes) -> dict:
    """A copy of ``base`` with ``a__b__c=value`` changes (a ``None`` value deletes the key)."""
    d = copy.deepcopy(base)
    for path, value in changes.items():
        keys = path.split("__")
        node = d
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        if value is None:
            node.pop(keys[-1], None)
        else:
            node[keys[-1]] = value
    return d


def _conv(d: dict) -> Conveyor:
    return Conveyor.from_dict(d, source="test")


# --------------------------------------------------------------------- the schema walk
def _model_of(annotation) -> type[BaseModel] | None:
    """The pydantic model inside an annotation (``M``, ``M | None``, ``list[M]``), else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType, list):
        for arg in typing.get_args(annotation):
            found = _model_of(arg)
            if found is not None:
                return found
    return None


def schema_fields(model: type[BaseModel] = ConveyorSpec, prefix: str = "") -> list[str]:
    """Dotted paths of every leaf field of ``model`` (``element[].mass_kg`` for list items)."""
    out = []
    for name, info in model.model_fields.items():
        sub = _model_of(info.annotation)
        is_list = typing.get_origin(info.annotation) is list
        path = f"{prefix}{name}"
        if sub is None:
            out.append(path)
        else:
            out.extend(schema_fields(sub, f"{path}[]." if is_list else f"{path}."))
    return out


#: Fields that by design do not act on the prototype, with the reason.
NO_EFFECT = {
    "name": "a label: written to the recording's metadata, no physics",
    "description": "free text: no physics",
    "sources": "where the values come from: no physics",
    "estimator.time_update": "how chainwatch's estimator predicts: not the face's physics",
    "estimator.friction_speed_m_s": "a setting of that prediction: not the face's physics",
}


# --------------------------------------------------------------------- measurements
def _run(d: dict, duration_s: float = STEADY_S, **kw):
    return simulate(_conv(d), duration_s, **kw)


def _window(rec, duration_s: float) -> np.ndarray:
    """The last whole periods of the polygon (tooth) frequency within the last second: the
    chain speed and tensions pulse at z omega, so means over whole periods are steady values."""
    conv = Conveyor.from_dict(rec.metadata["conveyor"])
    period = 2 * math.pi / (conv.spec.sprocket.teeth * conv.spec.drives.head.speed_rad_s)
    span = period * max(1, math.floor(1.0 / period)) if period < 1.0 else 1.0
    return rec.time > duration_s - span + 1e-9


def _steady(rec, duration_s: float = STEADY_S, side: str = "left") -> np.ndarray:
    """Mean true tension (N) at every contact point over the steady window."""
    return rec.true_tensions(side)[_window(rec, duration_s)].mean(axis=0)


def _steady_torques(rec, duration_s: float = STEADY_S) -> np.ndarray:
    sel = _window(rec, duration_s)
    return np.array([rec.true_drive["torque_head"][sel].mean(),
                     rec.true_drive["torque_tail"][sel].mean()])


def _strand_slopes(conv: Conveyor, tension: np.ndarray,
                   positions: np.ndarray | None = None) -> np.ndarray:
    """Least-squares slopes (N/m) of the tension against position on the carrying and return
    strands, away from the sprocket elements."""
    x = conv.contact_point_positions_m if positions is None else positions
    ell = conv.element_lengths_m
    h, big_l = conv.head_position_m, conv.loop_length_m
    xs = conv.contact_point_positions_m
    carrying = (xs > ell[0]) & (xs < h - ell[conv.n // 2])
    ret = (xs > h + ell[conv.n // 2]) & (xs < big_l - ell[0])
    out = []
    for m in (carrying, ret):
        assert m.sum() >= 3, "too few contact points on a strand for a slope"
        out.append(np.polyfit(x[m], tension[m], 1)[0])
    return np.array(out)


def _expected_slopes(conv: Conveyor) -> np.ndarray:
    """Coulomb resistance per metre of each strand, one chain (N/m), from the description."""
    spec = conv.spec
    moving = spec.chain.mass_per_m_kg + (
        spec.load.scraper_mass_kg / spec.load.scraper_spacing_m / spec.num_chains)
    coal = spec.load.coal_kg_per_m / spec.num_chains
    fr = spec.friction
    mu_c = fr.chain_trough if fr.chain_trough_carrying is None else fr.chain_trough_carrying
    mu_r = fr.chain_trough if fr.chain_trough_return is None else fr.chain_trough_return
    return GRAVITY * np.array([mu_c * moving + fr.coal_trough * coal, mu_r * moving])


def _pinned_mode(conv: Conveyor) -> tuple[float, float]:
    """(frequency Hz, damping ratio) of the lowest mode of the linear ring (eqs 1-4) with the
    sprocket elements 1 and n/2+1 held: the exact complex eigenvalue of its K, C, M."""
    a = conv.element_arrays()
    n = conv.n

    def ring(k: np.ndarray) -> np.ndarray:
        mat = np.zeros((n, n))
        for i in range(n):
            j = (i + 1) % n
            mat[i, i] += k[i]
            mat[j, j] += k[i]
            mat[i, j] -= k[i]
            mat[j, i] -= k[i]
        return mat

    free = [i for i in range(n) if i not in (0, n // 2)]
    kk = ring(a.stiffness_n_per_m)[np.ix_(free, free)]
    cc = ring(a.damping_n_s_per_m)[np.ix_(free, free)]
    minv = np.diag(1.0 / a.mass_kg[free])
    m = len(free)
    big = np.block([[np.zeros((m, m)), np.eye(m)], [-minv @ kk, -minv @ cc]])
    lam = sla.eigvals(big)
    lam = lam[lam.imag > 1.0]
    low = lam[np.argmin(np.abs(lam))]
    return abs(low) / (2 * math.pi), -low.real / abs(low)


def _ringing(d: dict, f_pred: float) -> tuple[float, float]:
    """(peak frequency Hz, damping ratio) of the prototype's carrying-strand ringing near
    ``f_pred`` after a quick start-up with prescribed drive speeds."""
    conv = _conv(d)
    rec = simulate(conv, DYN_S, DYN_RATE, drives=DriveOptions(mode="prescribed"),
                   max_step_s=DYN_STEP)
    sel = rec.time > 0.03
    t = rec.time[sel]
    x = rec.true_tensions("left")[sel][:, : conv.n // 2]
    x = x - x.mean(axis=0)
    pad = 8 * x.shape[0]
    spec = (np.abs(np.fft.rfft(x * np.hanning(x.shape[0])[:, None], n=pad, axis=0)) ** 2).sum(1)
    fp = np.fft.rfftfreq(pad, 1 / DYN_RATE)
    win = (fp > 0.8 * f_pred) & (fp < 1.2 * f_pred)
    f_peak = float(fp[win][np.argmax(spec[win])])
    band = np.fft.rfft(x, axis=0)
    fb = np.fft.rfftfreq(x.shape[0], 1 / DYN_RATE)
    band[(fb < 0.88 * f_peak) | (fb > 1.12 * f_peak)] = 0
    y = np.fft.irfft(band, n=x.shape[0], axis=0)
    energy = (y**2).sum(axis=1)
    early = energy[(t > 0.08) & (t < 0.18)].mean()
    late = energy[(t > 0.28) & (t < 0.38)].mean()
    zeta = math.log(early / late) / (2 * 2 * math.pi * f_peak * 0.2)
    return f_peak, zeta


_CACHE: dict = {}


def _cached(key: str, make: Callable):
    if key not in _CACHE:
        _CACHE[key] = make()
    return _CACHE[key]


def _base_steady():
    return _cached("steady", lambda: _run(BASE))


def _base_ringing():
    return _cached("ringing", lambda: (_pinned_mode(_conv(DYN)), _ringing(DYN, _pinned_mode(
        _conv(DYN))[0])))


# --------------------------------------------------------------------- the checks
def check_slopes(**changes) -> Callable[[], None]:
    """Steady strand slopes equal the described Coulomb resistance per metre (4 %)."""

    def run() -> None:
        d = _changed(BASE, **changes)
        conv = _conv(d)
        got = _strand_slopes(conv, _steady(_run(d)))
        want = _expected_slopes(conv)
        base_want = _expected_slopes(_conv(BASE))
        assert np.all(np.abs(got / want - 1) < 0.04), (got, want)
        if not np.allclose(want, base_want, rtol=0.1):
            # the change is one the check can see: ignoring it would miss by > 10 %
            assert np.any(np.abs(got / base_want - 1) > 0.1)

    return run


def check_positions(**changes) -> Callable[[], None]:
    """Element lengths: the steady tension is linear in the described contact-point positions
    with the described slopes (4 %), and measurably not in the uniform positions L (i - 1/2) / n."""

    def run() -> None:
        d = _changed(BASE, **changes)
        conv = _conv(d)
        assert not conv.uniform_lengths
        tension = _steady(_run(d))
        want = _expected_slopes(conv)
        got = _strand_slopes(conv, tension)
        assert np.all(np.abs(got / want - 1) < 0.04), (got, want)
        uniform = (np.arange(1, conv.n + 1) - 0.5) * conv.loop_length_m / conv.n
        wrong = _strand_slopes(conv, tension, uniform)
        assert np.max(np.abs(wrong / want - 1)) > 0.1, (wrong, want)

    return run


def check_total_torque(**changes) -> Callable[[], None]:
    """Steady head + tail torque = mean polygon radius x total Coulomb resistance (2 %), and
    the change from the base follows the description."""

    def predicted(conv: Conveyor) -> float:
        a = math.pi / (2 * conv.spec.sprocket.teeth)
        r_mean = conv.pitch_radius_m * math.sin(a) / a
        f_total = conv.spec.num_chains * conv.chain_speed_m_s * float(
            np.sum(conv.element_arrays().resistance_n_s_per_m))
        return r_mean * f_total

    def run() -> None:
        d = _changed(BASE, **changes)
        got = _steady_torques(_run(d)).sum()
        base = _steady_torques(_base_steady()).sum()
        want, want_base = predicted(_conv(d)), predicted(_conv(BASE))
        assert abs(got / want - 1) < 0.02, (got, want)
        assert abs((got / base) / (want / want_base) - 1) < 0.01
        assert abs(want / want_base - 1) > 0.03, "the change must be visible in the torque"

    return run


def check_mode(**changes) -> Callable[[], None]:
    """The carrying strand rings at the linear model's held-sprocket frequency (4 %), which the
    change moves by more than 10 %."""

    def run() -> None:
        d = _changed(DYN, **changes)
        f_pred, _ = _pinned_mode(_conv(d))
        (f_base, _), _ = _base_ringing()
        assert abs(f_pred / f_base - 1) > 0.1
        f_got, _ = _ringing(d, f_pred)
        assert abs(f_got / f_pred - 1) < 0.04, (f_got, f_pred)

    return run


def check_damping(**changes) -> Callable[[], None]:
    """The ringing's damping ratio grows as the linear model's, within -20 %..+60 %: the
    prototype's sprocket tooth contacts and scrapers have damping beta k as well, which the
    held-sprocket model leaves out, so it damps a little more than the model says."""

    def run() -> None:
        d = _changed(DYN, **changes)
        f_pred, z_pred = _pinned_mode(_conv(d))
        (_, z_base_pred), (_, z_base) = _base_ringing()
        _, z_got = _ringing(d, f_pred)
        dz_pred, dz_got = z_pred - z_base_pred, z_got - z_base
        assert dz_pred > 0.005
        assert 0.8 * dz_pred < dz_got < 1.6 * dz_pred, (dz_got, dz_pred)

    return run


def check_pretension() -> None:
    """A pretension change shifts every steady tension by the change (0.5 %)."""
    d = _changed(BASE, tension__pretension_n=90e3)
    shift = _steady(_run(d)) - _steady(_base_steady())
    assert np.all(np.abs(shift / 30e3 - 1) < 0.005), shift


def check_resistance_jump(index: int = 4, moved_from: int | None = None) -> Callable[[], None]:
    """An element's resistance override f_j: the steady tension across its place jumps by
    (f_j - f_j, base) v0 more than without it (3 %), and across no other place.

    The jump is read from contact point j-2 to j+1: the prototype's sensors read between the
    bodies, which with two bodies per element sit on the contact points, so a reading there
    averages the links either side and takes half a boundary body's resistance."""

    def jumps(tension: np.ndarray) -> np.ndarray:
        return tension - np.roll(tension, 1)  # [e - 1]: the jump across element e (1-based)

    def run() -> None:
        f_j = 3.0e4
        d = _changed(BASE, element=[{"index": index, "resistance_n_s_per_m": f_j}])
        conv = _conv(d)
        n = conv.n
        base_f = _conv(BASE).element_arrays().resistance_n_s_per_m
        v0 = conv.chain_speed_m_s
        want = (f_j - base_f[index - 1]) * v0
        dj = jumps(_steady(_run(d)) - _steady(_base_steady()))
        near = [(index - 2 + k) % n for k in range(3)]  # elements j-1, j, j+1
        assert abs(dj[near].sum() / want - 1) < 0.03, (dj[near].sum(), want)
        # nor the sprocket elements and their neighbours, where the drive forces act
        drives = [n - 1, 0, 1, n // 2 - 1, n // 2, n // 2 + 1]
        far = np.delete(dj, sorted(set(near + drives)))
        assert np.all(np.abs(far) < 0.01 * want), far
        if moved_from is not None:
            ref = _changed(BASE, element=[{"index": moved_from, "resistance_n_s_per_m": f_j}])
            ref_dj = jumps(_steady(_run(ref)) - _steady(_base_steady()))
            old = [(moved_from - 2 + k) % n for k in range(3)]
            assert abs(ref_dj[old].sum() / ((f_j - base_f[moved_from - 1]) * v0) - 1) < 0.03
            assert abs(dj[old].sum()) < 0.01 * want

    return run


def check_torque_share() -> None:
    """The steady head : tail torques split as the shares (3 %)."""
    d = _changed(BASE, drives__head__torque_share=1.0, drives__tail__torque_share=3.0)
    tau = _steady_torques(_run(d))
    assert abs(tau[0] / tau[1] / (1 / 3) - 1) < 0.03, tau
    base = _steady_torques(_base_steady())
    assert abs(base[0] / base[1] / 2.0 - 1) < 0.03, base


def check_speed() -> None:
    """The drives settle at the described speed (0.5 %)."""
    d = _changed(BASE, drives__head__speed_rad_s=1.5, drives__tail__speed_rad_s=1.5)
    rec = _run(d)
    sel = _window(rec, STEADY_S)
    for key in ("speed_head", "speed_tail"):
        assert abs(rec.true_drive[key][sel].mean() / 1.5 - 1) < 0.005


#: Speed fraction at t / ramp = 0.25, 0.5, 0.75 of each shape: (1 - cos(pi x)) / 2, x and
#: 10 x^3 - 15 x^4 + 6 x^5 evaluated by hand.
RAMP_VALUES = {
    "smooth": (0.1464466, 0.5, 0.8535534),
    "linear": (0.25, 0.5, 0.75),
    "s-curve": (0.1035156, 0.5, 0.8964844),
}


def check_ramp(drive: str, field: str) -> Callable[[], None]:
    """With prescribed speeds, ``drive`` follows omega0 w(t / ramp_s) of its own ramp and
    shape, the other drive its own."""

    def run() -> None:
        other = "tail" if drive == "head" else "head"
        if field == "ramp_s":
            changes = {f"drives__{drive}__ramp_s": 0.6}
            shape = "smooth"
        else:
            changes = {f"drives__{drive}__ramp_shape": "s-curve"}
            shape = "s-curve"
        d = _changed(BASE, **changes)
        d["drives"][other]["ramp_shape"] = "linear"
        conv = _conv(d)
        rec = simulate(conv, 0.8, 1000.0, drives=DriveOptions(mode="prescribed"))
        omega0 = conv.spec.drives.head.speed_rad_s
        for side, ramp, sh in ((drive, getattr(conv.spec.drives, drive).ramp_s, shape),
                               (other, getattr(conv.spec.drives, other).ramp_s, "linear")):
            speed = rec.true_drive[f"speed_{side}"]
            for x, w in zip((0.25, 0.5, 0.75), RAMP_VALUES[sh], strict=True):
                k = round(x * ramp * 1000)
                assert speed[k] == pytest.approx(omega0 * w, rel=1e-6, abs=1e-9), (side, x)
            assert speed[round(ramp * 1000) + 10] == pytest.approx(omega0, rel=1e-9)

    return run


def check_sensor_points(side: str) -> Callable[[], None]:
    """The measured columns sit at the listed points: true tension there plus the noise."""

    def run() -> None:
        points = [3, 9, 14]
        d = _changed(BASE, **{f"sensors__{side}": points})
        rec = _run(d, 0.6)
        assert list(rec.sensor_points[side]) == points
        resid = rec.measured_tension[side] - rec.true_tensions(side)[:, [p - 1 for p in points]]
        assert np.all(np.abs(resid.std(axis=0) / 500.0 - 1) < 0.15)
        assert np.all(np.abs(resid.mean(axis=0)) < 100.0)

    return run


def check_noise() -> None:
    """The measurement noise has the described deviation (10 %)."""
    d = _changed(BASE, sensors__noise_n=3000.0)
    rec = _run(d, 0.6)
    pts = [p - 1 for p in rec.sensor_points["left"]]
    resid = rec.measured_tension["left"] - rec.true_tensions("left")[:, pts]
    assert np.all(np.abs(resid.std(axis=0) / 3000.0 - 1) < 0.1)


def check_offset() -> None:
    """A sensor's described zero offset is in its readings (the estimator subtracts it)."""
    d = _changed(BASE, sensors__offset_n={"tension_left_8": 4000.0, "tension_right_5": -3000.0})
    rec = _run(d, 0.6)
    for side, want in (("left", {8: 4000.0}), ("right", {5: -3000.0})):
        pts = list(rec.sensor_points[side])
        resid = rec.measured_tension[side] - rec.true_tensions(side)[:, [p - 1 for p in pts]]
        for j, p in enumerate(pts):
            assert abs(resid[:, j].mean() - want.get(p, 0.0)) < 100.0, (side, p)


def check_rate() -> None:
    """Without an explicit rate the recording is sampled at the described rate."""
    d = _changed(BASE, sensors__sample_rate_hz=800.0)
    rec = simulate(_conv(d), 0.5)
    assert rec.time.size == 401
    assert np.allclose(np.diff(rec.time), 1 / 800.0)


def check_quantum(**changes) -> Callable[[], None]:
    """Readings are quantised in steps of the breaking force / 2^16 (the default converter)."""

    def run() -> None:
        d = _changed(BASE, **changes)
        conv = _conv(d)
        q = conv.spec.chain.mbf_n / 2**16
        q_base = _conv(BASE).spec.chain.mbf_n / 2**16
        assert abs(q / q_base - 1) > 0.2
        got = _run(d, 0.3).measured_tension["left"]
        steps = got / q
        assert np.allclose(steps, np.round(steps), atol=1e-6)
        base_steps = got / q_base
        assert not np.allclose(base_steps, np.round(base_steps), atol=1e-3)

    return run


def check_labels(field: str) -> Callable[[], None]:
    """A label (or an estimator setting) changes nothing the prototype computes."""

    def run() -> None:
        value = {"name": "renamed", "description": "other text",
                 "sources": {"chain": "somewhere else"}, "estimator.time_update": "coulomb",
                 "estimator.friction_speed_m_s": 0.05}[field]
        d = _changed(BASE, **{field.replace(".", "__"): value})
        a = _run(d, 0.4, seed=3)
        b = _run(BASE, 0.4, seed=3)
        assert np.array_equal(a.true_tensions("left"), b.true_tensions("left"))
        assert np.array_equal(a.measured_tension["left"], b.measured_tension["left"])

    return run


def check_num_chains() -> None:
    """One chain carries all the coal and flights: the strand slopes follow (4 %)."""
    check_slopes(num_chains=1, sensors__right=[])()
    rec = _run(_changed(BASE, num_chains=1, sensors__right=[]), 0.3)
    assert set(rec.true_tension) == {"left"}


def check_n_elements() -> None:
    """Another discretisation: n contact points, the same strand slopes (4 %)."""
    check_slopes(n_elements=24)()
    rec = _run(_changed(BASE, n_elements=24), 0.3)
    assert rec.true_tensions("left").shape[1] == 24


def check_stiffness_overrides() -> None:
    """Stiffer links on the carrying strand (elements 2..11) raise its frequency as the model's."""
    k = 2.25 * 1.9e8 / (40.0 / 24)
    check_mode(element=[{"index": j, "stiffness_n_per_m": k} for j in range(2, 12)])()


def check_broken_link() -> None:
    """A zero-stiffness override is a broken link: it carries nothing (read at its contact
    point while the chain has moved less than a quarter element) while the drives pull."""
    d = _changed(BASE, element=[{"index": 6, "stiffness_n_per_m": 0.0}])
    rec = _run(d, 0.4)
    tension = rec.true_tensions("left")
    assert np.all(tension[1:, 5] == 0.0)
    assert tension[-1].max() > 1e3


def check_damping_overrides() -> None:
    """More damping on the carrying strand's links damps its ringing as the model says."""
    c = 4 * 0.01 * 2 / _conv(DYN).first_elastic_omega_rad_s * 1.9e8 / (40.0 / 24)
    check_damping(element=[{"index": j, "damping_n_s_per_m": c} for j in range(2, 12)])()


CHECKS: dict[str, Callable[[], None]] = {
    "name": check_labels("name"),
    "description": check_labels("description"),
    "sources": check_labels("sources"),
    "estimator.time_update": check_labels("estimator.time_update"),
    "estimator.friction_speed_m_s": check_labels("estimator.friction_speed_m_s"),
    "n_elements": check_n_elements,
    "num_chains": check_num_chains,
    "chain.wire_diameter_m": check_quantum(chain__wire_diameter_m=0.030),
    "chain.pitch_m": check_total_torque(chain__pitch_m=0.200),
    "chain.mass_per_m_kg": check_slopes(chain__mass_per_m_kg=100.0),
    "chain.axial_stiffness_n": check_mode(chain__axial_stiffness_n=2.25 * 1.9e8),
    "chain.grade_mpa": check_quantum(chain__grade_mpa=1200.0),
    "chain.breaking_force_n": check_quantum(chain__breaking_force_n=5.0e6),
    "geometry.loop_length_m": check_total_torque(geometry__loop_length_m=64.0),
    "geometry.element_length_m": check_total_torque(geometry__loop_length_m=None,
                                                    geometry__element_length_m=4.0),
    "geometry.sprocket_element_length_m": check_positions(
        geometry__sprocket_element_length_m=7.0),
    "damping.ratio": check_damping(damping__ratio=0.03),
    "damping.coefficient_n_s_per_m": check_damping(
        damping={"coefficient_n_s_per_m": 5.0e4}),
    "sprocket.teeth": check_total_torque(sprocket__teeth=5),
    "sprocket.pitch_radius_m": check_total_torque(sprocket__pitch_radius_m=0.5),
    "drives.head.speed_rad_s": check_speed,
    "drives.tail.speed_rad_s": check_speed,
    "drives.head.ramp_s": check_ramp("head", "ramp_s"),
    "drives.tail.ramp_s": check_ramp("tail", "ramp_s"),
    "drives.head.ramp_shape": check_ramp("head", "ramp_shape"),
    "drives.tail.ramp_shape": check_ramp("tail", "ramp_shape"),
    "drives.head.torque_share": check_torque_share,
    "drives.tail.torque_share": check_torque_share,
    "load.coal_kg_per_m": check_slopes(load__coal_kg_per_m=400.0),
    "load.scraper_mass_kg": check_slopes(load__scraper_mass_kg=200.0),
    "load.scraper_spacing_m": check_slopes(load__scraper_spacing_m=3.0),
    "friction.chain_trough": check_slopes(friction__chain_trough=0.6),
    "friction.chain_trough_carrying": check_slopes(friction__chain_trough_carrying=0.7),
    "friction.chain_trough_return": check_slopes(friction__chain_trough_return=0.7),
    "friction.coal_trough": check_slopes(friction__coal_trough=0.8),
    "tension.pretension_n": check_pretension,
    "sensors.left": check_sensor_points("left"),
    "sensors.right": check_sensor_points("right"),
    "sensors.noise_n": check_noise,
    "sensors.offset_n": check_offset,
    "sensors.sample_rate_hz": check_rate,
    "element[].index": check_resistance_jump(index=11, moved_from=4),
    "element[].length_m": check_positions(element=[{"index": 4, "length_m": 8.0}]),
    "element[].mass_kg": check_mode(element=[{"index": 6, "mass_kg": 3000.0}]),
    "element[].stiffness_n_per_m": check_stiffness_overrides,
    "element[].damping_n_s_per_m": check_damping_overrides,
    "element[].resistance_n_s_per_m": check_resistance_jump(index=4),
}

#: Extra checks of a field beyond its entry in CHECKS.
EXTRA: dict[str, Callable[[], None]] = {
    "element[].stiffness_n_per_m (0: broken)": check_broken_link,
    "chain.mass_per_m_kg (frequency)": check_mode(chain__mass_per_m_kg=150.0),
    "load.coal_kg_per_m (frequency)": check_mode(load__coal_kg_per_m=400.0),
}


def test_every_field_has_a_check():
    """Every leaf field of the schema is checked or listed with a reason; nothing stale."""
    fields = set(schema_fields())
    assert "element[].resistance_n_s_per_m" in fields and "drives.head.ramp_shape" in fields
    missing = fields - set(CHECKS)
    assert not missing, f"fields without a check in {__file__}: {sorted(missing)}"
    stale = set(CHECKS) - fields
    assert not stale, f"checks of fields the schema no longer has: {sorted(stale)}"
    assert set(NO_EFFECT) <= fields
    for field in NO_EFFECT:
        assert CHECKS[field].__qualname__.startswith("check_labels")


@pytest.mark.parametrize("field", sorted(CHECKS))
def test_field_is_honoured(field):
    CHECKS[field]()


@pytest.mark.parametrize("what", sorted(EXTRA))
def test_extra(what):
    EXTRA[what]()
