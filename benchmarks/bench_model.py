"""Frequency points per second of the model's FRF (all 13 free masses).

1. one subject (us-50th-male, Model 3): BodyModel.frf_all over a grid;
2. a batch of 1000 perturbed subjects (every measurement and the mass scaled by ±5 %,
   uniformly at random): M, K, C stacked and solved with one batched numpy solve.

Run: python benchmarks/bench_model.py
"""
from __future__ import annotations

import dataclasses
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from model import SubjectError, build_model, load_subject  # noqa: E402


def batched_frf(M, K, C, freq_hz):
    """T[s, f, i] for stacked models: M (S,13) diagonal, K, C (S,13,13)."""
    w = 2 * np.pi * np.asarray(freq_hz)
    kc = K[:, None] + 1j * w[None, :, None, None] * C[:, None]
    Z = kc - (w * w)[None, :, None, None] * (M[:, None, :, None] * np.eye(M.shape[1]))
    rhs = kc.sum(axis=3)[..., None]
    return np.linalg.solve(Z, rhs)[..., 0]


def batched_frf_modal(M, K, C, freq_hz):
    """Same FRF through a batched eigendecomposition of the state matrix (26 poles per subject):
    T = Cy V diag(1/(jω − λ)) V⁻¹ B, with Cy the absolute-acceleration rows. One eig per
    subject, then O(26·13) per frequency point."""
    S, n = M.shape
    Minv = 1.0 / M
    A = np.zeros((S, 2 * n, 2 * n))
    A[:, :n, n:] = np.eye(n)
    A[:, n:, :n] = -Minv[:, :, None] * K
    A[:, n:, n:] = -Minv[:, :, None] * C
    lam, V = np.linalg.eig(A)
    B = np.concatenate([np.zeros(n), -np.ones(n)])
    wb = np.linalg.solve(V, np.broadcast_to(B, (S, 2 * n))[..., None])[..., 0]   # (S, 2n)
    cv = np.einsum("sij,sjk->sik", A[:, n:, :], V)                               # (S, n, 2n)
    res = cv * wb[:, None, :]
    s = 1j * 2 * np.pi * np.asarray(freq_hz)
    return np.einsum("sik,sfk->sfi", res, 1.0 / (s[None, :, None] - lam[:, None, :]))


def best_of(fn, repeat=5):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    subject = load_subject("us-50th-male")
    m = build_model(subject, variant=3)
    freqs = np.linspace(0.5, 80.0, 2000)
    t = best_of(lambda: m.frf_all(freqs))
    print(f"one subject:   {freqs.size} points x 13 masses in {t * 1e3:.2f} ms -> "
          f"{freqs.size / t:,.0f} frequency points/s")

    rng = np.random.default_rng(0)
    n = 1000
    t0 = time.perf_counter()
    models = []
    rejected = 0
    while len(models) < n:
        scale = rng.uniform(0.95, 1.05, size=len(subject.anthropometry_cm) + 1)
        anth = {k: v * s for (k, v), s in zip(subject.anthropometry_cm.items(), scale)}
        try:
            models.append(build_model(dataclasses.replace(subject, anthropometry_cm=anth,
                                                          mass_kg=subject.mass_kg * scale[-1]),
                                      variant=3))
        except SubjectError:      # e.g. a negative neck length L1 - L2 - L6 (1.24 cm nominal)
            rejected += 1
    t_build = time.perf_counter() - t0
    M = np.stack([np.diag(x.mass_kg) for x in models])
    K = np.stack([x.stiffness_N_per_m for x in models])
    C = np.stack([x.damping_N_s_per_m for x in models])
    fb = np.linspace(0.5, 80.0, 200)
    assert np.allclose(batched_frf(M[:2], K[:2], C[:2], fb)[1], models[1].frf_all(fb))
    t = best_of(lambda: batched_frf(M, K, C, fb), repeat=3)
    pts = n * fb.size
    print(f"1000 subjects: {n} x {fb.size} points x 13 masses in {t:.3f} s -> "
          f"{pts / t:,.0f} frequency points/s (model building: {t_build:.2f} s, "
          f"{n / t_build:,.0f} models/s)")
    t = best_of(lambda: batched_frf_modal(M, K, C, fb), repeat=3)
    err = np.max(np.abs(batched_frf_modal(M, K, C, fb) - batched_frf(M, K, C, fb)))
    print(f"1000 subjects, modal (batched eig of the state matrix): {t:.3f} s -> "
          f"{pts / t:,.0f} frequency points/s (max |difference| to the direct solve {err:.1e})")
    f1 = np.array([x.natural_frequencies_hz()[0] for x in models])
    print(f"  ({rejected} perturbed draws refused as geometrically impossible)")
    print(f"  first natural frequency over the batch: {f1.min():.2f}..{f1.max():.2f} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
