"""A small in-process fake rig for engine unit tests (not a simulator of the real rig: that is
sim_hardware/, used by the integration tests). Rig time advances only as blocks are read, so
tests are deterministic and fast. Physics: feet = drive / gain(f) (V per m/s² peak), head =
T(f) * feet, white noise; the drive ramps at the slew, updated every 10 samples of the stream
(whatever the sizes of the blocks read); ABOR ramps at 50 V/s.

The fakes conform to ``protocols.interfaces`` (``EngineRig``, ``EngineExciter``,
``EngineAcquisition``); the engine has no code written for them."""
from __future__ import annotations

import math

import numpy as np

from daq.acquisition import Block
from daq.config import RigLimits
from daq.errors import DeviceFault, DeviceTimeout
from daq.exciter import ExciterStatus


def default_gain(f: float) -> float:
    """V peak per m/s² peak: a rig whose efficiency varies with frequency."""
    return 0.35 * (1.0 + 0.3 * math.sin(f / 7.0))


def default_t(f: float) -> complex:
    """A one-mode transmissibility (about 5 Hz, ζ 0.3)."""
    fn, z = 5.0, 0.3
    r = f / fn
    return (1 + 2j * z * r) / (1 - r * r + 2j * z * r)


class FakeExciter:
    enable_line = "none"          # no drive-enable line wired (protocols.interfaces)

    def __init__(self, rig: "FakeRig"):
        self.rig = rig
        self.freq, self.target, self.actual, self.slew = 10.0, 0.0, 0.0, 2.0
        self.limit, self.on, self.wdog = 10.0, False, 2.0
        self.estop = self.tripped = False
        self.log: list[str] = []
        self.dead = False
        self.last_cmd_s = 0.0
        self.slew_abort = False         # ABOR: ramping down at 50 V/s
        self._off_pending = False       # OUTP OFF / ABOR: output off once the ramp reaches 0

    def _cmd(self, text: str) -> None:
        if self.dead:
            raise DeviceTimeout("exciter", "no reply within 0.5 s")
        self.log.append(text)
        self.last_cmd_s = self.rig.t

    def identify(self):
        self._cmd("*IDN?")
        return "fake,exciter,0,1"

    def reset(self):
        self._cmd("*RST")
        self.on, self.target, self.actual = False, 0.0, 0.0

    def clear(self):
        self._cmd("*CLS")
        self.tripped = False

    def errors(self):
        self._cmd("SYST:ERR?")
        return []

    def set_frequency(self, hz):
        self._cmd(f"FREQ {hz}")
        self.freq = hz

    def set_amplitude(self, v):
        self._cmd(f"VOLT {v}")
        assert 0 <= v <= self.limit + 1e-9, v
        self.target = v

    def set_slew(self, v):
        self._cmd(f"VOLT:SLEW {v}")
        self.slew = v

    def set_limit(self, v):
        self._cmd(f"VOLT:LIM {v}")
        self.limit = v

    def set_watchdog(self, s):
        self._cmd(f"SYST:WDOG {s}")
        self.wdog = s

    def output(self, on):
        self._cmd(f"OUTP {'ON' if on else 'OFF'}")
        if on and self.tripped:
            raise DeviceFault("exciter", None, "tripped")
        if on:
            self.on = True
        else:
            self.target = 0.0
            self._off_pending = True

    def output_on(self):
        self._cmd("OUTP?")
        return self.on

    def abort(self):
        self.log.append("ABOR")       # works even when dead? no:
        if self.dead:
            raise DeviceTimeout("exciter", "ABOR not acknowledged")
        self.target, self.slew_abort = 0.0, True
        self._off_pending = True

    def status(self):
        self._cmd("STAT?")
        return ExciterStatus(self.on, abs(self.actual - (self.target if self.on else 0)) > 1e-9,
                             self.estop, False, False, False, self.tripped)

    def check(self):
        st = self.status()
        if self.estop:
            raise DeviceFault("exciter", st, "E-stop pressed")
        return st

    # advanced by the acquisition
    def advance(self, dt: float) -> None:
        goal = self.target if self.on else 0.0
        rate = 50.0 if self.slew_abort else self.slew
        step = rate * dt
        self.actual = goal if abs(goal - self.actual) <= step else self.actual + math.copysign(step, goal - self.actual)
        if self._off_pending and self.actual == 0.0:
            self.on, self._off_pending, self.slew_abort = False, False, False
        if self.rig.t - self.last_cmd_s > self.wdog and self.on:
            self.on, self.tripped, self.actual = False, True, 0.0


class FakeAcquisition:
    def __init__(self, rig: "FakeRig", fs: float = 1000.0):
        self.rig, self.sample_rate_hz = rig, fs
        self.n = 0
        self.phase = 0.0
        self.started = False
        self.ahead_factor = 1.0
        self._cell = None                # (Hz, m/s² peak, T) of the present 10-sample update

    def start(self):
        self.started = True
        self.n = 0
        self._cell = None

    def stop(self):
        self.started = False

    def newest_sample(self):
        """Rig time advances only as blocks are read: the newest sample is the last one read,
        unless ``ahead_factor`` > 1 makes the rig's 'now' run ahead of the reads (a loop that
        lags the rig: it reads old blocks while the platform runs on)."""
        return int(self.n * self.ahead_factor) - 1

    def close(self):
        pass

    def read_block(self, n, timeout_s=1.0):
        rig, ex, fs = self.rig, self.rig.exciter, self.sample_rate_hz
        feet = np.empty(n)
        head = np.empty(n)
        sub = 10                                    # the drive is updated every 10 samples
        k0 = 0                                      # of the stream (whatever the reads' sizes)
        while k0 < n:
            at = (self.n + k0) % sub
            if at == 0 or self._cell is None:     # a new update: drive and frequency for it
                ex.advance(sub / fs)
                self._cell = (ex.freq, ex.actual / rig.gain(ex.freq) if ex.on else 0.0,
                              rig.t_of(ex.freq), self.phase - 2 * math.pi * ex.freq / fs * at)
            f, a, t, phase0 = self._cell
            m = min(sub - at, n - k0)
            ph = phase0 + 2 * math.pi * f / fs * np.arange(at + 1, at + m + 1)
            if at + m == sub:
                self.phase = float(ph[-1])
            feet[k0:k0 + m] = a * np.cos(ph)
            head[k0:k0 + m] = abs(t) * a * np.cos(ph + np.angle(t))
            rig.t += m / fs
            k0 += m
        feet += rig.rng.normal(0, rig.noise, n)
        head += rig.rng.normal(0, rig.noise, n)
        if rig.head_scale != 1.0:
            head *= rig.head_scale
        if rig.swap:
            feet, head = head, feet
        blk = Block(self.n, fs, feet, head)
        self.n += n
        for hook in list(rig.hooks):
            hook(rig)
        return blk


class FakeRigConfig:
    """The part of ``daq.RigConfig`` the engine reads: the rig's limits and its empty-platform
    calibration (none)."""

    def __init__(self, limits: RigLimits, platform=None):
        self.limits = limits
        self.platform = platform


class FakeRig:
    def __init__(self, gain=default_gain, t=default_t, noise=0.01, seed=0):
        self.gain, self.t_of, self.noise = gain, t, noise
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.swap = False
        self.head_scale = 1.0
        self.hooks: list = []
        self.exciter = FakeExciter(self)
        self.acquisition = FakeAcquisition(self)
        self.config = FakeRigConfig(RigLimits(max_drive_v_peak=10.0, max_displacement_m_peak=0.05))

    def close(self):
        pass


class ListSink:
    def __init__(self):
        self.records = []
        self.closed = 0

    def handle(self, r):
        self.records.append(r)

    def close(self):
        self.closed += 1

    def of(self, cls):
        return [r for r in self.records if isinstance(r, cls)]
