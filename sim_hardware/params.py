"""The simulated rig's physical parameters (SI), one frozen dataclass; docs/sim-rig.md lists them.

Chain: controller drive v (V peak at the amplifier input) → amplifier static nonlinearity
(distortion + saturation at ``amp_saturation_v``) → transconductance ``amp_gain_A_per_V`` →
coil force ``force_constant_N_per_A`` × current → lever (force × ``lever_ratio`` at the
platform, displacement ÷ ``lever_ratio``) → platform (its own mass plus the exciter's moving
parts referred through the lever: mass, stiffness and damping × ratio²) loaded by the subject's
apparent mass → accelerometer nodes (anti-alias filter, noise, bias, int16 quantisation).
"""
from __future__ import annotations

import dataclasses

G_M_S2 = 9.80665


@dataclasses.dataclass(frozen=True)
class RigParams:
    """All constants of the simulated rig. Units in the names; peak values say ``peak``."""

    # amplifier (current mode): i = gain * g(v), g = distortion then hard clip at saturation
    amp_gain_A_per_V: float = 2.0
    amp_saturation_v: float = 8.0            # input-referred; |v| above it is clipped (SATURATED)
    amp_h2: float = 0.012                    # g(v) = v + h2 v²/Vs - h3 v³/Vs² (≈0.6 % H2 at Vs)
    amp_h3: float = 0.012                    # (≈0.3 % H3 at Vs; both fall with amplitude)
    # electrodynamic exciter (at the coil)
    force_constant_N_per_A: float = 20.0
    exciter_moving_mass_kg: float = 1.5
    exciter_suspension_N_per_m: float = 2000.0
    exciter_damping_N_s_per_m: float = 15.0
    # lever and platform
    lever_ratio: float = 4.0                 # force × 4, displacement ÷ 4 at the platform
    lever_inertia_kg: float = 4.0            # referred to the platform
    platform_mass_kg: float = 25.0
    platform_damping_N_s_per_m: float = 60.0  # guides and bearings, at the platform
    # limits (announced)
    max_drive_v_peak: float = 8.0            # = amp_saturation_v: above it the drive clips
    max_displacement_m_peak: float = 0.025   # over-travel trips beyond this platform excursion
    # accelerometer nodes
    sensor_lsb_m_s2: float = 0.001           # from the DBC scale
    sensor_range_m_s2: float = 32.767        # int16 full scale at 0.001 m/s² per LSB
    antialias_order: int = 4                 # Butterworth, identical on both nodes
    antialias_cutoff_fraction: float = 0.25  # of the sample rate (250 Hz at 1 kHz)
    noise_reference_m_s2_peak: float = 0.3 * G_M_S2   # SNR is relative to a 0.3 g feet sine
    bias_max_m_s2: float = 0.02              # each node: uniform in ±this, from the seed
    sway_m_s2_rms: float = 0.02              # head postural sway, two tones below 1 Hz
    sway_freqs_hz: tuple[float, float] = (0.11, 0.37)
    status_idle_period_s: float = 1.0        # node STATUS while idle

    # -- derived, referred to the platform -------------------------------------------------
    @property
    def moving_mass_kg(self) -> float:
        """Platform + lever + exciter moving mass × ratio² (kg), without the subject."""
        r2 = self.lever_ratio ** 2
        return self.platform_mass_kg + self.lever_inertia_kg + self.exciter_moving_mass_kg * r2

    @property
    def stiffness_N_per_m(self) -> float:
        return self.exciter_suspension_N_per_m * self.lever_ratio ** 2

    @property
    def damping_N_s_per_m(self) -> float:
        return self.exciter_damping_N_s_per_m * self.lever_ratio ** 2 + self.platform_damping_N_s_per_m

    @property
    def force_per_amp_N(self) -> float:
        """Platform force per ampere of coil current (N/A)."""
        return self.force_constant_N_per_A * self.lever_ratio

    @property
    def force_per_volt_N(self) -> float:
        """Platform force per volt of (linear-range) drive (N/V)."""
        return self.force_per_amp_N * self.amp_gain_A_per_V

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(moving_mass_kg=self.moving_mass_kg, stiffness_N_per_m=self.stiffness_N_per_m,
                 damping_N_s_per_m=self.damping_N_s_per_m, force_per_volt_N=self.force_per_volt_N)
        return d
