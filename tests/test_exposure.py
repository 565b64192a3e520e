"""ISO 2631-1 Wk weighting (analytic and digital), A(8), VDV and the daily exposure check."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from protocols.exposure import (EIGHT_HOURS_S, ExposureMeter, PredictedExposure, a8, check_exposure, combine_a8, combine_vdv,
                                predict_sine_exposure, vdv, vdv_sine, weighted, weighted_rms,
                                wk_gain, wk_sos, combine_today, fill_lost, exposure_of_signal)
from protocols.records import ExposureSummary
from protocols.spec import ExposureLimits

pytestmark = pytest.mark.timeout(60)

#: ISO 2631-1:1997 Table 3, Wk weighting factors x 1000 at the one-third-octave frequencies
ISO_TABLE_3_WK = {
    0.1: 31.2, 0.2: 121, 0.315: 263, 0.5: 418, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531,
    2.5: 631, 3.15: 804, 4.0: 967, 5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902,
    16.0: 768, 20.0: 636, 25.0: 513, 31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186, 80.0: 132,
    100.0: 88.7, 160.0: 28.5, 250.0: 7.9, 400.0: 1.95,
}
EU = ExposureLimits(0.5, 1.15, 9.1, 21.0)


@pytest.mark.parametrize("f,table", sorted(ISO_TABLE_3_WK.items()))
def test_wk_gain_matches_iso_table_3(f, table):
    assert wk_gain(f) * 1000 == pytest.approx(table, rel=0.005)


def test_wk_gain_shape():
    f = np.array([4.0, 5.0, 6.3, 8.0])
    assert np.all((wk_gain(f) > 0.96) & (wk_gain(f) < 1.06))    # the 4-8 Hz plateau
    assert isinstance(wk_gain(6.0), float)
    assert wk_gain(0.01) < 0.001 and wk_gain(1000.0) < 0.001     # band limited


@pytest.mark.parametrize("fs,tol", [(1000.0, 0.005), (2000.0, 0.002), (500.0, 0.01)])
def test_digital_filter_agrees_with_analytic_to_80_hz(fs, tol):
    sos = wk_sos(fs)
    assert sos.shape == (4, 6) and np.all(np.abs(np.roots(sos[0, 3:])) < 1)
    f = np.geomspace(0.5, 80.0, 300)
    _, h = signal.sosfreqz(sos, worN=f, fs=fs)
    assert np.max(np.abs(np.abs(h) / wk_gain(f) - 1)) < tol
    for row in sos:                                   # every section stable
        assert np.all(np.abs(np.roots(row[3:])) < 1)


@pytest.mark.parametrize("f", [2.0, 6.3, 16.0, 40.0, 80.0])
def test_weighted_rms_of_a_sine(f):
    fs, a_peak, dur = 1000.0, 2.94, 30.0
    t = np.arange(int(fs * dur)) / fs
    x = a_peak * np.sin(2 * np.pi * f * t)
    y = weighted(x, fs)[int(10 * fs):]                # after the 0.4 Hz high-pass has settled
    assert np.sqrt(np.mean(y ** 2)) == pytest.approx(a_peak / math.sqrt(2) * wk_gain(f), rel=0.006)
    # over the whole record (start transient included) still within 2 %
    assert weighted_rms(x, fs) == pytest.approx(a_peak / math.sqrt(2) * wk_gain(f), rel=0.02)


def test_lost_samples_count_as_motion():
    fs, f = 1000.0, 6.3
    t = np.arange(20000) / fs
    x = 2.0 * np.sin(2 * np.pi * f * t)
    holed = x.copy()
    holed[np.random.default_rng(0).choice(x.size, 200, replace=False)] = np.nan
    holed[5000:5010] = np.nan
    assert np.isfinite(weighted(holed, fs)).all()
    assert weighted_rms(holed, fs) == pytest.approx(weighted_rms(x, fs), rel=0.005)
    assert weighted_rms(np.full(100, np.nan), fs) == 0.0


def test_a8_arithmetic():
    assert a8(1.0, 8 * 3600) == pytest.approx(1.0)
    assert a8(1.0, 2 * 3600) == pytest.approx(0.5)
    assert a8(2.3, 2 * 3600) == pytest.approx(1.15)              # the EU limit in 2 h at 2.3 m/s²
    assert a8(0.5, 30 * 60) == pytest.approx(0.125)
    assert combine_a8([0.3, 0.4]) == pytest.approx(0.5)
    # energy sum: two 4 h exposures at 1 m/s² are one 8 h exposure
    assert combine_a8([a8(1.0, 4 * 3600)] * 2) == pytest.approx(a8(1.0, 8 * 3600))
    assert combine_a8([]) == 0.0


def test_vdv_arithmetic_and_digital_vdv():
    # a sine of weighted peak 1 m/s² for 8/3 s: VDV = (3T/8)^(1/4) = 1
    assert vdv_sine(1.0 / wk_gain(6.3), 6.3, 8.0 / 3.0) == pytest.approx(1.0)
    assert vdv_sine(2.0, 6.3, 16 * 8.0 / 3.0) == pytest.approx(2.0 * wk_gain(6.3) * 2.0)
    assert combine_vdv([1.0, 1.0]) == pytest.approx(2 ** 0.25)
    assert combine_vdv([vdv_sine(1, 8, 10)] * 2) == pytest.approx(vdv_sine(1, 8, 20))
    fs, f, dur = 1000.0, 8.0, 60.0
    x = 2.94 * np.sin(2 * np.pi * f * np.arange(int(fs * dur)) / fs)
    assert vdv(x, fs) == pytest.approx(vdv_sine(2.94, f, dur), rel=0.01)


def test_predicted_sine_exposure():
    p = predict_sine_exposure([(2.94, 6.3, 100.0)])
    aw = 2.94 / math.sqrt(2) * wk_gain(6.3)
    assert p.motion_s == 100.0 and p.aw_m_s2_rms == pytest.approx(aw)
    assert p.a8_m_s2 == pytest.approx(aw * math.sqrt(100 / 28800))
    assert p.vdv_m_s175 == pytest.approx(vdv_sine(2.94, 6.3, 100.0))
    segs = [(2.94, 4.0, 50.0), (2.94, 40.0, 30.0)]
    p2 = predict_sine_exposure(segs)
    parts = [predict_sine_exposure([s]) for s in segs]
    assert p2.a8_m_s2 == pytest.approx(combine_a8(q.a8_m_s2 for q in parts))
    assert p2.vdv_m_s175 == pytest.approx(combine_vdv(q.vdv_m_s175 for q in parts))
    assert predict_sine_exposure([]).a8_m_s2 == 0.0


def _pe(a8_value, vdv_value):
    return PredictedExposure(motion_s=600.0, aw_m_s2_rms=1.0, a8_m_s2=a8_value, vdv_m_s175=vdv_value)


def test_check_exposure_ok_warning_refuse():
    c = check_exposure(_pe(0.2, 5.0), [], EU)
    assert c.status == "ok" and c.ok and c.a8_today_m_s2 == pytest.approx(0.2)
    # A(8) above the action value after two earlier sessions: sqrt(0.3² + 0.3² + 0.3²) = 0.52
    c = check_exposure(_pe(0.3, 5.0), [(0.3, 5.0), {"a8_m_s2": 0.3, "vdv_m_s175": 5.0}], EU)
    assert c.status == "warning" and c.ok and "A(8)" in c.reason and "0.5" in c.reason
    assert c.a8_today_m_s2 == pytest.approx(math.sqrt(3) * 0.3)
    # VDV above its action value only
    assert check_exposure(_pe(0.2, 8.0), [(0.1, 6.0)], EU).status == "ok"     # (8⁴ + 6⁴)^¼ = 8.57
    c = check_exposure(_pe(0.2, 8.0), [(0.1, 8.0)], EU)                        # 8 · 2^¼ = 9.51
    assert c.status == "warning" and "VDV" in c.reason and "9.1" in c.reason
    assert c.vdv_today_m_s175 == pytest.approx(8.0 * 2 ** 0.25)
    # earlier sessions (records from today's recordings) take A(8) beyond the limit
    earlier = [ExposureSummary(600, 1.0, 1.0, 8.0, 1.0, 8.0), ExposureSummary(600, 1.0, 0.5, 8.0, 1.1, 9.0)]
    c = check_exposure(_pe(0.3, 5.0), earlier, EU)
    assert c.status == "refuse" and not c.ok
    assert "1.15" in c.reason and "limit value" in c.reason and "\n" not in c.reason
    # VDV beyond its limit while A(8) is fine
    c = check_exposure(_pe(0.2, 19.0), [(0.2, 17.0)], EU)                      # 21.5
    assert c.status == "refuse" and "VDV" in c.reason and "21" in c.reason
    # just below the limit is not refused
    assert check_exposure(_pe(1.149, 5.0), [], EU).status == "warning"


def test_check_exposure_uses_the_protocols_stricter_limits():
    strict = {"a8_action_m_s2": 0.1, "a8_limit_m_s2": 0.25, "vdv_action_m_s175": 3.0,
              "vdv_limit_m_s175": 6.0}
    assert check_exposure(_pe(0.2, 2.0), [], strict).status == "warning"
    assert check_exposure(_pe(0.3, 2.0), [], strict).status == "refuse"
    assert check_exposure(_pe(0.3, 2.0), [], EU).status == "ok"


@pytest.mark.parametrize("block", [1, 37, 100, 1000])
def test_live_meter_equals_the_recording_with_lost_samples(block):
    """One treatment of lost samples, live and after the fact: the meter fed block by block
    (gaps across block boundaries, at the start, at the end, a whole block lost) gives the
    figures of the whole signal weighted at once (linear interpolation over a gap)."""
    fs = 1000.0
    rng = np.random.default_rng(3)
    t = np.arange(12000) / fs
    x = 2.9 * np.sin(2 * np.pi * 6.0 * t) + rng.normal(0, 0.05, t.size)
    for a, b in ((0, 7), (95, 130), (4000, 5000), (7001, 7002), (11990, 12000)):
        x[a:b] = np.nan
    meter = ExposureMeter(fs, 0.3, 4.0)
    for k in range(0, x.size, block):
        meter.add(x[k:k + block], motion=True)
        if k == 4500 - 4500 % block:                   # mid-gap: provisional, no error
            assert meter.summary().a8_m_s2 > 0
    live = meter.summary()
    y = weighted(x, fs)
    assert live.a8_m_s2 == pytest.approx(math.sqrt(np.sum(y ** 2) / fs / EIGHT_HOURS_S), rel=1e-9)
    assert live.vdv_m_s175 == pytest.approx(vdv(x, fs), rel=1e-9)
    assert live.motion_s == pytest.approx(12.0)
    after = exposure_of_signal(x, fs, 12.0, a8_before_m_s2=0.3, vdv_before_m_s175=4.0)
    for name in ("a8_m_s2", "vdv_m_s175", "aw_m_s2_rms", "a8_today_m_s2", "vdv_today_m_s175"):
        assert getattr(live, name) == pytest.approx(getattr(after, name), rel=1e-9), name
    assert live.a8_today_m_s2 == pytest.approx(math.hypot(live.a8_m_s2, 0.3), rel=1e-12)
    assert live.vdv_today_m_s175 == pytest.approx((live.vdv_m_s175 ** 4 + 4.0 ** 4) ** 0.25)
    # a gap is filled, not counted as stillness (zero-filling would lower the dose)
    zero_filled = signal.sosfilt(wk_sos(fs), np.nan_to_num(x))
    assert live.vdv_m_s175 > float(np.sum(zero_filled ** 4) / fs) ** 0.25
    assert np.array_equal(fill_lost(np.array([np.nan, 1.0, np.nan, 3.0, np.nan])),
                          [1.0, 1.0, 2.0, 3.0, 3.0])


def test_combine_today_takes_records_pairs_and_mappings():
    a8_day, vdv_day = combine_today([ExposureSummary(10, 1, 0.3, 4.0, 0, 0), (0.4, 3.0),
                                     {"a8_m_s2": 0.0, "vdv_m_s175": 2.0}])
    assert a8_day == pytest.approx(0.5)
    assert vdv_day == pytest.approx((4.0 ** 4 + 3.0 ** 4 + 2.0 ** 4) ** 0.25)
    assert combine_today([]) == (0.0, 0.0)


def test_meter_block_products_equal_sosfilt():
    """The live meter filters the engine's blocks by matrix products whose state is sosfilt's
    zi: blocks of 100 (products), one of 37 in between (sosfilt with the same state), equal to
    sosfilt over the whole signal to rounding."""
    from scipy import signal as sig
    from protocols.exposure import _SosBlocks, wk_sos
    fs = 1000.0
    sos = wk_sos(fs)
    x = np.random.default_rng(5).normal(size=2037) * 3.0
    blocks = _SosBlocks(sos, 100)
    zi = np.zeros((sos.shape[0], 2))
    out = []
    for a, b in [(0, 1000), (1000, 1037), (1037, 2037)]:
        for i in range(a, b, 100 if b - a >= 100 else b - a):
            seg = x[i:min(i + 100, b)]
            y, zi = (blocks.filter(seg, zi) if seg.size == 100 else sig.sosfilt(sos, seg, zi=zi))
            out.append(y)
    want = sig.sosfilt(sos, x)
    np.testing.assert_allclose(np.concatenate(out), want, rtol=0, atol=1e-11 * np.abs(want).max())
