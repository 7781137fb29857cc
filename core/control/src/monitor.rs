//! The instability monitor (App. D): while the residual law acts, the energy
//! `V = ½ m ż² + ½ k_eff z²` must fall from one half cycle to the next. A switching delay
//! past the stability limit, or the inverted law (E4), makes it grow; so does chatter, which
//! shows as too many switches per period.
//!
//! When the base moves, `V` also grows by the base's work, and that is no instability. From
//! the relative equation of motion `m z̈ + c ż + k z = −m ξ̈`, multiplied by `ż`:
//!
//! `dV/dt = −c ż² − m ξ̈ ż`, and at a switch `ΔV = ½ Δk z²`,
//!
//! so over a half cycle `V₁ − V₀ + ∫ m ξ̈ ż dt = Σ ½ Δk z_s² − ∫ c ż² dt`: the energy less the
//! base's work changes only by what the switches put in and the damping takes out. The
//! monitor compares that (`V₁ + ∫ m ξ̈ ż dt` against `V₀`), and counts a half cycle as growing
//! only when a switch acted in it or the one before: without a switch the right-hand side
//! cannot be positive, whatever the estimate's error in the base's work.

use rig_protocol::FaultCode;

use crate::config::MonitorConfig;

/// The energy `V = ½ m ż² + ½ k z²` of the mass `m` on the stiffness `k` acting, at relative
/// displacement `z` and velocity `ż`: the Lyapunov function of App. D, which the on-off law
/// makes fall every half cycle, J.
#[inline]
pub fn energy(m: f64, k: f64, z: f64, zd: f64) -> f64 {
    0.5 * m * zd * zd + 0.5 * k * z * z
}

/// A monitor verdict (or the conditioning's, for a run of invalid samples).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    pub code: FaultCode,
    /// Growth factor over the monitored half cycles, switches per period, displacement, or
    /// invalid samples in a row.
    pub value: f64,
    /// The threshold that was crossed.
    pub limit: f64,
}

impl Trip {
    /// What it means, for people.
    pub fn why(&self) -> &'static str {
        match self.code {
            FaultCode::EnergyGrowth => {
                "energy grew every half cycle (switching delay past the stability limit, or an inverted law)"
            }
            FaultCode::SwitchRate => "too many switches per period (chatter or delay)",
            FaultCode::InvalidSamples => {
                "too many invalid samples in a row (NaN, implausible, clipped too long)"
            }
            FaultCode::Amplitude => "displacement left the rattle space",
            FaultCode::Thermal => "coil winding above its maximum temperature (°C)",
            _ => "fault",
        }
    }
}

const SWITCH_RING: usize = 64;

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Monitor {
    pub growth_half_cycles: u32,
    pub growth_ratio: f64,
    pub max_switches_per_period: u32,
    pub max_displacement_m: f64,
    sign: i8,
    last_energy: Option<f64>,
    /// The product of the growth factors of the growing half cycles so far.
    growth: f64,
    growing: u32,
    #[serde(with = "crate::snapshot::array")]
    switches: [u64; SWITCH_RING],
    n_switches: usize,
    /// `∫ m ξ̈ ż dt` since the last half-cycle boundary, J.
    base_work_j: f64,
    /// Half-cycle boundaries since the last switch (saturating).
    halves_since_switch: u8,
    /// Energies at the last half-cycle boundaries (for reports).
    pub last_half_cycle_energy: f64,
}

impl Monitor {
    /// A decoded state's counts are ones a run reaches: each switch adds one to
    /// `n_switches` (the ring's index), each growing half cycle one to `growing`.
    pub fn check(&self) -> Result<(), &'static str> {
        if !crate::snapshot::counts(&[self.n_switches as u64])
            || !crate::snapshot::small_counts(&[self.growing])
        {
            return Err("a switch count");
        }
        Ok(())
    }

    pub fn new(
        growth_half_cycles: u32,
        growth_ratio: f64,
        max_switches_per_period: u32,
        max_displacement_m: f64,
    ) -> Self {
        Self {
            growth_half_cycles,
            growth_ratio,
            max_switches_per_period,
            max_displacement_m,
            sign: 0,
            last_energy: None,
            growth: 1.0,
            growing: 0,
            switches: [0; SWITCH_RING],
            n_switches: 0,
            base_work_j: 0.0,
            halves_since_switch: u8::MAX,
            last_half_cycle_energy: 0.0,
        }
    }

    pub fn for_config(c: &MonitorConfig) -> Self {
        Self::new(
            c.growth_half_cycles,
            c.growth_ratio,
            c.max_switches_per_period,
            c.max_displacement_m,
        )
    }

    /// New limits (run-time parameters); the history stays.
    pub fn configure(&mut self, c: &MonitorConfig) {
        self.growth_half_cycles = c.growth_half_cycles;
        self.growth_ratio = c.growth_ratio;
        self.max_switches_per_period = c.max_switches_per_period;
        self.max_displacement_m = c.max_displacement_m;
    }

    /// Forgets the history (a new residual stage starts).
    pub fn reset(&mut self) {
        self.sign = 0;
        self.last_energy = None;
        self.growing = 0;
        self.n_switches = 0;
        self.base_work_j = 0.0;
        self.halves_since_switch = u8::MAX;
    }

    /// The base's work on the relative motion over one sample, `m ξ̈ ż dt`, J (positive when
    /// it takes energy out: the sign of the term moved to the left-hand side above).
    #[inline]
    pub fn base_work(&mut self, m_xidd_zd_dt: f64) {
        self.base_work_j += m_xidd_zd_dt;
    }

    /// Always-on check: the mass leaving the rattle space.
    #[inline]
    pub fn check_displacement(&self, z: f64) -> Option<Trip> {
        (z.abs() > self.max_displacement_m).then_some(Trip {
            code: FaultCode::Amplitude,
            value: z.abs(),
            limit: self.max_displacement_m,
        })
    }

    /// One sample of the residual stage. `band` is the displacement below which a zero
    /// crossing is not counted (noise); `energy` is `V` now.
    #[inline]
    pub fn half_cycle(
        &mut self,
        z: f64,
        energy: f64,
        band: f64,
        significant: bool,
    ) -> Option<Trip> {
        let s = if z > band {
            1
        } else if z < -band {
            -1
        } else {
            return None;
        };
        if s == self.sign {
            return None;
        }
        let crossing = self.sign != 0;
        self.sign = s;
        if !crossing {
            self.base_work_j = 0.0;
            return None;
        }
        // A half cycle ended: compare its energy less the base's work with the previous one
        // (not when the motion is down at the noise, where the comparison says nothing of
        // the physics, nor without a switch, which alone can add energy).
        let own = energy + self.base_work_j;
        self.base_work_j = 0.0;
        let switched = self.halves_since_switch <= 1;
        self.halves_since_switch = self.halves_since_switch.saturating_add(1);
        self.last_half_cycle_energy = energy;
        if !significant || !switched {
            self.growing = 0;
        } else if let Some(prev) = self.last_energy {
            if own > prev * self.growth_ratio {
                if self.growing == 0 {
                    self.growth = 1.0;
                }
                self.growth *= own / prev.max(f64::MIN_POSITIVE);
                self.growing += 1;
            } else {
                self.growing = 0;
            }
        }
        self.last_energy = Some(energy);
        if self.growing >= self.growth_half_cycles {
            return Some(Trip {
                code: FaultCode::EnergyGrowth,
                value: self.growth,
                limit: self.growth_ratio.powi(self.growth_half_cycles as i32),
            });
        }
        None
    }

    /// Switches recorded within the last `period_ns` before `t_ns`.
    #[inline]
    pub fn recent_switches(&self, t_ns: u64, period_ns: u64) -> u32 {
        let n = self.n_switches.min(SWITCH_RING);
        (0..n)
            .filter(|&i| t_ns.saturating_sub(self.switches[i]) < period_ns)
            .count() as u32
    }

    /// A switch at `t_ns`; `period_ns` is the estimated vibration period.
    #[inline]
    pub fn switched(&mut self, t_ns: u64, period_ns: u64) -> Option<Trip> {
        self.switches[self.n_switches % SWITCH_RING] = t_ns;
        self.n_switches += 1;
        self.halves_since_switch = 0;
        let recent = self.recent_switches(t_ns, period_ns);
        (recent > self.max_switches_per_period).then_some(Trip {
            code: FaultCode::SwitchRate,
            value: recent as f64,
            limit: self.max_switches_per_period as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growing_energy_trips_after_n_half_cycles() {
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        let mut trips = 0;
        for i in 0..10 {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            let _ = m.switched(i * 10_000_000, 56_000_000);
            if m.half_cycle(z, e, 0.1, true).is_some() {
                trips += 1;
                // the first crossing only sets the sign; then 3 growing half cycles
                assert!(i >= 3, "tripped at {i}");
                break;
            }
            e *= 1.1;
        }
        assert_eq!(trips, 1);
    }

    #[test]
    fn decaying_energy_never_trips_and_noise_band_is_ignored() {
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        for i in 0..100 {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            assert!(m.half_cycle(z, e, 0.1, true).is_none());
            assert!(m.half_cycle(0.01 * z, 10.0, 0.1, true).is_none());
            e *= 0.7;
        }
    }

    #[test]
    fn growth_at_the_noise_floor_is_not_counted() {
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        for i in 0..20 {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            assert!(m.half_cycle(z, e, 0.1, false).is_none());
            e *= 1.5;
        }
    }

    #[test]
    fn energy_the_base_put_in_or_growth_without_a_switch_is_no_instability() {
        // The base does work on the mass: V grows 10 % a half cycle, and `∫ m ξ̈ ż dt`
        // (negative: the base puts energy in) says by how much; the switches take 5 % out.
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        for i in 0..40u64 {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            assert!(m.switched(i * 28_000_000, 56_000_000).is_none());
            let grown = 1.10 * e;
            m.base_work(-(grown - 0.95 * e));
            assert!(
                m.half_cycle(z, grown, 0.1, true).is_none(),
                "half cycle {i}"
            );
            e = grown;
        }
        // The same growth with the switches adding the 10 % trips after 3 growing half
        // cycles (the first crossing sets the sign, the second the first energy)...
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        let tripped = (0..10u64).position(|i| {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            let _ = m.switched(i * 28_000_000, 56_000_000);
            e *= 1.1;
            m.half_cycle(z, e, 0.1, true).is_some()
        });
        assert_eq!(tripped, Some(4));
        // ...but not without a switch: the rig held stiff cannot be unstable.
        let mut m = Monitor::new(3, 1.02, 8, 1.0);
        let mut e = 1.0;
        for i in 0..20 {
            let z = if i % 2 == 0 { 1.0 } else { -1.0 };
            e *= 1.1;
            assert!(m.half_cycle(z, e, 0.1, true).is_none());
        }
    }

    #[test]
    fn the_energy_is_kinetic_plus_potential() {
        assert_eq!(
            energy(2.0, 8.0, 0.5, 3.0),
            0.5 * 2.0 * 9.0 + 0.5 * 8.0 * 0.25
        );
        // A free undamped vibration keeps it: at the peak all potential, at zero all kinetic.
        let (m, k, a): (f64, f64, f64) = (0.0753, 936.6, 1e-3);
        let w = (k / m).sqrt();
        assert!((energy(m, k, a, 0.0) - energy(m, k, 0.0, a * w)).abs() < 1e-15);
    }

    #[test]
    fn switch_rate_and_displacement() {
        let mut m = Monitor::new(3, 1.02, 8, 1e-3);
        let period = 56_000_000;
        // The law's 4 switches per period never trip.
        for i in 0..40u64 {
            assert!(m.switched(i * period / 4, period).is_none());
        }
        // Chatter does.
        let t0 = 40 * period;
        let tripped = (0..20u64).any(|i| m.switched(t0 + i * 1_000_000, period).is_some());
        assert!(tripped);
        assert!(m.check_displacement(2e-3).is_some());
        assert!(m.check_displacement(5e-4).is_none());
    }
}
