"""The prediction band (`wbv model response --band`): brackets the nominal, and each documented
input uncertainty contributes what it should."""
import json

import numpy as np
import pytest

from model import ANTHROPOMETRY_KEYS, SEGMENT_NAMES, load_subject
from model.band import MEASUREMENT_SD_CM, MODULUS_SIGMA_LN, Uncertainties, prediction_band
from model.damping import CLOSURE_RANGES, GROUPS, DampingModel
from wbvcli.main import main

F = np.array([2.0, 4.0, 5.25, 6.0, 8.0, 12.5, 17.0, 20.0, 22.25, 25.0, 27.5, 36.0, 44.0, 50.0])


@pytest.fixture(scope="module")
def subject():
    return load_subject("us-50th-male")


@pytest.fixture(scope="module")
def band(subject):
    return prediction_band(subject, F, samples=300)


def test_brackets_the_nominal(band):
    n = np.abs(band.nominal)
    assert np.all(band.p05 <= n) and np.all(n <= band.p95)
    assert np.all(band.p05 > 0) and np.all(band.p95 > band.p05)
    # widened only where the nominal is an extreme that the draws move away from: at a
    # resonance (5.25, 27.5 Hz: a draw of another modulus has its peak elsewhere, lower here)
    # or the arms' antiresonance near 22 Hz
    assert band.widened.any()
    fine = np.arange(1.0, 60.0, 0.01)
    t = np.abs(DampingModel.from_subject(load_subject("us-50th-male"), 3).model.transmissibility(
        fine, to="H"))
    extremes = fine[1:-1][(np.diff(np.sign(np.diff(t))) != 0)]
    for f in F[band.widened]:
        assert np.min(np.abs(extremes - f)) < 0.6, f


def test_each_source_alone(subject):
    none = prediction_band(subject, F, samples=20, sources=())
    assert np.allclose(none.p05, np.abs(none.nominal)) and np.allclose(none.p95, none.p05)
    parts = {s: prediction_band(subject, F, samples=300, sources=(s,))
             for s in ("anthropometry", "modulus", "damping")}
    width = {s: b.p95 - b.p05 for s, b in parts.items()}
    every = prediction_band(subject, F, samples=300)
    allw = every.p95 - every.p05
    # the modulus spread dominates (natural frequencies scale with sqrt(E)); all together is
    # about as wide as the widest single source and no wider than their sum (percentile bands
    # do not add exactly, and Monte-Carlo noise)
    assert np.median(width["modulus"] / width["damping"]) > 2
    stacked = np.stack(list(width.values()))
    assert np.all(allw >= 0.6 * stacked.max(axis=0)) and np.all(allw <= 1.2 * stacked.sum(axis=0))
    # damping alone: at the first resonance no draw exceeds the peak with every ratio at the
    # lowest factor of its range (less damping, higher peak)
    dm = DampingModel.from_subject(subject, 3)
    groups = [g for g in GROUPS if CLOSURE_RANGES[g][0] != CLOSURE_RANGES[g][1]]
    z = dm.zeta_from_groups(groups, [dm.damping_ratio[_first(g)] *
                                     np.sqrt(CLOSURE_RANGES[g][0] / CLOSURE_RANGES[g][1])
                                     for g in groups])
    peak_hi = np.abs(dm.head(z, [5.25]))[0]
    assert parts["damping"].p95[2] <= peak_hi
    assert parts["damping"].p95[2] > np.abs(parts["damping"].nominal[2])
    # modulus alone: narrowest at the quasi-static end (2 Hz), relative to |T|
    rel_mod = width["modulus"] / np.abs(parts["modulus"].nominal)
    assert np.argmin(rel_mod) == 0 and rel_mod[0] < 0.35


def test_modulus_spread_is_the_leg_stiffness_range_the_thesis_cites():
    """σ_ln of the modulus factor: Greene and McMahon's five subjects, 19.7-55.3 kN/m (thesis
    §3.1), their log-range over the mean range of five normal draws (2.326)."""
    assert MODULUS_SIGMA_LN == pytest.approx(np.log(55.3 / 19.7) / 2.326, rel=1e-12)
    assert 0.44 < MODULUS_SIGMA_LN < 0.45
    rng = np.random.default_rng(1)
    ranges = np.ptp(rng.normal(size=(200000, 5)), axis=1)
    assert ranges.mean() == pytest.approx(2.326, abs=0.005)


@pytest.mark.parametrize("source", ["anthropometry", "modulus", "damping"])
def test_band_widens_when_an_uncertainty_is_widened(subject, source):
    """Each documented spread, doubled, widens the band (the same draws, scaled: seed fixed);
    at zero the band is the nominal; every band brackets the nominal."""
    kw = dict(samples=200, sources=(source,))
    base = prediction_band(subject, F, **kw)
    wide = prediction_band(subject, F, uncertainties=Uncertainties(**{source: 2.0}), **kw)
    exact = prediction_band(subject, F, uncertainties=Uncertainties(**{source: 0.0}), **kw)
    for b in (base, wide, exact):
        n = np.abs(b.nominal)
        assert np.all(b.p05 <= n) and np.all(n <= b.p95)
    w_base, w_wide = base.p95 - base.p05, wide.p95 - wide.p05
    # wider nearly everywhere; not twice as wide: |T| >= 0 and a resonance moved far away
    # leaves |T| small, so the percentiles saturate (the modulus at 2 x 0.44 most)
    assert np.mean(w_wide > w_base) >= 0.8 and w_wide.sum() > 1.2 * w_base.sum()
    assert np.allclose(exact.p05, np.abs(exact.nominal)) and np.allclose(exact.p95, exact.p05)
    assert base.to_dict()["band"]["uncertainties"]["modulus_sigma_ln"] == MODULUS_SIGMA_LN


def test_measurement_errors_are_iso_20685_allowable_errors_by_kind():
    assert set(MEASUREMENT_SD_CM) == set(ANTHROPOMETRY_KEYS)
    assert MEASUREMENT_SD_CM["standing_height"] == 0.4          # heights
    assert MEASUREMENT_SD_CM["shoulder_to_elbow_length"] == 0.5  # segment lengths
    assert MEASUREMENT_SD_CM["chest_depth"] == 0.5               # depths
    assert MEASUREMENT_SD_CM["thigh_circumference"] == 0.9       # large girths
    assert MEASUREMENT_SD_CM["calf_circumference"] == 0.4        # small girths
    assert MEASUREMENT_SD_CM["foot_length"] == 0.2               # foot
    with pytest.raises(ValueError, match="modulus"):
        Uncertainties(modulus=-1.0)


def _first(group):
    return SEGMENT_NAMES.index(GROUPS[group][0])


def test_segment_table_subject_has_no_anthropometry_to_vary():
    s = load_subject("us-50th-male-table-3.4")
    b = prediction_band(s, F, samples=10, sources=("anthropometry",))
    assert np.allclose(b.p05, np.abs(b.nominal)) and np.allclose(b.p95, b.p05)


def test_reproducible(subject):
    a = prediction_band(subject, F, samples=50, seed=3)
    b = prediction_band(subject, F, samples=50, seed=3)
    c = prediction_band(subject, F, samples=50, seed=4)
    assert np.array_equal(a.p95, b.p95) and not np.array_equal(a.p95, c.p95)


def test_samples_checked(subject):
    with pytest.raises(ValueError, match="samples"):
        prediction_band(subject, F, samples=1)
    with pytest.raises(ValueError, match="sources"):
        prediction_band(subject, F, sources=("weather",))


def test_cli(capsys):
    assert main(["model", "response", "us-50th-male", "--freqs", "2:50:4", "--band",
                 "--samples", "50", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    n = len(d["frequency_hz"])
    assert len(d["transmissibility_p05"]) == len(d["transmissibility_p95"]) == n
    assert all(lo <= t <= hi for lo, t, hi in zip(d["transmissibility_p05"],
                                                  d["transmissibility"],
                                                  d["transmissibility_p95"]))
    assert main(["model", "response", "us-50th-male", "--freqs", "2:50:4", "--json"]) == 0
    assert "transmissibility_p05" not in json.loads(capsys.readouterr().out)
    assert main(["model", "response", "us-50th-male", "--freqs", "2:50:4", "--band",
                 "--samples", "x"]) == 2
    assert "--samples" in capsys.readouterr().err


def test_engine_reports_a_step_outside_the_band():
    """The plan carries the band (lab.inputs.with_band); the engine's step runner adds an
    'outside_band' event for a measured |T| outside it - information, the sweep completes."""
    import dataclasses as dc

    from lab.inputs import with_band
    from protocols import records as R
    from protocols.engine import EngineOptions, SweepEngine
    from protocols.plan import make_plan
    from protocols.spec import load_protocol
    from support.engine_fakes import FakeRig, ListSink, default_t

    p = load_protocol("quick")
    plan = with_band(make_plan(p), load_subject("us-50th-male"), 3)
    assert all(s.predicted_p05 < s.predicted_p95 for s in plan)
    # the fake rig's subject is not the model's: put the band around its truth except at 10 Hz
    plan = tuple(dc.replace(s, predicted_p05=0.9 * abs(default_t(s.frequency_hz)),
                            predicted_p95=1.1 * abs(default_t(s.frequency_hz))
                            * (0.5 if s.frequency_hz == 10.0 else 1.0)) for s in plan)
    sink = ListSink()
    st = R.SessionStarted("s1", p.name, "2026-01-01T00:00:00+00:00", "0", 1000.0, "", "", "",
                          {}, tuple(s.to_dict() for s in plan))
    end = SweepEngine(FakeRig(), plan, [sink], protocol=p, predict=default_t, started=st,
                      options=EngineOptions()).run()
    assert end.status == "completed"
    outside = [e for e in sink.of(R.Event) if e.kind == "outside_band"]
    assert len(outside) == 1 and "step 3" in outside[0].message
    assert outside[0].data["p95"] == pytest.approx(0.55 * abs(default_t(10.0)))
