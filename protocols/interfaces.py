"""What the sweep engine needs of a rig, as ``typing.Protocol`` classes, and the engine's phases.

The engine is written against these, not against ``daq``'s classes: ``daq.Rig`` (its
``ExciterController`` and ``Acquisition``) conforms, and so do the in-process fakes of the unit
tests (``tests/support/fakes.py``); ``tests/test_engine_unit.py`` checks both with
``isinstance`` (the Protocols are ``runtime_checkable``). Nothing here is optional: the engine
calls every member and never probes with ``getattr``.

Units: Hz, V peak, V/s, s of rig time, samples.
"""
from __future__ import annotations

from enum import StrEnum
from typing import Protocol, runtime_checkable

from daq.acquisition import Block
from daq.exciter import ExciterStatus


class Phase(StrEnum):
    """What the engine is doing; every block is checked in the phase it was read in.
    A ``StrEnum``: ``Phase.MEASURE == "measure"``, and records carry the plain string."""

    IDLE = "idle"          # drive off (before motion, rests, pauses, after the ramp-out)
    RAMP = "ramp"          # the controller ramps the drive (in, out, to a new step)
    LEVEL = "level"        # level control: fits and updates of the drive
    SETTLE = "settle"      # level converged, waiting for the transients to decay
    MEASURE = "measure"    # the measurement window


@runtime_checkable
class EngineExciter(Protocol):
    """The exciter controller (``daq.ExciterController``): every call talks to the device and
    raises ``daq.DaqError`` when it does not answer or reports a fault."""

    enable_line: str               # the drive-enable line wired: "rts", "dtr" or "none"

    def identify(self) -> str: ...
    def reset(self) -> None: ...
    def clear(self) -> None: ...
    def errors(self) -> list: ...
    def abort(self) -> None: ...
    def set_watchdog(self, s: float) -> None: ...
    def set_limit(self, v_peak: float) -> None: ...
    def set_slew(self, v_per_s: float) -> None: ...
    def set_frequency(self, hz: float) -> None: ...
    def set_amplitude(self, v_peak: float) -> None: ...
    def output(self, on: bool) -> None: ...
    def output_on(self) -> bool: ...

    def check(self) -> ExciterStatus:
        """``STAT?``; raises ``daq.DeviceFault`` on a trip. The controller watchdog's heartbeat."""
        ...


@runtime_checkable
class EngineAcquisition(Protocol):
    """The accelerometer acquisition (``daq.Acquisition``)."""

    sample_rate_hz: float

    def start(self) -> None: ...
    def stop(self) -> None: ...

    def read_block(self, n_samples: int, timeout_s: float = 1.0) -> Block:
        """The next ``n_samples`` consecutive samples of both channels (blocking)."""
        ...

    def newest_sample(self) -> int:
        """Index of the newest sample received (the rig's 'now'; -1 before any): the blocks
        read lag it by whatever is buffered."""
        ...


class EngineLimits(Protocol):
    max_drive_v_peak: float        # the rig's drive ceiling, V peak


class EnginePlatform(Protocol):
    """The empty-platform calibration (``daq.config.PlatformCalibration``): SI, at the platform."""

    moving_mass_kg: float
    stiffness_N_per_m: float
    damping_N_s_per_m: float
    force_per_volt_N: float
    relative_uncertainty: float


class EngineRigConfig(Protocol):
    limits: EngineLimits
    platform: EnginePlatform | None   # None: the rig file has no [platform] calibration


@runtime_checkable
class EngineRig(Protocol):
    """A rig: one exciter controller, one acquisition, and its configuration's limits and
    empty-platform calibration."""

    exciter: EngineExciter
    acquisition: EngineAcquisition
    config: EngineRigConfig
