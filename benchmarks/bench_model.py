"""The model's frequency response (all 13 free masses): naive and fast side by side, in one run.

naive  one 13 x 13 solve per frequency in a Python loop: the dynamic stiffness
       K + jωC − ω²M and the right-hand side (K + jωC) 1 built at each frequency from the
       model's matrices, then ``np.linalg.solve`` (per subject, for a batch);
direct the same solve batched over the frequencies in one numpy call (for reference);
fast   the impedance method (model/impedance.py): ``BodyModel.frf_all`` on a built model (its
       frequency-independent coefficients kept from the first call), and the same including
       that first computation; for a batch, one ``impedance.transmissibility`` call for all
       subjects from their masses, springs and dashpots (nothing kept).

Cases: one subject (us-50th-male, Model 3) at the standard protocol's 37 frequencies and at a
dense grid (2000 frequencies, 0.5-80 Hz); a batch of 200 perturbed subjects (every
measurement and the mass scaled by ±5 %, uniformly at random; 200 is the prediction band's
default) at the 37 frequencies and at 400 frequencies. Each time is the best of repeated
calls, warm (as timeit measures); the methods take turns in rounds of 5 calls, so load on a
shared machine hits them alike. The largest
relative difference of the fast result to the direct solve is printed beside (target 1e-9).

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

from model import SubjectError, build_model, impedance, load_subject  # noqa: E402
from model.body import relative_response_direct  # noqa: E402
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


def interleaved(fns, repeat, inner=5):
    """Best time (s) of each function: ``repeat`` rounds, each calling every function ``inner``
    times in a row (a function's first call after another's runs with cold caches: the best of
    the row is its warm time, as timeit measures; the rounds spread the machine's load over
    all functions alike)."""
    best = [np.inf] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            for _ in range(inner):
                t0 = time.perf_counter()
                fn()
                best[i] = min(best[i], time.perf_counter() - t0)
    return best


def max_rel(a, d):
    return float(np.max(np.abs(a - d) / np.abs(d)))


def one_subject(subject, freqs, label, repeat):
    m = build_model(subject, variant=3)
    M, K, C = m.mass_kg, m.stiffness_N_per_m, m.damping_N_s_per_m

    def fresh():          # the kept coefficients dropped: computed again in the call
        m.__dict__.pop("frf_coefficients", None)
        m.__dict__.pop("_frf", None)
        m.frf_all(freqs)

    m.frf_all(freqs)
    t_naive, t_direct, t_fast, t_first = interleaved(
        [lambda: naive(M, K, C, freqs), lambda: m.frf_all(freqs, method="direct"),
         lambda: m.frf_all(freqs), fresh], repeat)
    d = m.frf_all(freqs, method="direct")
    rel = max(max_rel(m.frf_all(freqs), d), max_rel(naive(M, K, C, freqs), d))
    n = freqs.size
    print(f"{label}: one subject, {n} frequencies x 13 masses")
    print(f"  naive loop     {t_naive * 1e3:9.3f} ms")
    print(f"  direct solve   {t_direct * 1e3:9.3f} ms  ({t_naive / t_direct:6.1f}x naive)")
    print(f"  fast, kept     {t_fast * 1e3:9.3f} ms  ({t_naive / t_fast:6.1f}x naive)")
    print(f"  fast, 1st call {t_first * 1e3:9.3f} ms  ({t_naive / t_first:6.1f}x naive, "
          f"coefficients computed in the call)")
    print(f"  max relative difference to the direct solve {rel:.1e}")
    return t_naive / t_fast, rel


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

    t_naive, t_fast = interleaved([naive_all, fast], repeat, inner=1)   # long calls
    T = fast()
    rel = max(max_rel(T[i], relative_response_direct(*mats[i], freqs))
              for i in range(0, len(models), max(1, len(models) // 20)))
    n = len(models) * freqs.size
    print(f"{label}: {len(models)} subjects x {freqs.size} frequencies x 13 masses")
    print(f"  naive loop     {t_naive * 1e3:9.1f} ms  {n / t_naive:12,.0f} points/s")
    print(f"  fast, batch    {t_fast * 1e3:9.1f} ms  {n / t_fast:12,.0f} points/s  "
          f"({t_naive / t_fast:6.1f}x naive)")
    print(f"  max relative difference to the direct solve {rel:.1e} (every 10th subject)")
    return t_naive / t_fast, rel


def main() -> int:
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    subject = load_subject("us-50th-male")
    protocol = np.asarray(load_protocol("standard").frequencies_hz)
    dense = np.linspace(0.5, 80.0, 2000)
    ratios = {}
    ratios["single, 37"] = one_subject(subject, protocol, "standard protocol", 60)
    ratios["single, 2000"] = one_subject(subject, dense, "dense grid", 4)
    models, rejected = perturbed(subject, 200, np.random.default_rng(0))
    print(f"({rejected} perturbed draws refused as geometrically impossible)")
    ratios["batch 200, 37"] = batch(models, protocol, "standard protocol", 3)
    ratios["batch 200, 400"] = batch(models, np.linspace(0.5, 80.0, 400), "dense grid", 1)
    worst = min(r for r, _ in ratios.values())
    err = max(e for _, e in ratios.values())
    print("fast vs naive: " + ", ".join(f"{k} {r:.0f}x" for k, (r, _) in ratios.items())
          + f"; lowest {worst:.1f}x (target >= {TARGET:.0f}x): "
          + ("MET" if worst >= TARGET else "NOT MET")
          + f"; max relative difference to the direct solve {err:.1e} (target 1e-9): "
          + ("MET" if err <= 1e-9 else "NOT MET"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
