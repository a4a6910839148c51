"""Model building and exact discretisation cost, against scipy.signal.cont2discrete.

Prints the wall time of assembling A, B (sparse), of our ZOH and of scipy's cont2discrete('zoh')
for the shipped presets, and their ratio.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.signal as ss

from chainwatch.conveyor import load_conveyor
from chainwatch.discretise import zoh
from chainwatch.model import ChainModel


def _best(fn, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    for name in ("paper_lab", "field_300m"):
        model = ChainModel.from_conveyor(load_conveyor(name))
        t_build = _best(lambda m=model: (m.A, m.B))
        a, b = model.A.toarray(), model.B.toarray()
        c = np.zeros((1, a.shape[0]))
        d = np.zeros((1, 2))
        t_ours = _best(lambda a=a, b=b: zoh(a, b, 1e-3))
        t_scipy = _best(
            lambda a=a, b=b, c=c, d=d: ss.cont2discrete((a, b, c, d), 1e-3, method="zoh")
        )
        print(
            f"{name:11s} 2n={a.shape[0]}: assemble A,B {t_build * 1e3:.2f} ms; "
            f"zoh {t_ours * 1e3:.2f} ms vs scipy cont2discrete {t_scipy * 1e3:.2f} ms "
            f"(ratio {t_scipy / t_ours:.2f}x)"
        )


if __name__ == "__main__":
    main()
