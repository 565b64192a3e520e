"""Issue 12: the rig subject's own modes fitted to the measured head/feet transmissibility
(protocols/subject_fit.py) and the drive prediction from the apparent mass they give
(protocols/platform_gain.py, ``modes=``), against the simulated rig's own plant
(benchmarks/bench_prediction.py) for a subject unlike the predicting model."""
from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest

import model
from protocols.subject_fit import SubjectModes

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_prediction",
                                               ROOT / "benchmarks" / "bench_prediction.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

TOL = 0.02
RIGHT = bench.platform_prior(bench.RigParams())


@pytest.fixture(scope="module")
def us_modes():
    return bench.standard_case()[3].modes(("H", "force"))


def test_the_model_modes_reproduce_the_model(us_modes):
    """With nothing fitted the family is the model itself: T and the apparent mass."""
    us = bench.standard_case()[3]
    sm = SubjectModes(us_modes)
    f = np.geomspace(1.0, 80.0, 60)
    t, m = sm.response(f)
    assert np.max(np.abs(t / us.transmissibility(f) - 1)) < 1e-9
    assert np.max(np.abs(m / us.apparent_mass_kg(f) - 1)) < 1e-9


def test_the_whole_body_mode_is_found_from_points_below_it(us_modes):
    """in-50th-male's whole-body mode is at 6.32 Hz (us-50th-male's 5.44): the measured T at
    2-4 Hz alone, before the resonance, puts the fitted mode within 2 % of it (the model's is
    14 % off), and through 6 Hz within 0.5 %."""
    truth = model.build_model(model.load_subject(model.resolve_subject("in-50th-male")))
    sm = SubjectModes(us_modes)
    assert abs(sm.frequencies_hz()[0] / 6.32 - 1) > 0.1
    heads = {f: complex(truth.transmissibility(f)) for f in (20.0, 2.0, 2.5, 3.0, 3.5, 4.0)}
    sm.fit(heads)
    assert abs(sm.frequencies_hz()[0] / 6.32 - 1) < 0.02, sm.frequencies_hz()
    heads.update({f: complex(truth.transmissibility(f)) for f in (4.5, 5.0, 5.5, 6.0)})
    sm.fit(heads)
    assert abs(sm.frequencies_hz()[0] / 6.32 - 1) < 0.005, sm.frequencies_hz()


def test_the_measured_modes_land_a_subject_unlike_the_model():
    """in-50th-male on the us-50th-male model: with the apparent mass of the modes fitted to
    the measured T, >= 90 % of the standard protocol's steps are predicted within 0.8 % and
    >= 80 % land (30/37; with the model's own modes 59 % and 35 %: its resonance at 6-10 Hz
    missed by 2-6 %, here each of them within 0.8 %), no first drive above the tolerance, u
    honest."""
    rows, fit_ms = bench.run_case("in-50th-male", RIGHT)
    s = bench.summarise("", rows, fit_ms, TOL, show=False)
    bench.MODAL = False
    try:
        old = bench.summarise("", *bench.run_case("in-50th-male", RIGHT), TOL, show=False)
    finally:
        bench.MODAL = True
    assert s["within08"] >= 0.9 and s["lands"] * len(rows) >= 30, (s["within08"], s["lands"])
    assert s["over"] == 0 and s["dishonest"] == 0
    assert old["within08"] < 0.7 and s["lands"] > old["lands"] + 0.3
    resonance = [abs(e) for r, e in zip(rows, s["errors"]) if 6.5 <= r[0] <= 10.0]
    old_resonance = [abs(e) for r, e in zip(rows, old["errors"]) if 6.5 <= r[0] <= 10.0]
    assert max(resonance) <= 0.008 < max(old_resonance), (resonance, old_resonance)


def test_the_platform_held_at_all_the_points_lands_one_more(monkeypatch):
    """The platform's constants held at the fit of all the points (GLOBAL_PLATFORM): for
    in-50th-male one step more lands (9 Hz, where the local fit alone trades the platform's
    mass against the subject's), none passes the tolerance, u stays honest."""
    import protocols.platform_gain as pg_module
    held = bench.summarise("", *bench.run_case("in-50th-male", RIGHT), TOL, show=False)
    monkeypatch.setattr(pg_module, "GLOBAL_PLATFORM", False)
    local = bench.summarise("", *bench.run_case("in-50th-male", RIGHT), TOL, show=False)
    assert held["lands"] > local["lands"], (held["lands"], local["lands"])
    assert held["over"] == 0 and held["dishonest"] == 0


def test_a_settle_level_measured_better_is_fitted_again(monkeypatch):
    """The step runner remembers a step's settle level first (the fit toward the next step
    starts from it) and the measurement's after it; near a resonance a settle level 0.3 % off
    (as on the simulated rig at 3 and 5.5 Hz) moves the next prediction by up to 4x as much,
    so a point remembered again more than REFIT_CHANGE off is fitted again: in-50th-male with
    settle levels off by 0.3 % (sd) lands as many steps as with exact ones, and more than
    without the refit."""
    import protocols.platform_gain as pg_module
    exact = bench.summarise("", *bench.run_case("in-50th-male", RIGHT), TOL, show=False)
    off = bench.summarise("", *bench.run_case("in-50th-male", RIGHT, settle_error=0.003), TOL,
                          show=False)
    assert off["lands"] >= exact["lands"] and off["over"] == 0, (off["lands"], exact["lands"])
    monkeypatch.setattr(pg_module, "REFIT_CHANGE", float("inf"))
    stale = bench.summarise("", *bench.run_case("in-50th-male", RIGHT, settle_error=0.003), TOL,
                            show=False)
    assert stale["lands"] < off["lands"], (stale["lands"], off["lands"])
