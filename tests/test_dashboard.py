"""The monitor's dashboard in a real headless browser: the conveyor page loads with no console
error, its tension view updates while a recording with a breakage is replayed, the alarm
appears within 2 s of the fault's sample being published, acknowledging it in the page
changes its state in the store; the fleet page lists the conveyor.  Screenshots are left in
out/screenshots (tests/_browser.py)."""

from __future__ import annotations

import threading
import time
from datetime import datetime

from _browser import SCREENSHOTS, playwright_and_chromium
from _golden import recording, specs
from _live import broker
from chainwatch.monitor.broker import free_port
from chainwatch.monitor.config import config_from_dict
from chainwatch.monitor.service import Monitor
from chainwatch.monitor.store import AlarmStore
from chainwatch.recording import write_recording

SPECS = {s["name"]: s for s in specs()}
FAULT_S = 3.01  # the golden q15_f0 breakage (left point 37)


def test_dashboard_shows_the_alarm_live_and_acknowledges_it(paper_lab_det15, tmp_path):
    sync_api, exe = playwright_and_chromium()
    det = paper_lab_det15
    rec = recording(SPECS["q15_f0"], det)
    write_recording(rec, tmp_path / "run.parquet")
    mq = broker(tmp_path / "broker")
    port = free_port()
    pts = ",".join(map(str, det.sensors["left"]))
    cfg = config_from_dict({
        "monitor": {"name": "m1", "http": f"127.0.0.1:{port}", "heartbeat_s": 0.2},
        "mqtt": {"url": mq.url, "protocol": mq.protocol},
        # cw-00 (at 2 x) raises its alarm first: the page's (cw-01's) is a running monitor's
        "conveyor": [{"id": cid, "conveyor": "paper_lab", "sensors": [pts, f"right:{pts}"],
                      "source": "replay", "recording": str(tmp_path / "run.parquet"),
                      "speed": speed} for cid, speed in (("cw-00", 2.0), ("cw-01", 1.0))]},
        base_dir=tmp_path)
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []
    with AlarmStore(tmp_path / "alarms.sqlite") as store, \
            sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(exe), args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        mon = Monitor(cfg, store, detectors={"cw-00": det, "cw-01": det}, replay_paused=True)
        mon.start()
        th = threading.Thread(target=mon.run, daemon=True)
        th.start()
        try:
            page.goto(f"http://127.0.0.1:{port}/conveyor/cw-01", wait_until="load")
            page.wait_for_function("document.getElementById('state') !== null")
            # cw-00 first, until its alarm is in: the page's alarm is a running monitor's
            # (the first classification in a fresh checkout compiles its kernels)
            mon.resume_replays(["cw-00"])
            deadline = time.time() + 120
            while not store.alarms(conveyor="cw-00") and time.time() < deadline:
                time.sleep(0.05)
            mon.resume_replays(["cw-01"])  # the page is up: the face starts publishing
            while "cw-01" not in mon.replay_started:
                time.sleep(0.01)
            started = mon.replay_started["cw-01"]
            page.wait_for_function("Number(document.body.dataset.tensionUpdates) >= 5",
                                   timeout=20_000)
            page.wait_for_selector(".alarm-row", timeout=30_000)
            shown = time.time()
            fault_published = started + FAULT_S  # speed 1: the fault's frame is due then
            delay = shown - fault_published
            stored = store.alarms(conveyor="cw-01")
            assert len(store.alarms(conveyor="cw-00")) == 1  # the other conveyor's, earlier
            in_store = (datetime.fromisoformat(stored[0].raised_at).timestamp() - fault_published
                        if stored else float("nan"))
            r = mon.runners["cw-01"]
            print(f"alarm on the page {delay:.3f} s after the fault's sample was published "
                  f"(in the store after {in_store:.3f} s; the monitor's newest sample "
                  f"{time.time() - (r.last_sample_unix or 0):.3f} s old, its data at "
                  f"{(r.last_sample_unix or 0) - started:.3f} s)")
            assert delay <= 2.0
            row = page.locator(".alarm-row").first
            assert "breakage" in row.inner_text() and "left point 37" in row.inner_text()
            page.screenshot(path=str(SCREENSHOTS / "dashboard_conveyor_alarm.png"),
                            full_page=True)
            aid = row.get_attribute("data-id")
            page.fill("#who", "shift lead")
            page.click(f"button[data-ack='{aid}']")
            page.wait_for_selector(f".alarm-row[data-id='{aid}'] td.acknowledged",
                                   timeout=10_000)
            stored = store.get(aid)
            assert stored.state == "acknowledged" and stored.acknowledged_by == "shift lead"
            page.screenshot(path=str(SCREENSHOTS / "dashboard_conveyor_acked.png"),
                            full_page=True)
            page.goto(f"http://127.0.0.1:{port}/", wait_until="load")
            page.wait_for_function("Number(document.body.dataset.updates) >= 1")
            text = page.inner_text("#fleet")
            assert "cw-00" in text and "cw-01" in text and "alarm" in text
            page.screenshot(path=str(SCREENSHOTS / "dashboard_fleet.png"), full_page=True)
        finally:
            browser.close()
            mon.stop()
            th.join(30)
            mon.close()
            mq.stop()
    assert errors == []
