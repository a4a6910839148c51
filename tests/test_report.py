"""`chainwatch report` and the plots it shares with `detect --plot` and `demo`.

The page is one file with nothing outside it (no network reference), holds its figures, its
alarm table is the alarms given, its map is over metres; the band of the distribution is the
observer's +- 2 sigma computed here independently from the observer's matrices; the
monitored-tension plot follows the alarm's point and the sensor markers sit at the measured
values (read back from the matplotlib artists); a real headless browser opens the page
offline without a console error and shows every figure.
"""

from __future__ import annotations

import base64
import html
import json
import re
import sys
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest
from click.testing import CliRunner

from _browser import SCREENSHOTS, playwright_and_chromium
from _shared import TINY_TOML
from chainwatch.checks import steady_running_tension, steady_running_torques
from chainwatch.cli import cli
from chainwatch.conveyor import load_conveyor
from chainwatch.detection.alarms import Alarm, write_alarms
from chainwatch.detection.commands.detect import plot_detection
from chainwatch.plots import monitored_figure, monitored_point, tension_map_figure
from chainwatch.recording import Recording, write_recording
from chainwatch.report import (
    AROUND_ALARM_S,
    EVEN_INSTANTS,
    distribution_instants,
    estimate_sigmas,
    instant_figure,
    measured_at,
    recording_before,
    tension_sigma,
)
from chainwatch.tdea import estimate_recording
from chainwatch.validate import validate_recording

matplotlib.use("Agg")

NOISE_N = 400.0
#: The stand-in fault's time in the tiny recording (s).
T_FAULT = 2.2


def steady_recording(conv, duration_s: float, seed: int, *, drop_at_s: float | None = None,
                     bias_at_s: float | None = None, rate_hz: float = 500.0) -> Recording:
    """A recording of ``conv`` in steady running (its left sensors): truth the model's steady
    running tension, readings the truth plus white noise (``NOISE_N``), drive torques the
    model's and speeds the described, with small white noise.  ``drop_at_s``: from then on the
    truth 8 kN lower at point 4 (a stand-in fault no sensor sees); ``bias_at_s``: from then on
    the second sensor reads 6 kN high (a sensor fault)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(rate_hz * duration_s)) / rate_hz
    truth = np.tile(steady_running_tension(conv), (t.size, 1))
    if drop_at_s is not None:
        truth[t >= drop_at_s, 3] -= 8e3
    pts = list(conv.spec.sensors.left)
    meas = truth[:, [p - 1 for p in pts]] + rng.normal(0.0, NOISE_N, (t.size, len(pts)))
    if bias_at_s is not None:
        meas[t >= bias_at_s, 1] += 6e3
    tq = steady_running_torques(conv)
    w = conv.spec.drives.head.speed_rad_s
    drive = {"torque_head": tq[0] + rng.normal(0.0, 20.0, t.size),
             "torque_tail": tq[1] + rng.normal(0.0, 20.0, t.size),
             "speed_head": w + rng.normal(0.0, 0.01, t.size),
             "speed_tail": w + rng.normal(0.0, 0.01, t.size)}
    true = {"left": truth}
    if conv.spec.num_chains == 2:
        true["right"] = truth.copy()
    return Recording(t, drive, {"left": pts}, {"left": meas}, true,
                     {"rate_hz": rate_hz, "conveyor_name": conv.name})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny conveyor (12 points, two chains, sensors 2 and 6 on the left chain) and a 3 s
    recording of it in steady running with a stand-in fault at ``T_FAULT``
    (:func:`steady_recording`), its estimates."""
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY_TOML)
    conv = load_conveyor(str(d / "tiny.toml"))
    rec = steady_recording(conv, 3.0, 7, drop_at_s=T_FAULT)
    path = write_recording(rec, d / "rec.parquet")
    est = estimate_recording(conv, rec)
    return SimpleNamespace(dir=d, conv=conv, rec=rec, est=est, path=path,
                           toml=str(d / "tiny.toml"))


def _alarms(conv) -> list[dict]:
    """Two alarms as `chainwatch detect --out` writes them: a located breakage and a baseline's
    alarm without a place."""
    a1 = Alarm(time=T_FAULT + 0.1, type="breakage", side="left", point=4, point_low=3, point_high=5,
               severity=8e3, severity_unit="N", confidence=0.91, onset=T_FAULT + 0.01,
               statistic={"name": "energy", "value": 40.0, "threshold": 12.5},
               subtype="breakage")
    a2 = Alarm(time=T_FAULT + 0.35, type="jam", side=None, point=None, point_low=None,
               point_high=None, severity=None, severity_unit=None, confidence=0.5,
               statistic={"name": "trend", "value": 3.0, "threshold": 2.0}, detector="trend")
    return [a1.as_json(), a2.as_json()]


@pytest.fixture(scope="module")
def written(tiny):
    """The report written by the command from an alarm file, PNGs in their own folder."""
    alarms = _alarms(tiny.conv)
    apath = tiny.dir / "alarms.jsonl"
    apath.write_text("".join(json.dumps(a) + "\n" for a in alarms))
    out = tiny.dir / "out" / "report.html"
    res = CliRunner().invoke(cli, ["report", tiny.toml, str(tiny.path), "--alarms", str(apath),
                                   "--out", str(out), "--png-dir", str(tiny.dir / "png")])
    assert res.exit_code == 0, res.output
    return SimpleNamespace(out=out, text=out.read_text(), alarms=alarms, output=res.output,
                           pngs=sorted((tiny.dir / "png").glob("report_*.png")))


class _Page(HTMLParser):
    """Every tag with its attributes, and the rows of the alarm table as cell texts."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str]]] = []
        self.rows: list[list[str]] = []
        self._table = self._cell = False

    def handle_starttag(self, tag, attrs):
        a = {k: v or "" for k, v in attrs}
        self.tags.append((tag, a))
        if tag == "table":
            self._table = a.get("id") == "alarms"
        elif self._table and tag == "tr" and "alarm-row" in a.get("class", ""):
            self.rows.append([])
        elif self._table and tag == "td" and self.rows:
            self._cell = True
            self.rows[-1].append("")

    def handle_endtag(self, tag):
        if tag == "td":
            self._cell = False
        elif tag == "table":
            self._table = False

    def handle_data(self, data):
        if self._cell:
            self.rows[-1][-1] += data


def _parse(text: str) -> _Page:
    p = _Page()
    p.feed(text)
    return p


def test_report_is_one_file_with_no_outside_reference(written):
    page = _parse(written.text)
    refs = [(tag, k, v) for tag, a in page.tags for k, v in a.items()
            if k in ("src", "href", "srcset", "data", "action", "poster")]
    assert refs, "the figures are images with a src"
    outside = [r for r in refs if not r[2].startswith(("data:", "#"))]
    assert outside == []
    assert not [a for tag, a in page.tags if tag == "script" and "src" in a]
    assert not [a for tag, a in page.tags
                if tag == "link" and not a.get("href", "").startswith("data:")]
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", written.text, re.I)
    assert "url(" not in written.text.lower()  # no CSS fetch either
    assert "@import" not in written.text


def test_report_holds_its_figures_and_the_same_pngs(written):
    imgs = re.findall(r'<img id="fig-([\w-]+)" alt="[^"]*" src="data:image/png;base64,([^"]+)"',
                      written.text)
    names = [n for n, _ in imgs]
    assert names[0] == "tension_map" and names[-1] == "drives"
    assert "distribution_1" in names
    assert len(imgs) == written.text.count("data:image/png") == len(written.pngs)
    files = {p.name: p.read_bytes() for p in written.pngs}
    for name, b64 in imgs:
        data = base64.b64decode(b64)
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        assert files[f"report_{name}.png"] == data


def test_alarm_table_rows_are_the_alarms_given(written, tiny):
    rows = _parse(written.text).rows
    assert len(rows) == len(written.alarms)
    for k, (row, a) in enumerate(zip(rows, written.alarms, strict=True), start=1):
        assert row[0] == f"A{k}"
        assert float(row[1]) == pytest.approx(a["time"], abs=5e-4)
        assert row[4].split()[0] == a["type"]
        assert row[5] == (a["side"] or "")
        assert row[6] == ("" if a["point"] is None else str(a["point"]))
        if a["point"] is not None:
            assert float(row[8]) == pytest.approx(tiny.conv.point_position_m(a["point"]),
                                                  abs=5e-3)
        assert row[11] == a["detector"]


def test_tension_map_is_over_metres_with_the_alarm_at_its_place(tiny):
    conv, est = tiny.conv, tiny.est
    alarms = _alarms(conv)
    fig = tension_map_figure(est.time, est.tensions, conv.contact_point_positions_m,
                             conv.loop_length_m, "t", alarms=alarms)
    ax = fig.axes[0]
    assert "(m)" in ax.get_xlabel()
    assert ax.get_xlim() == pytest.approx((0.0, conv.loop_length_m))
    assert ax.get_ylabel() == "time (s)"
    # the mesh's columns are the contact points: each point's position inside its own cell
    mesh = ax.collections[0]
    x_edges = np.unique(mesh.get_coordinates()[..., 0])
    pos = conv.contact_point_positions_m
    assert x_edges.size == conv.n + 1
    assert np.all((x_edges[:-1] < pos) & (pos < x_edges[1:]))
    marks = [ln for ln in ax.lines if ln.get_gid() == "alarm-A1"]
    assert len(marks) == 1
    assert marks[0].get_xdata()[0] == pytest.approx(conv.point_position_m(4))
    assert marks[0].get_ydata()[0] == pytest.approx(T_FAULT + 0.1)
    # the alarm without a place: a line across at its time
    across = [ln for ln in ax.lines if np.allclose(ln.get_ydata(), T_FAULT + 0.35)]
    assert across


def _dense(m):
    return m.toarray() if hasattr(m, "toarray") else np.asarray(m)


def test_band_is_two_sigma_of_the_observer_computed_independently(tiny):
    obs = tiny.est.setups["left"].observer
    c, p, h, r = _dense(obs.output), obs.covariance, obs.h, obs.r
    # prior: sqrt(diag(C P C^T)), one output row at a time
    prior = np.array([np.sqrt(c[i] @ p @ c[i]) for i in range(c.shape[0])])
    np.testing.assert_allclose(tension_sigma(obs, updated=False), prior, rtol=1e-9)
    # after the update, from the Kalman form P - P H^T (H P H^T + R)^-1 H P (not the gain)
    post_p = p - p @ h.T @ np.linalg.solve(h @ p @ h.T + r, h @ p)
    post = np.sqrt(np.einsum("ij,jk,ik->i", c, post_p, c))
    sigma = tension_sigma(obs)
    np.testing.assert_allclose(sigma, post, rtol=1e-6)
    assert np.all(sigma <= prior * (1 + 1e-12))  # a reading never adds uncertainty
    for j, pt in enumerate(tiny.est.metadata["sides"]["left"]["sensors"]):
        # at a sensor the estimate is at least as good as its reading alone
        assert sigma[pt - 1] <= np.sqrt(r[j, j]) * (1 + 1e-9)
    # the band drawn: estimate +- 2 sigma at every contact point
    k = 1200
    fig = instant_figure(tiny.conv, tiny.rec, tiny.est, k, "t", estimate_sigmas(tiny.est))
    band = [col for col in fig.axes[0].collections if "2 sigma" in str(col.get_label())]
    assert len(band) == 1
    verts = band[0].get_paths()[0].vertices
    est_kn = tiny.est.tensions["left"][k] / 1e3
    pts = np.arange(1, tiny.conv.n + 1)
    for x, e, s in zip(pts, est_kn, post / 1e3, strict=True):
        ys = verts[np.isclose(verts[:, 0], x), 1]
        assert ys.min() == pytest.approx(e - 2 * s, abs=1e-9)
        assert ys.max() == pytest.approx(e + 2 * s, abs=1e-9)


def test_sensor_markers_are_the_measured_values(tiny):
    k = 321
    fig = instant_figure(tiny.conv, tiny.rec, tiny.est, k, "t")
    ax = fig.axes[0]
    (marks,) = [ln for ln in ax.lines if ln.get_label() == "measured (left)"]
    pts = tiny.rec.sensor_points["left"]
    np.testing.assert_array_equal(marks.get_xdata(), pts)
    y = tiny.rec.measured_tension["left"][k] - tiny.conv.sensor_offsets_n("left", pts)
    np.testing.assert_allclose(marks.get_ydata(), y / 1e3, rtol=1e-12)
    np.testing.assert_allclose(measured_at(tiny.conv, tiny.rec, "left", pts, k), y)
    est = tiny.est.tensions["left"][k, [p - 1 for p in pts]] / 1e3
    assert np.abs(marks.get_ydata() - est).max() > 1e-3  # not on the estimated curve
    # the metres axis on top maps the contact points to their positions: 0.5 .. n + 0.5 to
    # 0 .. the loop's length
    (sec,) = ax.child_axes
    assert "(m)" in sec.get_xlabel()
    fig.canvas.draw()
    assert sec.get_xlim() == pytest.approx((0.0, tiny.conv.loop_length_m))


def _monitored_fig(monkeypatch, rec, res):
    """The figure plot_detection saves, caught before it is written."""
    caught = []
    monkeypatch.setattr("chainwatch.plots.save_figure", lambda fig, path: caught.append(fig))
    plot_detection(rec, res, "unused.png")
    return caught[0]


def test_monitored_plot_follows_the_alarm(tiny, monkeypatch):
    rec, est = tiny.rec, tiny.est
    a = Alarm(time=T_FAULT + 0.1, type="breakage", side="left", point=4, point_low=3,
              point_high=5, severity=8e3, severity_unit="N", confidence=0.9,
              onset=T_FAULT + 0.01, statistic={})
    rec.metadata["scenario"] = {"faults": [{"time_s": T_FAULT}]}
    try:
        for alarms, point in (([a], 4), ([], tiny.conv.n // 2)):
            res = SimpleNamespace(alarms=alarms, time=est.time, tensions=est.tensions)
            fig = _monitored_fig(monkeypatch, rec, res)
            ax = fig.axes[0]
            assert monitored_point(alarms[0] if alarms else None, rec.n) == point
            (line,) = [ln for ln in ax.lines if ln.get_label() == "estimated, left chain"]
            np.testing.assert_allclose(line.get_ydata(), est.tensions["left"][:, point - 1] / 1e3)
            (true,) = [ln for ln in ax.lines if ln.get_label() == "true, left chain"]
            np.testing.assert_allclose(true.get_ydata(), rec.true_tension["left"][:, point - 1]
                                       / 1e3)
            assert f"point {point}" in ax.get_title()
            labels = [ln.get_label() for ln in ax.get_legend().get_lines()]
            fault = [ln for ln in ax.lines if str(ln.get_label()).startswith("fault")]
            assert len(fault) == 1 and any(t.startswith("fault") for t in labels)
            alarm = [ln for ln in ax.lines if str(ln.get_label()).startswith("alarm")]
            assert len(alarm) == len(alarms)
            if alarm:  # both visible: other colour and dash, the alarm's drawn above
                assert any(t.startswith("alarm") for t in labels)
                assert alarm[0].get_color() != fault[0].get_color()
                assert alarm[0].get_linestyle() != fault[0].get_linestyle()
                assert alarm[0].get_zorder() > fault[0].get_zorder()
    finally:
        rec.metadata.pop("scenario")


def test_monitored_figure_names_the_metres(tiny):
    fig = monitored_figure(tiny.rec, tiny.est, 4,
                           positions_m=tiny.conv.contact_point_positions_m)
    assert f"{tiny.conv.point_position_m(4):.2f} m" in fig.axes[0].get_title()


def test_instants_around_the_alarms_else_evenly_spaced():
    time = np.arange(0, 2.0, 0.002)
    alarms = [{"time": 1.30, "onset": 1.21}, {"time": 1.9999}]
    got = distribution_instants(alarms, time)
    assert [t for t, _ in got] == pytest.approx(
        [1.21 - AROUND_ALARM_S, 1.30 + AROUND_ALARM_S, 1.9999 - AROUND_ALARM_S, time[-1]],
        abs=1e-3)  # the last clipped to the recording's end
    even = [t for t, _ in distribution_instants([], time)]
    assert len(even) == EVEN_INSTANTS
    np.testing.assert_allclose(np.diff(even), np.diff(even)[0], atol=2e-3)
    assert [t for t, _ in distribution_instants(alarms, time, at=(0.5, 0.5, 9.0))] == \
        pytest.approx([0.5, time[-1]])


def test_validation_is_validate_s_over_the_running_before_the_first_onset(written, tiny):
    onset = min(a["onset"] if a.get("onset") is not None else a["time"]
                for a in written.alarms)
    ref = validate_recording(tiny.conv, recording_before(tiny.rec, onset))
    table = re.search(r'<table id="validation">(.*?)</table>', written.text, re.S)
    assert table, "the validation was judged on this recording"
    got = dict(re.findall(r"<tr><td>(\w+)</td><td[^>]*>(\w+)</td>", table.group(1)))
    assert got == {g: v["verdict"] for g, v in ref["verdicts"].items()}
    text = html.unescape(written.text)
    assert f"before the first alarm's onset ({onset:.3f} s)" in text
    assert f"{ref['steady_samples']} steady samples" in text


def test_cli_refuses_bad_input_in_one_line(tiny):
    runner = CliRunner()
    bad = tiny.dir / "bad.jsonl"
    bad.write_text('{"type": "jam"}\n')
    out = str(tiny.dir / "r.html")
    for args, word in (
            (["--alarms", str(bad)], "line 1"),
            (["--alarms", str(bad), "--calibration", str(bad)], "--calibration"),
            (["--alarms", str(bad), "--out", str(tiny.dir / "r.txt")], "HTML")):
        argv = ["report", tiny.toml, str(tiny.path), "--out", out, *args]
        res = runner.invoke(cli, argv)
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and word in lines[0]
        assert "Traceback" not in res.output


def test_alarm_file_of_detect_is_read_as_written(tiny, tmp_path):
    alarms = [Alarm(**{k: v for k, v in a.items()}) for a in _alarms(tiny.conv)]
    path = write_alarms(alarms, tmp_path / "a.jsonl")
    out = tmp_path / "r.html"
    res = CliRunner().invoke(cli, ["report", tiny.toml, str(tiny.path), "--alarms", str(path),
                                   "--out", str(out), "--no-validation", "--at", "0.5"])
    assert res.exit_code == 0, res.output
    page = _parse(out.read_text())
    assert len(page.rows) == 2
    assert "Validation" in out.read_text() and 'id="validation"' not in out.read_text()
    assert sorted(p.name for p in tmp_path.glob("r_*.png")) == [
        "r_distribution_1.png", "r_drives.png", "r_tension_map.png"]


# ------------------------------------------------------------------------- the browser

def test_report_opens_offline_in_a_headless_browser(written, tmp_path_factory):
    sync_api, exe = playwright_and_chromium()
    shots = SCREENSHOTS
    shots.mkdir(parents=True, exist_ok=True)
    asked, errors = [], []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(exe), args=["--no-sandbox"])
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 900},
                                          offline=True)

            def route(r):
                url = r.request.url
                if url.startswith(("file:", "data:")):
                    r.continue_()
                else:
                    asked.append(url)
                    r.abort()

            context.route("**/*", route)
            page = context.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: errors.append(f"failed: {r.url}"))
            page.goto(written.out.resolve().as_uri(), wait_until="load")
            imgs = page.evaluate("""Array.from(document.images).map(i => {
                const r = i.getBoundingClientRect();
                return {id: i.id, complete: i.complete, w: i.naturalWidth, h: i.naturalHeight,
                        shown_w: r.width, shown_h: r.height,
                        visible: getComputedStyle(i).visibility !== 'hidden'
                                 && getComputedStyle(i).display !== 'none'};
            })""")
            page.screenshot(path=str(shots / "report_full.png"), full_page=True)
            page.locator("#fig-tension_map").screenshot(path=str(shots / "tension_map.png"))
            page.locator("#alarms").screenshot(path=str(shots / "alarms.png"))
            rows = page.locator("#alarms tbody tr").count()
        finally:
            browser.close()
    print(f"screenshots in {shots}", file=sys.stderr)
    assert asked == []
    assert errors == []
    assert len(imgs) == len(written.pngs) >= 4
    for im in imgs:
        assert im["complete"] and im["w"] > 100 and im["h"] > 100, im
        assert im["shown_w"] > 100 and im["shown_h"] > 100 and im["visible"], im
    assert rows == len(written.alarms)
    assert (shots / "report_full.png").stat().st_size > 10_000


def test_without_alarm_file_the_report_shows_the_detector_s_alarms(tmp_path, monkeypatch):
    """A single-chain tiny conveyor calibrated (model bank) on two nominal recordings, a
    recording with a sensor fault: the report's alarm rows are the alarms `detect` writes, and
    `detect --plot` shows the tension at the alarm's point (the sensor's, 6)."""
    toml = tmp_path / "tiny1.toml"
    toml.write_text(TINY_TOML.replace("n_elements = 12", "n_elements = 12\nnum_chains = 1"))
    conv = load_conveyor(str(toml))
    nominal = [str(write_recording(steady_recording(conv, 10.0, 10 + i),
                                   tmp_path / f"nominal{i}.parquet")) for i in range(2)]
    faulty = str(write_recording(steady_recording(conv, 6.0, 5, bias_at_s=4.0),
                                 tmp_path / "faulty.parquet"))
    runner = CliRunner()
    cal = str(tmp_path / "cal.json")
    res = runner.invoke(cli, ["calibrate", str(toml), *nominal, "--out", cal,
                              "--bank-source", "model"])
    assert res.exit_code == 0, res.output
    alarms_path = tmp_path / "alarms.jsonl"
    caught = []
    monkeypatch.setattr("chainwatch.plots.save_figure",
                        lambda fig, path: caught.append(fig) or Path(path))
    res = runner.invoke(cli, ["detect", str(toml), faulty, "--calibration", cal, "--out",
                              str(alarms_path), "--no-baselines", "--plot",
                              str(tmp_path / "p.png")])
    assert res.exit_code == 0, res.output
    assert "contact point 6 (" in caught[0].axes[0].get_title()
    alarms = [json.loads(line) for line in alarms_path.read_text().splitlines()]
    assert alarms and alarms[0]["type"] == "sensor" and alarms[0]["point"] == 6
    out = tmp_path / "r.html"
    res = runner.invoke(cli, ["report", str(toml), faulty, "--calibration", cal, "--out",
                              str(out), "--no-validation"])
    assert res.exit_code == 0, res.output
    rows = _parse(out.read_text()).rows
    assert len(rows) == len(alarms)
    for row, a in zip(rows, alarms, strict=True):
        assert float(row[1]) == pytest.approx(a["time"], abs=5e-4)
        assert (row[4].split()[0], row[5], row[6]) == (a["type"], a["side"], str(a["point"]))
