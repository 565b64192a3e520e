"""The model's frequency response (all 13 free masses): naive and fast side by side, in one run.

naive  one 13 x 13 solve per frequency in a Python loop: the dynamic stiffness
       K + jωC − ω²M and the right-hand side (K + jωC) 1 built at each frequency from the
       model's matrices, then ``np.linalg.solve`` (per subject, for a batch);
direct the same solve batched over the frequencies in one numpy call (for reference);
fast   the impedance method (model/impedance.py, on the half body: model/halfbody.py):
       ``BodyModel.frf_all`` on a built model (its frequency-independent coefficients and
       evaluator kept from the first call), and the same including that first computation; for
       a batch, one ``impedance.transmissibility`` call for all subjects from their masses,
       springs and dashpots (nothing kept).

Cases: one subject (us-50th-male, Model 3) at the standard protocol's 37 frequencies and at a
dense grid (2000 frequencies, 0.5-80 Hz); the same subject with its left leg 1 % heavier and
stiffer at the 37 frequencies (left and right differ: the whole tree's evaluation); a batch of
200 perturbed subjects (every measurement and the mass scaled by ±5 %, uniformly at random;
200 is the prediction band's default) at the 37 frequencies and at 400 frequencies. The
methods take turns in rounds (15 for the protocol's grid), so load on a shared machine hits
them alike; in each round a method's time per call is the best of a few runs of many calls in a row, warm (as timeit
measures); printed per method are the min and the median over the rounds, and the ratio naive
/ fast of each round, its min and median.
What is shared: each side gets the model built (naive: its M, K, C matrices; fast: the model's
kept coefficients and evaluator, or, for "1st call", nothing kept); neither keeps anything per
frequency grid. The largest relative difference of the fast result to the direct solve is
printed beside (target 1e-9).

Run: python benchmarks/bench_model.py
"""
from __future__ import annotations

import dataclasses
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from model import SubjectError, build_model, halfbody, impedance, load_subject  # noqa: E402
from model.body import relative_response_direct  # noqa: E402
from model.elements import FREE_NAMES, assemble  # noqa: E402
from protocols.spec import load_protocol  # noqa: E402

TARGET = 20.0


def naive(M, K, C, freqs):
    """One 13 x 13 solve per frequency, in a Python loop (M, K, C: one subject's matrices)."""
    out = np.empty((freqs.size, M.shape[0]), complex)
    for i, f in enumerate(freqs):
        w = 2 * np.pi * f
        kc = K + 1j * w * C
        out[i] = np.linalg.solve(kc - w * w * M, kc.sum(axis=1))
    return out


def rounds(fns, repeat, calls):
    """Time (s) per call of each function, (repeat, len(fns)): ``repeat`` rounds in which the
    functions take turns (so the machine's load hits them alike, and the rounds show how the
    figures spread). ``calls[i] = (number, best_of)``: in a round, function i's time is the
    best of ``best_of`` runs of ``number`` calls in a row, divided by ``number`` (as timeit
    measures: warm, the timer's own cost spread over the calls)."""
    t = np.empty((repeat, len(fns)))
    for r in range(repeat):
        for i, (fn, (number, best_of)) in enumerate(zip(fns, calls)):
            best = np.inf
            for _ in range(best_of):
                t0 = time.perf_counter()
                for _ in range(number):
                    fn()
                best = min(best, (time.perf_counter() - t0) / number)
            t[r, i] = best
    return t


def max_rel(a, d):
    return float(np.max(np.abs(a - d) / np.abs(d)))


def report(label, names, t, scale_unit):
    """Print each method's min and median time over the rounds and, for every method after the
    first (the naive loop), the ratio naive / method per round, its min and median; return
    the (min, median) ratio of the second (the fast method)."""
    scale, unit = scale_unit
    digits = 1 if t.min() * scale >= 10 else 3
    print(f"{label} ({t.shape[0]} rounds)")
    print(f"  {'':16s}{'min':>12s}{'median':>12s}     naive / this per round: min, median")
    ratios = []
    for i, name in enumerate(names):
        lo, med = t[:, i].min() * scale, np.median(t[:, i]) * scale
        line = f"  {name:16s}{lo:9.{digits}f} {unit}{med:9.{digits}f} {unit}"
        if i:
            r = t[:, 0] / t[:, i]
            ratios.append((float(r.min()), float(np.median(r))))
            line += f"     {r.min():6.1f}x {np.median(r):6.1f}x"
        print(line)
    return ratios[[n.startswith("fast") for n in names[1:]].index(True)]


def one_subject(subject, freqs, label, repeat, calls):
    m = build_model(subject, variant=3)
    M, K, C = m.mass_kg, m.stiffness_N_per_m, m.damping_N_s_per_m

    def fresh():          # what the model keeps dropped: computed again in the call
        m.__dict__.pop("frf_coefficients", None)
        m.__dict__.pop("_frf", None)
        m.frf_all(freqs)

    m.frf_all(freqs)
    t = rounds([lambda: naive(M, K, C, freqs), lambda: m.frf_all(freqs, method="direct"),
                lambda: m.frf_all(freqs), fresh], repeat, calls)
    d = m.frf_all(freqs, method="direct")
    rel = max(max_rel(m.frf_all(freqs), d), max_rel(naive(M, K, C, freqs), d))
    ratio = report(f"{label}: one subject, {freqs.size} frequencies x 13 masses, per call",
                   ["naive loop", "direct solve", "fast, kept", "fast, 1st call"], t,
                   (1e6, "us") if freqs.size < 100 else (1e3, "ms"))
    print("  (1st call: the model's coefficients and evaluator computed in the call)")
    print(f"  max relative difference to the direct solve {rel:.1e}")
    return ratio, rel


def sides_differ(subject, freqs, label, repeat, calls):
    """The same for a model whose left and right differ (the left leg's masses and springs
    1 % up: no measurement set gives it, a segment table could): the whole tree's evaluation,
    kept as a model keeps it (``impedance.evaluator``)."""
    m = build_model(subject, variant=3)
    mass = np.diag(m.mass_kg).copy()
    k = np.array([x.stiffness_N_per_m for x in m.springs])
    c = np.array([x.damping_N_s_per_m for x in m.springs])
    mass[[FREE_NAMES.index("LUL"), FREE_NAMES.index("LLL")]] *= 1.01
    k[[i for i, x in enumerate(m.springs) if x.name in ("K10", "K12", "K14")]] *= 1.01
    M, K, C = np.diag(mass), assemble(k), assemble(c)
    frf = impedance.evaluator(impedance.coefficients(mass, k, c))
    assert halfbody.coefficients(impedance.coefficients(mass, k, c)) is None
    t = rounds([lambda: naive(M, K, C, freqs), lambda: frf(freqs)], repeat, calls)
    rel = max_rel(frf(freqs), relative_response_direct(M, K, C, freqs))
    ratio = report(f"{label}: one subject whose left and right differ, {freqs.size} frequencies "
                   "x 13 masses, per call", ["naive loop", "fast, kept"], t, (1e6, "us"))
    print(f"  max relative difference to the direct solve {rel:.1e}")
    return ratio, rel


def perturbed(subject, n, rng):
    models, rejected = [], 0
    while len(models) < n:
        scale = rng.uniform(0.95, 1.05, size=len(subject.anthropometry_cm) + 1)
        anth = {k: v * s for (k, v), s in zip(subject.anthropometry_cm.items(), scale)}
        try:
            models.append(build_model(dataclasses.replace(subject, anthropometry_cm=anth,
                                                          mass_kg=subject.mass_kg * scale[-1]),
                                      variant=3))
        except SubjectError:      # e.g. a negative neck length L1 - L2 - L6 (1.24 cm nominal)
            rejected += 1
    return models, rejected


def batch(models, freqs, label, repeat):
    mats = [(x.mass_kg, x.stiffness_N_per_m, x.damping_N_s_per_m) for x in models]
    masses = np.stack([np.diag(x.mass_kg) for x in models])
    springs = np.array([[k.stiffness_N_per_m for k in x.springs] for x in models])
    dashpots = np.array([[k.damping_N_s_per_m for k in x.springs] for x in models])

    def naive_all():
        return [naive(M, K, C, freqs) for M, K, C in mats]

    def fast():
        return impedance.transmissibility(masses, springs, dashpots, freqs)

    t = rounds([naive_all, fast], repeat, [(1, 1), (5, 3)])   # the naive loop: long calls
    T = fast()
    rel = max(max_rel(T[i], relative_response_direct(*mats[i], freqs))
              for i in range(0, len(models), max(1, len(models) // 20)))
    n = len(models) * freqs.size
    ratio = report(f"{label}: {len(models)} subjects x {freqs.size} frequencies x 13 masses, "
                   "per call", ["naive loop", "fast, batch"], t, (1e3, "ms"))
    print(f"  fast: {n / np.median(t[:, 1]):,.0f} points/s (median)")
    print(f"  max relative difference to the direct solve {rel:.1e} (every 10th subject)")
    return ratio, rel


def main() -> int:
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    subject = load_subject("us-50th-male")
    protocol = np.asarray(load_protocol("standard").frequencies_hz)
    dense = np.linspace(0.5, 80.0, 2000)
    ratios = {}
    ratios["1 x 37"] = one_subject(subject, protocol, "standard protocol", 15,
                                   [(2, 5), (10, 5), (100, 5), (20, 5)])
    ratios["1 x 37, sides differ"] = sides_differ(subject, protocol, "standard protocol", 15,
                                                  [(2, 5), (100, 5)])
    ratios["1 x 2000"] = one_subject(subject, dense, "dense grid", 5,
                                     [(1, 3), (1, 3), (10, 3), (10, 3)])
    models, rejected = perturbed(subject, 200, np.random.default_rng(0))
    print(f"({rejected} perturbed draws refused as geometrically impossible)")
    ratios["200 x 37"] = batch(models, protocol, "standard protocol", 5)
    ratios["200 x 400"] = batch(models, np.linspace(0.5, 80.0, 400), "dense grid", 3)
    worst = min(r[0] for r, _ in ratios.values())
    err = max(e for _, e in ratios.values())
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} at the end")
    print("fast vs naive (min / median over rounds): "
          + ", ".join(f"{k} {lo:.0f}x / {med:.0f}x" for k, ((lo, med), _) in ratios.items())
          + f"; lowest {worst:.1f}x (target >= {TARGET:.0f}x): "
          + ("MET" if worst >= TARGET else "NOT MET")
          + f"; max relative difference to the direct solve {err:.1e} (target 1e-9): "
          + ("MET" if err <= 1e-9 else "NOT MET"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
