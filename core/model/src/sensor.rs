//! Accelerometer, signal conditioner and ADC: the measurement chain of 5.3 and 6.3.1.
//!
//! acceleration → (PCB 352C22, mV/g) → conditioner gain (×100) → + noise, offset → ADC
//! (bits, ±V_ref, saturating) → counts. The same [`Calibration`] turns counts back into m/s²
//! in rig-daq, so a simulated board and a real one are read identically.

use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;

/// One channel's calibration: what the host needs to turn ADC counts into m/s².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "arbitrary", derive(arbitrary::Arbitrary))]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Accelerometer sensitivity, mV/g (PCB 352C22: 9.36 on the mass, 9.90 on the base).
    pub sensitivity_mv_per_g: f64,
    /// Conditioner gain (the thesis used ×100).
    #[serde(default = "default_gain")]
    pub gain: f64,
    /// ADC resolution, bits (bipolar, two's complement counts).
    #[serde(default = "default_bits")]
    pub adc_bits: u32,
    /// ADC reference: full scale is ±`adc_vref_v`, V.
    #[serde(default = "default_vref")]
    pub adc_vref_v: f64,
    /// Offset at the ADC input to remove, V (the controller also removes a measured offset).
    #[serde(default)]
    pub offset_v: f64,
    /// The accelerometer's own measurement range, g (PCB 352C22: ±500 g; a shock
    /// accelerometer chosen for a smaller range clips below the ADC). The channel clips at
    /// the smaller of this and the ADC's full scale; unset, at the ADC's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub full_scale_g: Option<f64>,
}

fn default_gain() -> f64 {
    100.0
}
fn default_bits() -> u32 {
    16
}
fn default_vref() -> f64 {
    10.0
}

impl Calibration {
    pub fn mass_default() -> Self {
        Self {
            sensitivity_mv_per_g: 9.36,
            gain: default_gain(),
            adc_bits: default_bits(),
            adc_vref_v: default_vref(),
            offset_v: 0.0,
            full_scale_g: None,
        }
    }

    pub fn base_default() -> Self {
        Self {
            sensitivity_mv_per_g: 9.90,
            ..Self::mass_default()
        }
    }

    /// Volts at the ADC per m/s².
    pub fn volts_per_mps2(&self) -> f64 {
        self.sensitivity_mv_per_g * 1e-3 * self.gain / G
    }

    /// Volts per ADC count.
    pub fn volts_per_count(&self) -> f64 {
        2.0 * self.adc_vref_v / (1u64 << self.adc_bits) as f64
    }

    /// Largest and smallest count of the ADC.
    pub fn count_range(&self) -> (i32, i32) {
        let half = 1i64 << (self.adc_bits - 1);
        ((-half) as i32, (half - 1) as i32)
    }

    /// Counts → m/s² (offset removed).
    pub fn counts_to_mps2(&self, counts: i32) -> f64 {
        (counts as f64 * self.volts_per_count() - self.offset_v) / self.volts_per_mps2()
    }

    /// Largest acceleration the chain can measure before the ADC saturates, m/s².
    pub fn adc_full_scale_mps2(&self) -> f64 {
        self.adc_vref_v / self.volts_per_mps2()
    }

    /// Largest acceleration the channel measures: the ADC's full scale, or the
    /// accelerometer's range when that is smaller, m/s².
    pub fn full_scale_mps2(&self) -> f64 {
        let adc = self.adc_full_scale_mps2();
        self.full_scale_g.map_or(adc, |g| adc.min(g * G))
    }

    /// The readings (m/s², offset removed) at which the channel clips, (low, high): the ADC's
    /// extreme counts, or the accelerometer's range when that comes first.
    pub fn rails_mps2(&self) -> (f64, f64) {
        let (lo, hi) = self.count_range();
        let (lo, hi) = (self.counts_to_mps2(lo), self.counts_to_mps2(hi));
        match self.full_scale_g {
            Some(g) => (lo.max(-g * G), hi.min(g * G)),
            None => (lo, hi),
        }
    }

    /// One ADC count, m/s².
    pub fn lsb_mps2(&self) -> f64 {
        self.volts_per_count() / self.volts_per_mps2()
    }

    pub fn validate(&self, channel: &'static str) -> Result<(), String> {
        let bad = |key: &str, v: f64, allowed: &str| {
            Err(format!("{channel}.{key} = {v} is out of range: {allowed}"))
        };
        if !(self.sensitivity_mv_per_g > 0.0 && self.sensitivity_mv_per_g.is_finite()) {
            return bad(
                "sensitivity_mv_per_g",
                self.sensitivity_mv_per_g,
                "must be > 0 mV/g",
            );
        }
        if !(self.gain > 0.0 && self.gain.is_finite()) {
            return bad("gain", self.gain, "must be > 0");
        }
        if !(8..=31).contains(&self.adc_bits) {
            return bad("adc_bits", self.adc_bits as f64, "must be 8 to 31");
        }
        if !(self.adc_vref_v > 0.0 && self.adc_vref_v <= 100.0) {
            return bad("adc_vref_v", self.adc_vref_v, "must be in (0, 100] V");
        }
        if self.offset_v.is_nan() || self.offset_v.abs() >= self.adc_vref_v {
            return bad("offset_v", self.offset_v, "must be inside ±adc_vref_v");
        }
        if let Some(g) = self.full_scale_g
            && !(0.1..=100_000.0).contains(&g)
        {
            return bad("full_scale_g", g, "must be in [0.1, 100000] g");
        }
        Ok(())
    }
}

/// A channel of the simulated measurement chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorParams {
    pub calibration: Calibration,
    /// Broadband noise referred to the input, m/s² rms (PCB 352C22 + conditioner: ~0.003 g).
    pub noise_mps2_rms: f64,
    /// Offset actually present at the ADC input, V (what calibration.offset_v should remove).
    pub true_offset_v: f64,
}

impl SensorParams {
    pub fn mass_default() -> Self {
        Self {
            calibration: Calibration::mass_default(),
            noise_mps2_rms: 0.003 * G,
            true_offset_v: 0.0,
        }
    }

    pub fn base_default() -> Self {
        Self {
            calibration: Calibration::base_default(),
            ..Self::mass_default()
        }
    }

    pub fn noiseless(mut self) -> Self {
        self.noise_mps2_rms = 0.0;
        self
    }
}

/// One reading of a channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub counts: i32,
    /// The counts converted back with the channel's calibration, m/s².
    pub accel_mps2: f64,
    pub saturated: bool,
}

/// Small deterministic PRNG (SplitMix64) with Gaussian samples: simulations are
/// reproducible from a seed, with no dependency.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            spare: None,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller, caching the second value).
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// A simulated accelerometer channel.
#[derive(Debug, Clone)]
pub struct Accelerometer {
    pub params: SensorParams,
    rng: Rng,
    fault: SensorFault,
    /// Multiplies the noise (a loose cable: [`Accelerometer::set_noise_factor`]).
    noise_factor: f64,
}

/// A fault of the measurement chain, as plant-sim injects it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorFault {
    None,
    /// The output holds this acceleration (m/s²) and no longer follows the motion; only the
    /// conditioner's and ADC's own noise, a tenth of the sensor's, still moves it (a
    /// conditioner or sample-and-hold that stopped tracking).
    Frozen(f64),
    /// The output is this reading exactly (a DAQ repeating a value, a dead channel).
    Stuck(Reading),
}

/// The share of the sensor's noise left on a frozen channel: the conditioner's and ADC's
/// own, against the accelerometer's.
pub const FROZEN_NOISE_SHARE: f64 = 0.1;

impl Accelerometer {
    pub fn new(params: SensorParams, seed: u64) -> Self {
        Self {
            params,
            rng: Rng::new(seed),
            fault: SensorFault::None,
            noise_factor: 1.0,
        }
    }

    /// Freezes the output at `last` (or releases it): see [`SensorFault::Frozen`].
    pub fn set_frozen(&mut self, frozen: bool, last: Reading) {
        self.fault = if frozen {
            SensorFault::Frozen(last.accel_mps2)
        } else {
            SensorFault::None
        };
    }

    /// Sticks the output at exactly `last` (or releases it): see [`SensorFault::Stuck`].
    pub fn set_stuck(&mut self, stuck: bool, last: Reading) {
        self.fault = if stuck {
            SensorFault::Stuck(last)
        } else {
            SensorFault::None
        };
    }

    /// The noise is `factor` times the sensor's from now on (1: healthy).
    pub fn set_noise_factor(&mut self, factor: f64) {
        self.noise_factor = factor;
    }

    /// Measures a true acceleration (m/s²). The accelerometer clips at its range
    /// (`calibration.full_scale_g`), the ADC at its counts; either sets `saturated`.
    pub fn measure(&mut self, accel_mps2: f64) -> Reading {
        let cal = &self.params.calibration;
        let sd = self.params.noise_mps2_rms;
        let noisy = match self.fault {
            SensorFault::Stuck(r) => return r,
            SensorFault::Frozen(held) => held + FROZEN_NOISE_SHARE * sd * self.rng.gaussian(),
            SensorFault::None => accel_mps2 + self.noise_factor * sd * self.rng.gaussian(),
        };
        let range = cal.full_scale_g.map_or(f64::INFINITY, |g| g * G);
        let sensor_clipped = noisy.abs() > range;
        let noisy = noisy.clamp(-range, range);
        let volts = noisy * cal.volts_per_mps2() + self.params.true_offset_v;
        let (lo, hi) = cal.count_range();
        let raw = (volts / cal.volts_per_count()).round();
        let saturated = sensor_clipped || raw < lo as f64 || raw > hi as f64;
        let counts = raw.clamp(lo as f64, hi as f64) as i32;
        Reading {
            counts,
            accel_mps2: cal.counts_to_mps2(counts),
            saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_scales_and_quantises() {
        let cal = Calibration::mass_default();
        // 9.36 mV/g × 100 = 0.936 V/g; ±10 V ⇒ ±10.68 g full scale.
        assert!((cal.full_scale_mps2() / G - 10.0 / 0.936).abs() < 1e-9);
        let mut s = Accelerometer::new(SensorParams::mass_default().noiseless(), 1);
        let r = s.measure(5.0);
        assert!(!r.saturated);
        let lsb = cal.volts_per_count() / cal.volts_per_mps2();
        assert!((r.accel_mps2 - 5.0).abs() <= 0.5 * lsb + 1e-12);
        let r = s.measure(1000.0);
        assert!(r.saturated);
        assert_eq!(r.counts, cal.count_range().1);
    }

    #[test]
    fn noise_has_the_configured_rms() {
        let mut s = Accelerometer::new(SensorParams::mass_default(), 42);
        let n = 20000;
        let mut sum2 = 0.0;
        for _ in 0..n {
            let r = s.measure(0.0);
            sum2 += r.accel_mps2 * r.accel_mps2;
        }
        let rms = (sum2 / n as f64).sqrt();
        let want = s.params.noise_mps2_rms;
        // 20000 samples: the rms estimate is within ~1 % (1/√(2n) ≈ 0.5 %), quantisation
        // adds lsb²/12 ≈ (0.0032)²/12, negligible.
        assert!((rms / want - 1.0).abs() < 0.02, "{rms} vs {want}");
    }

    #[test]
    fn offset_is_removed_by_calibration() {
        let mut p = SensorParams::base_default().noiseless();
        p.true_offset_v = 0.05;
        p.calibration.offset_v = 0.05;
        let mut s = Accelerometer::new(p, 3);
        assert!(s.measure(0.0).accel_mps2.abs() < 0.01);
        assert!(p.calibration.validate("base").is_ok());
        p.calibration.adc_bits = 40;
        assert!(
            p.calibration
                .validate("base")
                .unwrap_err()
                .contains("base.adc_bits = 40")
        );
    }
}
