"""The rig as one object: the exciter controller and the accelerometer acquisition, opened from
a :class:`daq.config.RigConfig` with the configuration's limits applied to the controller.
"""
from __future__ import annotations

from dataclasses import dataclass

from daq.acquisition import Acquisition
from daq.config import RigConfig
from daq.errors import DaqError
from daq.exciter import ExciterController, open_exciter
from daq.timing import TimePolicy, WallTime


@dataclass
class Rig:
    exciter: ExciterController
    acquisition: Acquisition
    config: RigConfig
    identity: str = ""          # the exciter's *IDN? reply
    time: TimePolicy = WallTime()   # how the drivers wait (daq.timing)

    def close(self) -> None:
        """Drive off (ABOR), stop the nodes, release both transports. Tries every step; raises
        the first failure afterwards."""
        first: BaseException | None = None
        for step in (self.exciter.abort, self.acquisition.close, self.exciter.close, self.time.close):
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - every step is tried, the first is raised
                first = first or exc
        if first is not None:
            raise first

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_rig(config: RigConfig, *, apply_settings: bool = True, time: TimePolicy | None = None) -> Rig:
    """Open the exciter (identify it; with ``apply_settings``: output off, VOLT:LIM to
    ``limits.max_drive_v_peak``, slew and watchdog from the config) and the acquisition (not
    started), both waiting by the time policy ``time`` (default wall time: real hardware; the
    Rig closes it). On any failure, whatever was opened is closed again."""
    ex_cfg = config.exciter
    time = time or WallTime()
    try:
        line = {"enable_line": ex_cfg.enable_line} if ex_cfg.enable_line != "none" else {}
        exciter = open_exciter(ex_cfg.url, backend=ex_cfg.backend, timeout_s=ex_cfg.timeout_s, time=time,
                               **line)
    except BaseException:
        time.close()
        raise
    acq = None
    try:
        identity = exciter.identify()
        if apply_settings:
            exciter.output(False)
            exciter.set_limit(config.limits.max_drive_v_peak)
            exciter.set_slew(ex_cfg.slew_v_per_s)
            exciter.set_watchdog(ex_cfg.watchdog_s)
        acq = Acquisition(config.can, config.dbc_path, config.nodes, config.sample_rate_hz,
                          stream_timeout_s=config.stream_timeout_s, stuck_samples=config.stuck_samples,
                          time=time)
    except BaseException:
        for closer in ((acq.close,) if acq else ()) + (exciter.close, time.close):
            try:
                closer()
            except DaqError:
                pass
        raise
    return Rig(exciter, acq, config, identity, time)
