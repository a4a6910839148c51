"""Settings of the detector: :class:`DetectorSettings`, the tunable values a calibration stores
and the detector, the calibration and the campaigns read."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from chainwatch.errors import ConfigError

__all__ = ["FAULT_TEST_WINDOWS", "DetectorSettings"]


#: The matched-filter fault tests (opt-in) and the setting that gives each its window.
FAULT_TEST_WINDOWS = {"breakage": "break_window", "stuck": "stuck_window"}


@dataclass(frozen=True)
class DetectorSettings:
    """Tunable settings of the detector (stored in a calibration).

    Attributes
    ----------
    arm_delay_s : shortest arming delay after the end of the start-up ramp (s); the floor of
        the measured arming time.
    arm_time_s : arming instant (s from the start of the recording), measured by the
        calibration as the time after which the start-up transient has settled on the nominal
        runs, in the tension innovations and in the drive residuals, plus a margin for runs
        not seen (see :func:`chainwatch.detection.calibration.measure_arming` and
        :func:`~chainwatch.detection.calibration.measure_drive_arming`); ``None`` before
        calibration (then the floor, ramp + ``arm_delay_s``).  A value given by hand
        (``--setting arm_time_s=X``, not before the floor) is used instead, the measurement
        stored beside it; the thresholds are fitted on the running from it on.
    arm_block_s : block length of the arming measurement (s).
    arm_time_constants : with a value > 0 the arming instant is also never before the
        conveyor's own estimate of the settling time, ramp + this many damping time
        constants 1 / (zeta_1 omega_1) of the slowest elastic mode (default 0: the
        measurement decides; the estimate is used only where it cannot be made).  The
        field_300m campaigns set 3: at heavy coal the innovation energy there is still
        decaying (9 -> 5 x its light-load level) where the pooled measurement calls it
        nominal.  The model estimate ignores the damping the drives and the coal add (on
        the oracle plant's 400 m loop it is 25.7 s, the measured settling 2.75 s).
    energy_drift, channel_drift : CUSUM reference values k (standard deviations).
    classify_s : data after the estimated onset used to classify (s); the alarm is raised at
        max(detection, onset + classify_s).
    search_s : how far before the detection the onset is searched (s).
    cusum_search_s : a CUSUM alarm's onset is searched from the earlier of 5 samples before
        the CUSUM's last zero and this long (at least ``search_s``) before the detection
        (s), at most twice that long before it.  The last zero dates
        a sharp change (a breakage) to the sample, a slowly rising one late: a stuck
        scraper's force grows over ~0.1 s and the CUSUM leaves zero only once the change
        outgrows its drift, 10-18 ms after the onset, so a search that began 5 samples
        before it missed the onset and fitted a shifted template, mislocating the scraper
        (paper_lab q = 15, 60 stuck scrapers: 54 within +-3 points with the search from
        the last zero, 56 with 40 ms; breakages 57 of 60 either way).
    flat_samples : identical consecutive readings that make a sensor ``stuck``.
    dropout_samples : consecutive missing readings that make a sensor ``dropout``.
    min_energy : signature energy below which a hypothesis is undetectable in the window.
    range_lambda : GLR drop (lambda units) that bounds the reported point range (at least).
    range_rel : relative GLR drop (share of the best lambda) that bounds the point range: the
        signatures are measured on a training prototype unlike the plant, so the misfit of the
        true hypothesis grows with the signal (on paper_lab breakages the true point's lambda
        fell up to ~0.3 % short of the best); the range is all points within
        max(range_lambda, range_rel x lambda) of the best, widened by half the bank's point
        spacing (the truth may lie between bank points) plus ``range_widen``, as an arc of
        the ring.
    range_widen : contact points the range is widened by beyond half the bank's spacing, each
        way: noise and the model error put the best hypothesis a point or two beside the
        truth's nearest (paper_lab, the 60 + 60 breakages and stuck scrapers of
        ``paper_lab_locate`` at q = 15: the range without it held the truth in 82 % and 88 %,
        every miss 1-2 points outside; with 1 point, 95 % and 100 %).
    single_channel_fraction : share of the excess innovation energy in one channel above which
        the change is a sensor fault.
    adapt_s : time constant of the slow level removed from the test streams (s; 0 = frozen
        nominal level).
    adapt_scale : scale the nominal sd of each stream with its slow level (see
        :meth:`statistics`).
    both_sides_z : standardised excess innovation energy the *other* chain side must show
        before a chain-fault hypothesis is accepted (a sensor fault never shows there).
    drive_z, drive_margin : a shift of a drive torque or speed above max(drive_z, drive_margin x
        the largest nominal shift) (nominal sd units) is also chain-fault evidence: a sensor
        fault cannot move the drives.
    chain_lambda_ratio, chain_lambda_margin : the third chain-fault evidence, the bank itself: a
        chain hypothesis whose GLR exceeds the best sensor hypothesis's by this factor and this
        margin explains a pattern no sensor fault makes (a sensor fault's signature is exact,
        the observers' linear response, so it explains its own fault best; a breakage between
        two scrapers with no sensor in between moves several channels a little and the other
        side and the drives hardly at all).
    max_defer_s : how long past the first classification time the alarm may be held back
        waiting for the other side (then a one-side change is a sensor fault).
    defer_step : samples added per deferral step.
    side_confidence, side_defer_s : a chain alarm whose chain side is not yet settled (the
        likelihood share of the best side among the hypotheses of the best fault type below
        ``side_confidence``) is held back, up to ``side_defer_s`` after the fitted onset,
        for the side to settle: with three sensors a chain, a breakage far from them is seen
        by the shared drives first and both chains look alike for ~10 ms (paper_lab q = 3:
        the side was right in 11 of 15 breakages at 10 ms, 14-15 of 15 at 16-20 ms).
    place_confidence, place_defer_s, place_radius : a chain alarm whose type and place are
        not yet settled (the likelihood share of the hypotheses of the best one's fault type
        within ``place_radius`` contact points of it, among all chain hypotheses of its side,
        weighed as for ``range_rel``, below ``place_confidence``) is held back, up to
        ``place_defer_s`` after it could first be classified (0 = never), to settle: with few
        sensors on a long loop a fault is seen by one sensor first, whose first milliseconds
        fit places on either side of it, and a breakage on one side and a stuck scraper on
        the other, alike
        (the oracle plant, 3 sensors on a 400 m loop: a breakage 7 points from a sensor was
        placed 7 points beyond it at 16 ms and at its point from 30 ms on).
    drive_glr_weight : weight a of the drive residual channels in the bank's GLR (their noise
        taken as nominal sd / a): the drives' response to a fault depends on the sprocket
        contact, which the training prototype deliberately gets wrong (tooth stiffness x1.25),
        so at full weight (1) the drive channels' misfit moved the location of a q = 15
        breakage by 10 points; 0 fits the tension channels only (the drive channels still
        trigger the channel test and witness a chain fault).
    drive_ar_order : order p of the autoregressive filters that whiten the drive residual
        channels in time before they are tested and fitted (fitted on the calibration's
        nominal runs, :func:`~chainwatch.detection.calibration.fit_channel_ar`; 0 = not
        whitened).  The drive residuals are coloured (paper_lab speed residuals: lag-1
        autocorrelation 0.59), which makes the channel CUSUM's nominal excursions on them
        several times those of a white channel.  Off by default: on paper_lab_speed_cal
        (q = 3) AR(4) gave the drive channels the tension channels' weight and a slightly
        lighter held-out tail, but stuck scrapers came 7-10 ms later (their slow torque rise
        is what the filter takes out).
    innov_ar_order : order p of the autoregressive filters that whiten each channel's whitened
        innovations in time (fitted on the calibration's nominal runs; 0 = not).  Every test,
        the bank's signatures and the sensor impulse responses see the same filter, so a
        fault's signature stays exact.  Where the observer's model misfits nominal running the
        innovations carry a slow common part (field_300m: 50 ms means 3.5 x as variable as
        white noise's), which a matched filter of a fault's signature mistakes for the fault.
        Off by default: AR(50) on field_300m brings the breakage matched filter's nominal
        maxima to white noise's, but the CUSUM tests found no more breakages with it
        (field_300m_quick, docs/fault-detection.md); a matched-filter breakage test would use it.
    innov_nuisance_rank : per chain side, the number of slow directions of the whitened
        innovations (across that side's channels) projected out of every test, the bank's
        signatures and the sensor responses (0 = none), before the time-whitening filters
        (``innov_ar_order``).  The directions are the principal axes of the innovations'
        ``innov_nuisance_window``-sample means on the calibration's nominal runs
        (:func:`~chainwatch.detection.calibration.fit_innov_nuisance`): where the observer's
        model misfits a slow change of nominal running, such as the coal load it does not
        carry, the innovations follow it in a few fixed directions (field_300m, q = 15: two
        axes of 125-137 and 31-32 x white noise's variance in 100 ms means on 10 and 40
        nominal runs, the same on both chains, the rest below 0.7; docs/fault-detection.md).
        A fault whose signature lies in them is lost with them: the bank's limits are
        computed on the projected signatures.
    innov_nuisance_window : samples of the means the nuisance directions are fitted on.
    low_tension_fraction : the detector notes where the estimated tension at any contact
        point falls below this share of the pretension while armed (0 = never;
        :func:`~chainwatch.detection.classify.low_tension_spans`,
        ``DetectionResult.info["low_tension"]``, printed by `chainwatch detect`): the chain
        may be slack there, outside the linear model (its links carry compression), and the
        tests' false-alarm rate is not calibrated for it.
        A note, not an alarm: nothing else changes.  field_300m at heavy coal loads goes
        slack beside the tail sprocket, where the observer's estimate falls to 2.5-12.7 kN
        (docs/fault-detection.md).
    break_window : samples of the breakage test's matched filter (0 = no breakage test;
        :meth:`Detector.fault_statistic`): the GLR of the bank's best breakage hypothesis
        over its first samples (up to ``break_window``; onset 1/4, 1/2, 3/4 or all of the
        window before the current sample), evaluated every sample, with its own
        calibrated threshold (the tests share the false-alarm budget).  Where the CUSUMs see a
        break at once (paper_lab) it adds nothing; on a long loop a break's first ms spread
        over many small changes that a matched filter sums.  Meant with ``innov_ar_order``
        where nominal innovations are coloured (a matched filter on coloured innovations
        mistakes their slow part for the fault).
    stuck_window : the same for a stuck scraper (0 = no stuck-scraper test): the GLR of the
        bank's best stuck hypothesis over its first samples, up to ``stuck_window``.  A stuck
        scraper's force rises over ~0.1 s: where that is lost in the nominal innovations'
        energy (field_300m), a matched filter of its rise finds it tens of ms after the CUSUMs
        could not.
    jam_stride : samples between evaluations of the jam test (:meth:`Detector.jam_statistic`,
        a matched filter over the bank's jam hypotheses; 0 = no jam test).  A jam's signature
        spreads over tens of ms and a few kN: the CUSUMs, made for sharp changes, miss the
        stiffer jams an ideal detector of their signature would see.
    jam_span_s : span the jam test integrates a jam's change over (s; 0 = the bank's window,
        60 ms).  Longer, the signatures go on as their lasting tails
        (:func:`~chainwatch.detection.bank.signature_tail`) and the innovations' level over the
        ``jam_baseline_s`` before the span is removed (:meth:`Detector.jam_statistic`): a jam's
        evidence grows with the span while the nominal statistic stays near that of white
        noise as long as the span is short against the coal-load swings.  Where a jam is
        invisible over 60 ms it can be seen over 0.25 s (paper_lab q = 3: a x2.0 jam at 2 %
        of the positions over 60 ms, 24 % over 0.25 s; 6 nominal minutes' largest statistic
        23 over 60 ms, 26 over 0.25 s, 65 over 0.5 s, 289 over 1 s).  Alone, over 0.25 s
        its far tail is heavier than the calibration's fit on paper_lab q = 3 (the coal-load
        ramps; ``paper_lab_q3_jam_span`` in docs/fault-detection.md), unless
        ``jam_nuisance_rank`` takes their direction out of it (``paper_lab_q3_jam_nuisance``);
        ``jam_auto_span`` sets both where the 60 ms test would be off.
    jam_auto_span : where the jam test over the bank's window is off (a x2.0 jam detectable
        at under 10 % of the positions) and ``jam_span_s`` and ``jam_nuisance_rank`` are
        both 0, the calibration tries the test over 0.25 s with the slowest direction of
        each side's innovations projected out (``jam_nuisance_rank = 1``; two sensors a
        side at least; only on a side where that direction is a nuisance, its variance in
        ``innov_nuisance_window``-sample means at least
        :data:`~chainwatch.detection.calibration.JAM_NUISANCE_MIN_VAR` x white noise's) and
        runs it so when that sees the jam at 10 % of the positions, storing the two
        settings with the calibration (``extra["jam_test"]`` says so); else the test stays
        off.  paper_lab q = 3 with coal swings: on (x2.0 at 20 %; jams x2.0 22 % detected,
        the held-out tail as fitted); field_300m q = 3: off (2 %).
    jam_nuisance_rank : per chain side, the number of slow directions of the whitened
        innovations projected out of the jam test alone (0 = none): its statistic and the
        jam detectability it is judged by (:attr:`Detector.jam_proj`, fitted at calibration
        as ``innov_nuisance_rank``'s directions are, on ``innov_nuisance_window``-sample
        means; ``norm["jam_nuisance"]``).  Every other test, the classification and the
        location see the innovations whole.  Over 0.25 s (``jam_span_s``) the coal-load
        ramps the observer does not carry dominate the jam test's nominal tail, and they
        show in one direction of each side's channels (paper_lab q = 3: 31 x white noise's
        variance in 0.1 s means, the next 0.3; the sensor beside the head sprocket against
        the other two); projected out, a jam near the other sensors stands out, one near
        that sensor is lost with it (x2.0 seen at 20 % of the positions over 0.25 s, 24 %
        without), and the test's tail is pinned (split check passed, 2.2 h held out as
        fitted; docs/fault-detection.md, ``paper_lab_q3_jam_nuisance``).
        ``innov_nuisance_rank`` instead takes the directions out of every test, and with them
        breakages' positions and slow sensor drifts.
    jam_long_span_s : span of a second, long jam test (s; 0 = none, the default): the same
        GLR as the jam test's over a longer span (:meth:`Detector.jam_long_statistic`), with
        its own calibrated threshold, share of the false-alarm budget and one-side kappa
        (``norm["jam_long_side_kappa"]``), for the faint jams whose lasting change the jam
        test's span is too short to see.  The calibration runs it only where the jam test
        runs and the bank's bound sees a x1.1 jam at 10 % of the positions over that span
        (paper_lab q = 15 over 1 s: 10-12 %; q = 3: 0 %, stored 0); it must be longer than
        the jam test's span.  Opt-in because it finds faint jams it cannot yet name: on
        paper_lab q = 15 (1 s; ``docs/fault-detection.md``, the long jam test) it found 2 of
        5 x1.1 jams, 2-2.1 s after their onset, and typed both sensor faults (the chain
        hypothesis fitted better, but the other chain's evidence stayed under its threshold),
        while its held-out tail was as fitted and no false alarm came in 0.76 h.  With its
        jams fitted as travelling ones and judged against that template's kappa
        (:meth:`_jam_fit`) a probe on 16 x 60 s calibrations typed 16 of its 20 x1.1 alarms
        jams, all on the right side, and 4 sensor faults.
    jam_classify_s : data after the fitted onset a jam-test alarm is classified on (s; the
        alarm is raised then, or at the end of the recording).  A jam's lasting change is
        weak (paper_lab x1.5 next to a sensor: +-0.5 kN, half the sensor noise, as a step up on
        that chain and down on the other at the same point), so its evidence grows with the
        span; the signatures go on as their tails past the bank's window
        (:func:`~chainwatch.detection.bank.glr_fit_long`).
    jam_baseline_s : the innovations' level over this long before the onset (ending
        ``JAM_BASELINE_GAP`` samples before the earliest onset searched) is removed before a
        jam-test alarm is classified: coal-load swings and the model error leave slow offsets
        in the innovations that a lasting template over a long span would otherwise fit (on
        paper_lab q = 15 they made the best one-side jam GLR of nominal data 36-41 (median)
        instead of ~6).
    jam_other_alpha : a jam-test alarm is a jam only if the chain side *not* holding the best
        sensor hypothesis (with the drive channels) shows the jam by itself: a failed sensor
        moves its own side's observer only.  On that side the GLR of the best jam hypothesis
        (chosen on all channels, so by the side with the failed sensor, if one failed) must
        exceed the level one hypothesis passes with probability ``jam_other_alpha`` on
        nominal data: kappa chi2_(2 alpha)(1), kappa measured at calibration
        (``norm.jam_side_kappa``; the fit is one-sided).
    jam_defer_s : a jam-test alarm whose best jam hypothesis fits better than every sensor
        template but whose other chain's evidence is still under that level is decided once
        more on this much more data (s; 0 = never), against kappa measured over the longer
        span (``norm.jam_side_kappa_deferred``, ``norm.jam_long_side_kappa_deferred``): a
        jam's evidence on the other chain grows with the span, a failed sensor's does not.
        Without it a weak jam whose other chain shows too little within
        ``jam_classify_s`` became a sensor alarm on a healthy sensor (paper_lab q = 15, 16
        x 60 s calibrations: 3 of 24 x1.5 / x2.0 jams, the other chain's GLR 6.5-17.2
        against 19.9; ``docs/fault-detection.md``).  Up to the recording's end.
    """

    arm_delay_s: float = 0.7
    arm_time_s: float | None = None
    arm_block_s: float = 0.25
    arm_time_constants: float = 0.0
    energy_drift: float = 2.0
    channel_drift: float = 1.0
    classify_s: float = 0.010
    search_s: float = 0.020
    cusum_search_s: float = 0.040
    flat_samples: int = 20
    dropout_samples: int = 3
    min_energy: float = 9.0
    range_lambda: float = 6.0
    range_rel: float = 0.003
    range_widen: int = 1
    single_channel_fraction: float = 0.8
    adapt_s: float = 2.0
    adapt_scale: bool = True
    both_sides_z: float = 6.0
    drive_z: float = 6.0
    drive_margin: float = 1.2
    chain_lambda_ratio: float = 1.5
    chain_lambda_margin: float = 50.0
    max_defer_s: float = 0.060
    defer_step: int = 2
    side_confidence: float = 0.9
    side_defer_s: float = 0.018
    place_confidence: float = 0.9
    place_defer_s: float = 0.0
    place_radius: int = 3
    drive_glr_weight: float = 0.5
    drive_ar_order: int = 0
    innov_ar_order: int = 0
    innov_nuisance_rank: int = 0
    innov_nuisance_window: int = 100
    low_tension_fraction: float = 0.05
    break_window: int = 0
    stuck_window: int = 0
    jam_stride: int = 4
    jam_span_s: float = 0.0
    jam_nuisance_rank: int = 0
    jam_auto_span: bool = True
    jam_long_span_s: float = 0.0
    jam_classify_s: float = 0.25
    jam_baseline_s: float = 0.5
    jam_other_alpha: float = 1e-3
    jam_defer_s: float = 0.5

    def __post_init__(self) -> None:
        t = self.arm_time_s
        if t is not None and not (isinstance(t, (int, float)) and np.isfinite(t) and t >= 0):
            raise ConfigError(f"settings.arm_time_s: must be a number of seconds >= 0 from the "
                              f"recording's start (got {t!r})")
        v = self.arm_time_constants
        if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 100):
            raise ConfigError(f"settings.arm_time_constants: must be a number in [0, 100] "
                              f"(0 = the measurement decides; got {v!r})")
        a = self.drive_glr_weight
        if not (isinstance(a, (int, float)) and np.isfinite(a) and a >= 0):
            raise ConfigError(f"settings.drive_glr_weight: must be a number >= 0 (got {a!r})")
        if not (isinstance(self.range_widen, int) and self.range_widen >= 0):
            raise ConfigError(f"settings.range_widen: must be an integer >= 0 (points; got "
                              f"{self.range_widen!r})")
        for name in ("drive_ar_order", "innov_ar_order"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 200):
                raise ConfigError(f"settings.{name}: must be an integer 0..200 (got {v!r})")
        v = self.innov_nuisance_rank
        if not (isinstance(v, int) and 0 <= v <= 50):
            raise ConfigError(f"settings.innov_nuisance_rank: must be an integer 0..50 "
                              f"(directions per chain side; got {v!r})")
        v = self.jam_nuisance_rank
        if not (isinstance(v, int) and 0 <= v <= 50):
            raise ConfigError(f"settings.jam_nuisance_rank: must be an integer 0..50 "
                              f"(directions per chain side; got {v!r})")
        if not isinstance(self.jam_auto_span, bool):
            raise ConfigError(f"settings.jam_auto_span: must be true or false (got "
                              f"{self.jam_auto_span!r})")
        v = self.low_tension_fraction
        if not (isinstance(v, (int, float)) and 0 <= v < 1):
            raise ConfigError(f"settings.low_tension_fraction: must be a number in [0, 1) "
                              f"(a share of the pretension; got {v!r})")
        v = self.innov_nuisance_window
        if not (isinstance(v, int) and 2 <= v <= 100_000):
            raise ConfigError(f"settings.innov_nuisance_window: must be an integer "
                              f"2..100000 (samples; got {v!r})")
        for name in FAULT_TEST_WINDOWS.values():
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 1000):
                raise ConfigError(f"settings.{name}: must be an integer 0..1000 (samples; got "
                                  f"{v!r})")
        if not (isinstance(self.jam_stride, int) and self.jam_stride >= 0):
            raise ConfigError(f"settings.jam_stride: must be an integer >= 0 (got "
                              f"{self.jam_stride!r})")
        v = self.jam_span_s
        if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 10):
            raise ConfigError(f"settings.jam_span_s: must be a number of seconds in [0, 10] "
                              f"(0 = the bank's window; got {v!r})")
        v = self.jam_long_span_s
        if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 10):
            raise ConfigError(f"settings.jam_long_span_s: must be a number of seconds in "
                              f"[0, 10] (0 = no long jam test; got {v!r})")
        v = self.cusum_search_s
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise ConfigError(f"settings.cusum_search_s: must be a number of seconds >= 0 (got "
                              f"{v!r})")
        if not (isinstance(self.jam_classify_s, (int, float)) and self.jam_classify_s >= 0):
            raise ConfigError(f"settings.jam_classify_s: must be a number of seconds >= 0 (got "
                              f"{self.jam_classify_s!r})")
        if not (isinstance(self.side_confidence, (int, float)) and 0 < self.side_confidence <= 1):
            raise ConfigError(f"settings.side_confidence: must be in (0, 1] (got "
                              f"{self.side_confidence!r})")
        if not (isinstance(self.place_confidence, (int, float))
                and 0 < self.place_confidence <= 1):
            raise ConfigError(f"settings.place_confidence: must be in (0, 1] (got "
                              f"{self.place_confidence!r})")
        v = self.place_defer_s
        if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 1):
            raise ConfigError(f"settings.place_defer_s: must be a number of seconds in [0, 1] "
                              f"(0 = never; got {v!r})")
        if not (isinstance(self.place_radius, int) and self.place_radius >= 0):
            raise ConfigError(f"settings.place_radius: must be an integer >= 0 (contact "
                              f"points; got {self.place_radius!r})")
        if not (isinstance(self.side_defer_s, (int, float)) and self.side_defer_s >= 0):
            raise ConfigError(f"settings.side_defer_s: must be a number of seconds >= 0 (got "
                              f"{self.side_defer_s!r})")
        if not (isinstance(self.jam_baseline_s, (int, float)) and self.jam_baseline_s > 0):
            raise ConfigError(f"settings.jam_baseline_s: must be a number of seconds > 0 (got "
                              f"{self.jam_baseline_s!r})")
        if not (isinstance(self.jam_other_alpha, (int, float)) and 0 < self.jam_other_alpha < 1):
            raise ConfigError(f"settings.jam_other_alpha: must be a probability in (0, 1) (got "
                              f"{self.jam_other_alpha!r})")
        v = self.jam_defer_s
        if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 <= v <= 10):
            raise ConfigError(f"settings.jam_defer_s: must be a number of seconds in [0, 10] "
                              f"(0 = decide at once; got {v!r})")

    def as_json(self) -> dict[str, Any]:
        return dict(self.__dict__)

    @classmethod
    def settable(cls, arming: bool = True) -> dict[str, str]:
        """The settings a user may give, name -> type name; without ``arming`` not the arming
        instant ``arm_time_s`` (a campaign measures it on its own calibration runs)."""
        return {f.name: str(f.type) for f in dataclasses.fields(cls)
                if arming or f.name != "arm_time_s"}
