"""The detector's settings: one validated model, windows in seconds converted once per rate."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chainwatch.detection.settings import LEGACY_SAMPLE_SETTINGS, DetectorSettings
from chainwatch.errors import ConfigError

WINDOWS = {"flat_s": "flat", "dropout_s": "dropout", "defer_step_s": "defer_step",
           "innov_nuisance_window_s": "innov_nuisance_window",
           "break_window_s": "break_window", "stuck_window_s": "stuck_window",
           "jam_stride_s": "jam_stride"}


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from([500.0, 1000.0, 2000.0]), value=st.floats(0.004, 0.5))
def test_a_window_means_the_same_time_at_every_rate(rate, value):
    dt = 1.0 / rate
    s = DetectorSettings(**dict.fromkeys(WINDOWS, value))
    w = s.in_samples(dt)
    for field, attr in WINDOWS.items():
        assert abs(getattr(w, attr) * dt - getattr(s, field)) <= dt / 2 + 1e-12, field


def test_the_defaults_at_1_khz_are_the_sample_counts_they_replace():
    w = DetectorSettings().in_samples(1e-3)
    assert (w.flat, w.dropout, w.defer_step, w.innov_nuisance_window, w.break_window,
            w.stuck_window, w.jam_stride) == (20, 3, 2, 100, 0, 0, 4)
    # and twice as many samples at 2 kHz
    w2 = DetectorSettings().in_samples(5e-4)
    assert (w2.flat, w2.dropout, w2.defer_step, w2.jam_stride) == (40, 6, 4, 8)


def test_every_setting_has_a_one_line_description():
    for name, f in DetectorSettings.model_fields.items():
        assert f.description and "\n" not in f.description, name


@pytest.mark.parametrize(("change", "needle"), [
    ({"flat_s": 0.0}, "settings.flat_s: must be a finite number of seconds > 0"),
    ({"innov_ar_order": 2.5}, "settings.innov_ar_order: must be an integer"),
    ({"adapt_scale": "yes"}, "settings.adapt_scale: must be true or false"),
    ({"side_confidence": 0.0}, "settings.side_confidence: must be a finite number > 0"),
    ({"flat_samples": 20}, "settings.flat_samples: not a setting"),
    ({"single_channel_fraction": 0.8}, "settings.single_channel_fraction: not a setting"),
])
def test_a_bad_setting_is_refused_naming_it(change, needle):
    with pytest.raises(ConfigError, match=needle):
        DetectorSettings(**change)


def test_a_nuisance_window_under_two_samples_is_refused_at_its_rate():
    s = DetectorSettings(innov_nuisance_window_s=0.002)
    assert s.in_samples(1e-3).innov_nuisance_window == 2
    with pytest.raises(ConfigError, match=r"innov_nuisance_window_s: 0\.002 s is fewer than 2"):
        s.in_samples(2.5e-3)


def test_settings_an_older_calibration_stored_in_samples_are_read_with_its_rate():
    old = {"flat_samples": 40, "dropout_samples": 6, "defer_step": 4, "jam_stride": 8,
           "innov_nuisance_window": 200, "break_window": 30, "stuck_window": 0,
           "single_channel_fraction": 0.8, "energy_drift": 2.5}
    assert set(LEGACY_SAMPLE_SETTINGS) <= set(old)
    s = DetectorSettings.from_stored(old, 5e-4)
    assert s.energy_drift == 2.5
    assert (s.flat_s, s.dropout_s, s.defer_step_s, s.jam_stride_s) == pytest.approx(
        (0.02, 0.003, 0.002, 0.004))
    assert s.break_window_s == pytest.approx(0.015) and s.stuck_window_s == 0.0
    w = s.in_samples(5e-4)
    assert (w.flat, w.dropout, w.defer_step, w.jam_stride, w.innov_nuisance_window,
            w.break_window) == (40, 6, 4, 8, 200, 30)


def test_replace_validates_and_settings_are_frozen():
    s = DetectorSettings()
    assert s.replace(range_widen=2).range_widen == 2 and s.range_widen == 1
    with pytest.raises(ConfigError, match="range_widen"):
        s.replace(range_widen=-1)
    with pytest.raises(Exception, match="frozen"):
        s.range_widen = 3
    assert DetectorSettings(**s.as_json()) == s


def test_the_conveyor_hash_is_of_the_face_not_of_the_estimator_choice(field_dict):
    from chainwatch.conveyor import Conveyor
    from chainwatch.detection.calibration import conveyor_hash

    base = Conveyor.from_dict(field_dict)
    other = Conveyor.from_dict({**field_dict, "estimator": {"time_update": "coulomb"}})
    assert other.spec.estimator.time_update == "coulomb"
    assert conveyor_hash(other) == conveyor_hash(base)  # a calibration stays valid
    field_dict["tension"]["pretension_n"] *= 1.01
    assert conveyor_hash(Conveyor.from_dict(field_dict)) != conveyor_hash(base)
