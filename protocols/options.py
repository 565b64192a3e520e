"""Tuning of the sweep engine (:class:`EngineOptions`), shared by its parts."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EngineOptions:
    """Tuning of the engine. Times are rig time (s) unless named ``_wall_s``."""

    block_s: float = 0.1               # acquisition block = safety/heartbeat period
    watchdog_s: float = 2.0            # controller watchdog (rig time); the heartbeat is per block
    level_settle_cycles: float = 3.0   # wait after a ramp before a level fit: cycles ...
    level_settle_s: float = 0.15       # ... and seconds
    level_fit_cycles: float = 4.0      # level fit window: whole cycles ...
    level_fit_s: float = 0.2           # ... and at least this long
    max_level_updates: int = 6         # more updates than this: the loop failed (fault)
    land_fraction: float = 0.4         # a step has landed when its level at the end of the
                                       # settle is within this fraction of the tolerance
    glide_uncertainty: float = 3.0     # a step glides straight to its level while the
                                       # prediction's uncertainty is within this x the tolerance
    approach_uncertainty: float = 0.6  # beyond it (and for a prediction that rests on almost
                                       # nothing, platform_gain.UNKNOWN) a step approaches its
                                       # level from below, prediction x (1 - u), and fits first;
                                       # within it, it glides to prediction x (1 + tol) / (1 + u)
    gross_fraction: float = 1.5        # early in the settle, a level beyond this fraction of the
                                       # tolerance is a miss at once; ...
    early_margin: float = 0.1          # ... and one beyond land_fraction + this (x the
                                       # tolerance) where the early fit's halves agree
    ring_drift: float = 0.003          # the early fit's halves differing by more: the level
                                       # is fitted with the ringing beside it
    ring_settle_cycles: float = 0.5    # where the loaded platform's ringing mode is known (the
    ring_fit_cycles: float = 2.0       # probe), the level fits of a settle wait and last this
                                       # (1 + 3: 1.18 / 1.23 motion/(settle+measure), 0.5 + 2:
                                       # 1.16-1.17 / 1.20-1.21, level error <= 0.82 %)
    probe_drive_v_peak: float = 0.25   # loop check: drives probe and 2 x probe, V peak
    probe_fit_s: float = 0.5
    probe_ring_first_cycles: float = 3.0   # the first step's probe: a level fit with the
    probe_ring_first_s: float = 1.0        # ringing of its frequency change after this long,
    probe_ring_step_s: float = 0.5         # then every cycle (at least this) more, until two
    probe_ring_agree: float = 0.004        # agree within this (estimate.fit_with_ring)
    fit_agree: float = 0.008           # a fit before an approach's update: two consecutive
    fit_max_windows: int = 3           # windows agreeing within this, at most this many
    fit_wait_wall_s: float = 0.3       # wait this long (wall) for a running gain fit, at most
    ramp_timeout_s: float = 2.0        # a ramp may take this much longer than slew predicts
    poll_after_s: float = 0.02         # past a ramp's predicted end, poll its end this often
    glide_dip: float = 0.1             # a frequency change with the drive on, and a large
                                       # raise, end this fraction below the new drive first
    switch_raise: float = 0.15         # a frequency change followed by a raise of more than
    switch_fraction: float = 0.7       # this is made at most at this x the old drive: the old
                                       # steady state rings on after the change (up to +15 %
                                       # at 2.5 -> 3 Hz on the simulated rig, the loaded
                                       # platform's mode, without it; at 0.25, a +24.7 % raise
                                       # at 4 -> 4.5 Hz, in-50th-male, passed it by 3.3-6 %)
    change_ring_s: float = 0.08        # before a frequency change the drive dips at least so
    change_dip_max: float = 0.5        # far that the ramp back takes this long, at most this
    jump_ratio: float = 1.5            # a frequency change by more than this (either way) is
                                       # made with the drive ramped to zero first
    final_slew_factor: float = 3.0     # the last glide_dip of a raise at 1/this of the slew
                                       # (at 1/2 the ring of its end alone was ~2 %: the
                                       # feet passed the target by 2.4-4.7 % at 2-6.5 Hz)
    finish_dip: float = 0.03           # a level update's raise ends its last finish_dip at
    finish_slew_factor: float = 3.0    # 1/this of the last part's slew (1/9 of the 8-cycle rate)
    ramp_cycles: float = 8.0           # a full-scale drive change takes at least this many cycles
    uncertainty_check_s: float = 0.5   # re-estimate the dwell's uncertainty this often
    stop_timeout_wall_s: float = 2.0   # emergency stop: give up verifying after this wall time
    rest_report_s: float = 10.0        # a countdown Event this often during a rest
    speed: float = 1.0                 # rig time per wall time (sim only), for wall-clock fallbacks
