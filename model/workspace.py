"""Working arrays kept between evaluations of one model's frequency response (no results kept).

At the protocol's 37 frequencies an evaluation of the impedance method (:mod:`model.halfbody`,
:mod:`model.impedance`) is numpy's per-call overhead, and making its working arrays and the
~25 views of rows it uses was a quarter of it. :class:`Workspace` holds them for one shape of
evaluation; :func:`kept` makes a model's evaluator that keeps one per number of frequencies
and thread (a second thread or another grid size gets its own). Every call returns a new array.
Units: Hz in.
"""
from __future__ import annotations

import threading

import numpy as np

TWO_PI = 2.0 * np.pi


class Workspace:
    """Base of an evaluation's working arrays on the rows' values A (rows, ..., F), which the
    evaluation overwrites. With ``powers``, also the (3, 2F) real powers of jω that one product
    turns into A: 1, ω, ω² in the real and imaginary parts side by side (see :func:`kept`).
    A subclass makes its arrays and views in ``__init__`` and evaluates in ``run()``."""

    def __init__(self, A, powers=False):
        self.n = A.shape[-1]
        if powers:
            self.powers = np.zeros((3, 2 * self.n))
            self.powers[0, ::2] = 1.0                  # 1 + 0j
            self.w, self.w2 = self.powers[1, 1::2], self.powers[2, ::2]   # 0 + jω, ω² + 0j
            self.values = A.view(float)

    def run(self) -> np.ndarray:                       # pragma: no cover - abstract
        raise NotImplementedError


def kept(coef, workspace):
    """``freq_hz -> transmissibility`` for coefficients ``coef`` (rows, 3: factors of 1, s, s²)
    evaluated by ``workspace`` (a :class:`Workspace` subclass) on a 1-D float array of
    frequencies (Hz), its working arrays made once per number of frequencies and thread."""
    # s² = −ω²: the s² column negated against +ω² (exact), one numpy call less per evaluation
    against_w2 = np.ascontiguousarray(np.asarray(coef, dtype=float) * np.array([1.0, 1.0, -1.0]))
    rows = against_w2.shape[0]
    local = threading.local()

    def frf(freq_hz):
        ws = getattr(local, "ws", None)
        if ws is None or ws.n != freq_hz.size:
            ws = local.ws = workspace(np.empty((rows, freq_hz.size), complex), powers=True)
        _mul(freq_hz, TWO_PI, ws.w)
        _mul(ws.w, ws.w, ws.w2)
        _matmul(against_w2, ws.powers, ws.values)
        return ws.run()
    return frf


_mul, _matmul = np.multiply, np.matmul
