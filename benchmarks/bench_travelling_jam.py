"""Cost of the travelling-jam GLR (``chainwatch.detection.bank.glr_fit_travelling_jam``).

The calibration measures the travelling template's one-side kappa at every nominal instant
(every 0.5 s of every run, both chain sides, two spans): about 7300 fits for 16 x 60 s runs.
The templates depend on the spans only relative to the instant, so the calibration keeps them
(``cache=``) and each later fit is one product with the data.  This prints the time of a fit
afresh and with the kept templates, and their ratio, on a bank of paper_lab's size at
``bank_step = 3`` (392 jam hypotheses, 49 positions x 2 sides x 4 scraper phases, 60-sample
signatures, 30 tension channels and 2 drive ones), random signatures and data.  It checks that
both give the same statistic.
"""

from __future__ import annotations

import time

import numpy as np

from chainwatch.detection.bank import Bank, glr_fit_travelling_jam


def _bank(rng: np.random.Generator) -> Bank:
    points = np.arange(1, 147, 3)
    rows = [(side, int(p), ph) for side in ("left", "right") for p in points for ph in range(4)]
    h = len(rows)
    return Bank(np.array(["jam"] * h), np.array([r[0] for r in rows]),
                np.array([r[1] for r in rows], dtype=np.int64),
                np.full(h, -1, dtype=np.int64), rng.standard_normal((h, 60, 32)),
                np.ones(h), 1e-3, {"onsets_s": [0.0, 0.3, 0.6, 0.9], "step": 3},
                np.array([r[2] for r in rows], dtype=np.int64))


def main() -> None:
    rng = np.random.default_rng(4)
    bank = _bank(rng)
    travel, n = (0.00657, 8.11), 146  # paper_lab: points a sample at 1 m/s, scraper spacing
    w = rng.standard_normal((60000, 32))
    cols = np.r_[0:15, 30:32]  # one chain side's tension channels and the drives
    span, base = 1500, 500

    def fit(tau: int, cache: dict | None):
        return glr_fit_travelling_jam(bank, w, (tau - base - 10, tau - 10), tau, tau + span,
                                      np.array([tau]), travel, n, channels=cols, signed=True,
                                      cache=cache)

    taus = 3000 + 500 * np.arange(40)
    t0 = time.perf_counter()
    fresh = [fit(int(t), None) for t in taus[:4]]
    t_fresh = (time.perf_counter() - t0) / 4
    cache: dict = {}
    fit(int(taus[0]), cache)
    t0 = time.perf_counter()
    kept = [fit(int(t), cache) for t in taus]
    t_kept = (time.perf_counter() - t0) / taus.size
    for a, b in zip(fresh, kept[:4], strict=True):
        assert np.allclose(a.lam, b.lam, rtol=1e-12, atol=0.0)
    print(f"travelling-jam GLR, {int((bank.kind == 'jam').sum())} jam hypotheses, "
          f"{span / 1000:g} s span, one side ({cols.size} channels)")
    print(f"  afresh        {t_fresh * 1e3:9.1f} ms a fit")
    print(f"  kept template {t_kept * 1e3:9.2f} ms a fit   ratio {t_fresh / t_kept:7.0f} x")
    print(f"  a 16 x 60 s calibration (~7300 fits): {7300 * t_fresh / 60:.0f} min afresh, "
          f"{7300 * t_kept:.0f} s kept")


if __name__ == "__main__":
    main()
