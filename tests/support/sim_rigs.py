"""Simulated rigs opened as a session opens them (``RigConfig.from_announcement(sim.start())``
+ ``open_rig``), for a fixture: every rig made is closed and every simulated rig stopped
afterwards, in reverse order, even one a test deliberately broke."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from daq import RigConfig, open_rig
from sim_hardware import SimRig


@contextmanager
def opened_sim_rigs(**defaults) -> Iterator:
    """Yields ``make(**kw) -> (SimRig, Rig)``: a simulated rig of ``defaults`` updated by
    ``kw``, started, and the rig opened on its announcement."""
    made: list = []

    def make(**kw):
        sim = SimRig(**{**defaults, **kw})
        made.append(sim)
        r = open_rig(RigConfig.from_announcement(sim.start()))
        made.append(r)
        return sim, r

    try:
        yield make
    finally:
        for obj in reversed(made):
            try:
                obj.close() if hasattr(obj, "exciter") else obj.stop()
            except Exception:  # noqa: BLE001 - cleanup of a rig a test deliberately broke
                pass
