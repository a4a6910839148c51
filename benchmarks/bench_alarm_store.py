"""Cost of one committed monitor step in the alarm store (chainwatch.monitor.store).

A step is :meth:`AlarmStore.record_step`: the conveyor's resume record, and with
``--alarm-every`` one new alarm (and its outbox row) every that many steps, in one transaction.
Timed on SQLite as the store runs by default (WAL, ``synchronous=FULL``: an fsync a commit)
against the same store with ``durable=False`` in the same process (the baseline:
``synchronous=NORMAL``, no fsync at commit; safe for a killed process, not for a power cut),
and on the PostgreSQL server at 127.0.0.1:5432 when it answers (both ways). Best of
``--repeats``, ms a step, and steps a second: the monitor's commit rate must stay below that
(commit every frame only if the frame rate allows, else every few frames).
Run: ``python benchmarks/bench_alarm_store.py``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _store_helpers import MACHINE_PG, fresh_schema, make_alarm
from chainwatch.errors import StoreError
from chainwatch.monitor.store import AlarmStore, NewAlarm


def _steps(store: AlarmStore, n: int, alarm_every: int) -> float:
    """Seconds for ``n`` steps of a new conveyor."""
    conveyor = uuid.uuid4().hex[:8]
    t0 = time.perf_counter()
    for k in range(n):
        new = [NewAlarm(make_alarm(0.01 * k), k, 1.0)] if alarm_every and k % alarm_every == 0 \
            else []
        store.record_step(conveyor, new, sample_time_s=0.02 * k, sequence=k)
    return time.perf_counter() - t0


def _best_ms(store: AlarmStore, n: int, alarm_every: int, repeats: int) -> float:
    return min(_steps(store, n, alarm_every) for _ in range(repeats)) / n * 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--alarm-every", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    args, _ = ap.parse_known_args()
    with tempfile.TemporaryDirectory() as folder:
        store = AlarmStore(Path(folder) / "full.db")
        full = _best_ms(store, args.steps, args.alarm_every, args.repeats)
        store.close()
        store = AlarmStore(Path(folder) / "normal.db", durable=False)
        normal = _best_ms(store, args.steps, args.alarm_every, args.repeats)
        store.close()
    print(f"sqlite FULL    {full:7.3f} ms a step ({1e3 / full:7.0f} steps/s)")
    print(f"sqlite NORMAL  {normal:7.3f} ms a step ({1e3 / normal:7.0f} steps/s); "
          f"FULL / NORMAL = {full / normal:.2f}")
    try:
        with fresh_schema(MACHINE_PG) as url:
            for durable in (True, False):
                with AlarmStore(url, durable=durable) as store:
                    pg = _best_ms(store, args.steps, args.alarm_every, args.repeats)
                print(f"postgresql{'' if durable else ' (synchronous_commit off)'}  "
                      f"{pg:7.3f} ms a step ({1e3 / pg:7.0f} steps/s); / sqlite FULL = "
                      f"{pg / full:.2f}")
    except (StoreError, ImportError, OSError) as exc:
        print(f"postgresql     not run: {exc}")
    except Exception as exc:  # the driver's own connection errors
        print(f"postgresql     not run: {type(exc).__name__}: {exc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
