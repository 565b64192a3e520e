"""Issue 12: the drive prediction for a new frequency (protocols/platform_gain.py) with the empty
platform's calibration as its prior, and its uncertainty u: checked against the simulated rig's
own plant (the converged V per m/s² of the standard protocol's steps, replayed offline as the
step runner feeds them, ``benchmarks/bench_prediction.py``), for the predicted subject and for
rig subjects unlike the model, with the calibration right and off by 20 %."""
from __future__ import annotations

import importlib.util
import pathlib
import time

import numpy as np
import pytest

import protocols.platform_gain as pg_module
from protocols.platform_gain import UNKNOWN, PlatformGain

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_prediction",
                                               ROOT / "benchmarks" / "bench_prediction.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

TOL = 0.02                 # the standard protocol's level tolerance
RIGHT = bench.platform_prior(bench.RigParams())
OFF = bench.platform_prior(bench.RigParams(), bench.OFF)


@pytest.fixture(scope="module")
def model_mass():
    return bench.standard_case()[3].apparent_mass_kg


def wait(pg: PlatformGain) -> None:
    pg.wait_fit(30.0)
    assert not pg.fitting()


def one_point(model_mass, subject: str, prior, f0: float = 2.0) -> PlatformGain:
    """A predictor that knows the loop check's point at ``f0`` (0.5 V peak) and nothing more."""
    plant = bench.TruePlant(subject)
    pg = PlatformGain(model_mass, platform=prior)
    pg.remember(f0, 0.5, plant.feet_at(f0, 0.5))
    return pg


@pytest.mark.parametrize("subject", ["us-50th-male", "in-50th-male"])
def test_prior_predicts_from_the_loop_check_alone(model_mass, subject):
    """With the calibration, the form predicts from the loop check's point alone (its first
    fit starts by itself; without a calibration nothing but the memory's untrusted guess): far
    from the point within 5 %, each miss within u; near the loaded platform's suspension mode
    (~2.5 Hz) u says that the ratio is sensitive (not trusted: the step approaches from below)."""
    plant = bench.TruePlant(subject)
    bare = one_point(model_mass, subject, None)
    assert bare.predict(12.5)[1] == UNKNOWN and bare.last_source == "memory"
    pg = one_point(model_mass, subject, RIGHT)
    wait(pg)
    for f in (12.5, 3.0, 2.5):
        true = plant.drive_for(f, 2.942) / 2.942
        g, u = pg.predict(f)
        assert pg.last_source == "physical"
        assert abs(g / true - 1) <= u, (f, g / true - 1, u)
        if f == 12.5:
            assert abs(g / true - 1) < 0.05, g / true - 1
        if f == 2.5:
            assert u > 3 * TOL, u
    pg.start_fit(2.5)                            # toward the step: as good, no worse
    wait(pg)
    g, u = pg.predict(2.5)
    assert abs(g / (plant.drive_for(2.5, 2.942) / 2.942) - 1) <= u


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_the_predicted_subject_lands_and_u_is_honest(noise):
    """The rig subject is the model: >= 80 % of the standard protocol's steps land (the drive
    the step runner sets from the prediction and u is within 0.8 % of the need), with the
    measured levels exact or ± 0.1 %, and no miss exceeds u."""
    rows, fit_ms = bench.run_case("us-50th-male", RIGHT, noise=noise)
    s = bench.summarise("", rows, fit_ms, TOL, show=False)
    assert s["within08"] >= 0.97
    assert s["lands"] >= 0.8, s["lands"]
    assert s["dishonest"] == 0 and s["over"] == 0


@pytest.mark.parametrize("noise", [0.0, 0.001])
@pytest.mark.parametrize("subject", ["in-50th-male", "in-subject-mj"])
@pytest.mark.parametrize("prior", [RIGHT, OFF], ids=["right", "off20"])
def test_a_subject_unlike_the_model_never_overshoots(subject, prior, noise):
    """A lighter rig subject (the model's shape misses it by up to ±10 %) and a calibration
    right or 20 % off, the measured levels exact or ± 0.1 %: u bounds the realised misses (at
    most two steps beyond it) and no first drive of a step passes target x (1 + tolerance)."""
    rows, fit_ms = bench.run_case(subject, prior, noise=noise)
    s = bench.summarise("", rows, fit_ms, TOL, show=False)
    assert s["over"] == 0
    assert s["dishonest"] <= 2, [(r[0], e, u) for r, e, u in zip(rows, s["errors"], s["u"])
                                 if abs(e) > u]
    # where u trusts a glide (u within 3 x the tolerance) the miss is within max(u, tolerance)
    for r, e, u in zip(rows, s["errors"], s["u"]):
        if u <= 3 * TOL:
            assert e <= max(u, TOL) + 1e-9, (r[0], e, u)


def test_a_wrong_calibration_is_less_trusted_but_safe():
    """The calibration 20 % off (claiming 5 %): the points override it (most steps still within
    0.8 %), u is larger than with the right one, and no miss passes u."""
    right = bench.summarise("", *bench.run_case("us-50th-male", RIGHT), TOL, show=False)
    off = bench.summarise("", *bench.run_case("us-50th-male", OFF), TOL, show=False)
    assert off["mean_u"] > 1.5 * right["mean_u"]
    assert off["dishonest"] == 0 and off["over"] == 0
    assert off["within08"] >= 0.75


def test_u_follows_the_misses(model_mass):
    """A plant that changes under the form (from 14 Hz on the points are 5 % above the rig's,
    as if the subject had shifted his stance): the jump is missed, the miss raises u at once
    (at least twice the miss), and the misses after it are within u."""
    plant = bench.TruePlant("us-50th-male")
    pg = PlatformGain(model_mass, platform=RIGHT)
    freqs = [10.0, 11.0, 12.5, 14.0, 15.0, 16.0, 17.0, 18.0]
    pg.remember(freqs[0], 1.0, 1.0 / (plant.drive_for(freqs[0], 2.942) / 2.942))
    misses = []
    for f in freqs[1:]:
        pg.start_fit(f)
        wait(pg)
        g, u = pg.predict(f)
        true = plant.drive_for(f, 2.942) / 2.942 * (1.05 if f >= 14.0 else 1.0)
        misses.append((f, g / true - 1, u))
        pg.remember(f, true, 1.0, predicted=g)
    jump = [m for m in misses if m[0] == 14.0][0]
    after = [m for m in misses if m[0] > 14.0]
    assert jump[1] < -0.04 and abs(jump[1]) > jump[2], misses      # unforeseeable, missed
    assert after[0][2] >= 2 * abs(jump[1]), misses                  # u says so at once
    assert all(abs(e) <= u for _, e, u in after), misses


def test_the_first_fit_from_a_prior_is_quick_and_in_the_background(model_mass):
    """start_fit returns at once (the fit runs in its thread); predict() never fits."""
    pg = one_point(model_mass, "us-50th-male", RIGHT)
    wait(pg)
    t0 = time.perf_counter()
    pg.start_fit(2.5)
    started_s = time.perf_counter() - t0
    wait(pg)
    assert pg._fit is not None and started_s < 0.05
    calls = []
    original = pg._fitted_to
    pg._fitted_to = lambda *a, **k: calls.append(a) or original(*a, **k)
    pg.predict(3.0)
    pg.predict(2.5)
    assert calls == []


def test_the_predictor_never_reads_the_rig_truth():
    """protocols/ may not import the simulated rig nor read its truth (the rig file's
    /rig/sim_truth_json): the prediction rests on the calibration, the model and the points."""
    text = pathlib.Path(pg_module.__file__).read_text()
    for word in ("sim_hardware", "sim_truth", "truth", "h5py"):
        assert word not in text, word


# ---------------------------------------------------------------- the calibration's own claim
def probed(model_mass, subject: str, prior) -> tuple[PlatformGain, "bench.TruePlant"]:
    """A predictor fed as the step runner feeds it before the first step: the loop check's point
    at 20 Hz (0.5 V peak), then the first step's probe at 2 Hz at a quarter of the level."""
    plant = bench.TruePlant(subject)
    pg = one_point(model_mass, subject, prior, f0=20.0)
    wait(pg)
    g, u = pg.predict(2.0)
    v = 0.25 * 2.942 * g
    pg.remember_probe(2.0, v, plant.feet_at(2.0, v), 0.002, predicted=g)
    pg.start_fit(2.5)
    wait(pg)
    return pg, plant


def test_a_right_calibration_claiming_1_percent_is_trusted_and_lands_the_steps_after_the_mode(
        model_mass):
    """The simulated rig's calibration claims 1 % and is right: the loop check and the probe
    agree with it, so it is held to 1 % (not 10 %): u at 2.5 Hz (the loaded platform's mode)
    is well below the weak prior's and still covers the miss; over the sweep 3.5, 4 and 5 Hz
    land (they did not with the calibration held to 10 %), >= 35/37 in all, none over."""
    pg, plant = probed(model_mass, "us-50th-male", RIGHT)
    assert pg.trusting
    g, u = pg.predict(2.5)
    assert pg.last_trusted
    weak, _ = probed(model_mass, "us-50th-male", bench.platform_prior(bench.RigParams(), rel=0.1))
    assert not weak.trusting
    u_weak = weak.predict(2.5)[1]
    assert u < 0.7 * u_weak, (u, u_weak)
    assert abs(g / (plant.drive_for(2.5, 2.942) / 2.942) - 1) <= u
    rows, fit_ms = bench.run_case("us-50th-male", RIGHT)
    s = bench.summarise("", rows, fit_ms, TOL, show=False)
    landed = {r[0] for r in rows if bench.outcome(r[1], r[2], r[3], TOL)[1]
              and abs(bench.outcome(r[1], r[2], r[3], TOL)[0] - 1) <= bench.LAND_FRACTION * TOL}
    assert {3.5, 4.0, 5.0} <= landed, sorted(landed)
    assert s["lands"] * len(rows) >= 35 and s["over"] == 0 and s["dishonest"] == 0
    held_weakly = bench.run_case("us-50th-male", bench.platform_prior(bench.RigParams(), rel=0.1))
    assert s["lands"] > bench.summarise("", *held_weakly, TOL, show=False)["lands"]


@pytest.mark.parametrize("subject", ["us-50th-male", "in-50th-male", "heavy"])
def test_a_calibration_20_percent_off_claiming_1_percent_is_caught_and_never_overshoots(
        model_mass, subject):
    """The calibration 20 % off while claiming 1 % (the dangerous one): the loop check's point
    alone disagrees with it (it is then held weakly for good), and no step's first drive
    passes target x (1 + tolerance)."""
    subject = dict(bench.rig_subjects())["heavy x1.3 (97 kg)"] if subject == "heavy" else subject
    pg = one_point(model_mass, subject, OFF, f0=20.0)
    wait(pg)
    assert OFF.relative_uncertainty == 0.01 and not pg.trusting, pg.chi2
    s = bench.summarise("", *bench.run_case(subject, OFF), TOL, show=False)
    assert s["over"] == 0


@pytest.mark.parametrize("off", [(1.0, 1.2, 1.0, 1.0), (1.0, 1.0, 1.0, 0.8)], ids=["k+20", "s-20"])
def test_a_far_point_does_not_vouch_for_what_it_cannot_see(model_mass, off):
    """One parameter 20 % off, claiming 1 %, which the loop check's 20 Hz point hardly sees
    (the stiffness: k/ω² is 2 kg of 67 there) or which the subject's mass there absorbs (the
    force per volt): the 2 Hz prediction from that point alone does not lean on it (u beyond
    approach_uncertainty: the step runner probes 2 Hz first), the probe then misses what the
    calibration held to its claim predicted there beyond its u (it is held weakly), and no step of the predicted
    subject or of the heavy one overshoots. (in-50th-male with k 20 % off does once, at the
    same step as with the calibration held weakly: see the module doc.)"""
    prior = bench.platform_prior(bench.RigParams(), off)
    pg = one_point(model_mass, "us-50th-male", prior, f0=20.0)
    wait(pg)
    assert pg.trusting                      # the 20 Hz point does not show it ...
    g, u = pg.predict(2.0)
    assert not pg.last_trusted and u > bench.OPT.approach_uncertainty, u
    probed_pg, _ = probed(model_mass, "us-50th-male", prior)
    assert not probed_pg.trusting           # ... the probe does: held weakly from there
    for subject in ("us-50th-male", dict(bench.rig_subjects())["heavy x1.3 (97 kg)"]):
        s = bench.summarise("", *bench.run_case(subject, prior), TOL, show=False)
        assert s["over"] == 0, subject


def test_one_small_miss_does_not_make_the_shape_trusted(model_mass):
    """us-50th-male-table-3.4 (the model's form with other parameters) is missed by only
    0.1 % at 2.5 Hz, like the predicted subject, and by +3 % at 3 Hz: after one small miss
    nearby u still covers that (the model's local shape mismatch is not yet ruled out), so
    the 3 Hz step does not pass the tolerance."""
    rows, fit_ms = bench.run_case("us-50th-male-table-3.4", RIGHT)
    r = [x for x in rows if x[0] == 3.0][0]
    assert r[1] / r[2] - 1 > 0.02                      # the miss is there ...
    assert bench.outcome(r[1], r[2], r[3], TOL)[0] <= 1 + TOL   # ... and u covers it
    assert bench.summarise("", rows, fit_ms, TOL, show=False)["over"] == 0
