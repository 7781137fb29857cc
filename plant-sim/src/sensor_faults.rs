//! The sensor faults of a lab against the real controller in sample time (docs/sensors.md):
//! clipped shocks ridden through, a clip past its bound, frozen, dead and noisy channels, and
//! no sensor alarm anywhere in the envelope of healthy runs.

#[cfg(test)]
mod tests {
    use rig_control::config::{Config, EstimatorKind, RigConfig};
    use rig_control::health;
    use rig_model::Preset;
    use rig_model::sensor::G;
    use rig_protocol::{FaultCode, Mode};

    use crate::closed_loop::{LoopResult, run_scenario};
    use crate::scenario::{Fault, Scenario};
    use crate::sweep::par_map;

    /// The controller's configuration for `preset` with the accelerometers' ranges (base,
    /// mass) the plant has.
    fn cfg(preset: Preset, est: EstimatorKind, ranges_g: (Option<f64>, Option<f64>)) -> Config {
        let mut c = Config {
            rig: RigConfig::from_preset(preset),
            ..Default::default()
        };
        c.estimator.kind = est;
        c.calibration_base.full_scale_g = ranges_g.0;
        c.calibration_mass.full_scale_g = ranges_g.1;
        c
    }

    fn faults(list: &[&str]) -> Vec<Fault> {
        list.iter().map(|f| f.parse().unwrap()).collect()
    }

    /// A shock case: preset, τ/T, whether both channels clip (else the base alone),
    /// estimator, noise (g rms), seed.
    type ShockCase = (Preset, f64, bool, EstimatorKind, f64, u64);

    /// A versed-sine shock, its run and the longest clip of the base channel in it (the true
    /// acceleration past the range), s.
    fn shock(c: ShockCase, full_scale_g: Option<f64>, mode: Mode) -> (LoopResult, f64) {
        let (preset, tau_hat, both, est, noise, seed) = c;
        let ranges = (full_scale_g, full_scale_g.filter(|_| both));
        let sc = Scenario {
            preset: preset.name().into(),
            tau_hat: Some(tau_hat),
            noise_g_rms: noise,
            base_full_scale_g: ranges.0,
            mass_full_scale_g: ranges.1,
            seed,
            ..Default::default()
        };
        let range = full_scale_g.map_or(f64::INFINITY, |g| g * G);
        let (mut run, mut longest) = (0u32, 0u32);
        let r = run_scenario(&sc, cfg(preset, est, ranges), mode, &mut |p| {
            run = if p.truth.base.accel_mps2.abs() >= range {
                run + 1
            } else {
                0
            };
            longest = longest.max(run);
        })
        .unwrap();
        (r, longest as f64 / sc.rate_hz)
    }

    fn abs_accel(r: &LoopResult) -> f64 {
        r.summary["maximax"]["abs_accel_mps2"].as_f64().unwrap()
    }

    /// Seeds each clipped case is run with, paired with the unclipped runs.
    const SEEDS: u64 = 4;

    /// The pulse of the clipped shocks, τ/T: 31-39 ms on the four rigs, so that a 10 ms clip
    /// of the versed sine's peak `A` is a range of `A cos(π·10/τ) ≥ A/2`: the clip hides at
    /// most as much again as the full scale, the assumption of the ride-through bound
    /// ([`health::clip_bound_s`]). A shorter pulse clipped that long hides more than the
    /// bound allows for: [`a_clip_hiding_more_than_the_range_is_no_ride_through`].
    const TAU_HAT: f64 = 0.7;

    /// Shocks clipped for 1, 5 and 10 ms (the longest clip of the base channel, from an
    /// accelerometer range `A cos(π D/τ)` under the versed sine's peak `A`, τ/T 0.7), on the
    /// base channel of four presets, on both channels of the nylon ones for 1 and 5 ms (the
    /// mass's response clips too, within its bound; with a mass accelerometer smaller still
    /// its ring-down clips for longer than a quarter period every cycle: the fault),
    /// both estimators, noise at the default and at the top of the envelope: ridden through,
    /// never a fault, the shock-stage reduction (shock mode, 3.3.2: maximax acceleration
    /// against the stiff passive rig) within 5 points of the unclipped run's, and the
    /// residual ζ (combined mode) within 0.01 of it. ζ is compared as the mean of four seeds, each run clipped and unclipped with
    /// the same noise: the ζ of one decay scatters with the noise's realisation (over eight
    /// seeds, sd 0.003-0.006 at 0.003 g and up to 0.010 at 0.03 g, in discrete steps where
    /// the law stops a half cycle earlier or later), which the pairing and the mean take out.
    #[test]
    fn clipped_shocks_are_ridden_through() {
        let mut cases = Vec::new();
        for (preset, both) in [
            (Preset::Nylon12V, false),
            (Preset::Nylon18V, false),
            (Preset::Titanium12V, false),
            (Preset::Titanium18V, false),
            (Preset::Nylon12V, true),
            (Preset::Nylon18V, true),
        ] {
            let tau_hat = TAU_HAT;
            for est in [EstimatorKind::Observer, EstimatorKind::Integrator] {
                for noise in [0.003, 0.03] {
                    for seed in 1..=SEEDS {
                        cases.push((preset, tau_hat, both, est, noise, seed));
                    }
                }
            }
        }
        let refs = par_map(&cases, |&c| {
            let (clean, _) = shock(c, None, Mode::Combined);
            let (passive, _) = shock(c, None, Mode::PassiveOn);
            let (stage, _) = shock(c, None, Mode::Shock);
            (clean, passive, stage)
        });
        let mut runs = Vec::new();
        for (k, c) in cases.iter().enumerate() {
            let a = refs[k].0.summary["maximax"]["peak_base_accel_mps2"]
                .as_f64()
                .unwrap();
            let tau = refs[k].0.summary["pulse_tau_s"].as_f64().unwrap();
            // Both channels that small: the mass's ring-down after the shock clips too; past
            // 5 ms of the base's clip its peaks clip for longer than a quarter period (the
            // fault, rightly: that accelerometer does not suit the rig).
            let clips: &[f64] = if c.2 {
                &[1e-3, 5e-3]
            } else {
                &[1e-3, 5e-3, 10e-3]
            };
            for &d in clips {
                runs.push((k, *c, d, a * (std::f64::consts::PI * d / tau).cos() / G));
            }
        }
        let got = par_map(&runs, |&(_, c, _, fs_g)| {
            let (combined, longest) = shock(c, Some(fs_g), Mode::Combined);
            let (stage, _) = shock(c, Some(fs_g), Mode::Shock);
            (combined, stage, longest)
        });
        // (Δζ, Δreduction) of each seed, per case (without its seed).
        let mut dz: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
        for (&(k, c, d, fs_g), (r, stage, longest)) in runs.iter().zip(&got) {
            let (clean, passive, clean_stage) = &refs[k];
            let red = |r: &LoopResult| 1.0 - abs_accel(r) / abs_accel(passive);
            let case = format!(
                "{} τ/T {} {} {:?} {} g, clip {:.0} ms",
                c.0.name(),
                c.1,
                if c.2 { "both channels" } else { "base" },
                c.3,
                c.4,
                d * 1e3
            );
            let label = format!("{case} seed {} at {fs_g:.2} g", c.5);
            let (z, z0) = (r.zeta.unwrap(), clean.zeta.unwrap());
            assert!((longest - d).abs() <= 0.3e-3, "{label}: clipped {longest}");
            assert_eq!(r.fault, None, "{label}");
            assert_eq!(stage.fault, None, "{label}: shock mode");
            assert!(
                r.sensor_alarms
                    .iter()
                    .any(|a| a.1.starts_with("base channel clipped for")),
                "{label}: {:?}",
                r.sensor_alarms
            );
            // The bound the ride-through had: above the clip.
            let rig = c.0.params();
            let bound = health::clip_bound_s(rig.period_on(), 5e-3, fs_g * G);
            assert!(bound > d, "{label}: bound {bound}");
            let dr = red(stage) - red(clean_stage);
            match dz.iter_mut().find(|(name, _)| *name == case) {
                Some((_, v)) => v.push((z - z0, dr)),
                None => dz.push((case, vec![(z - z0, dr)])),
            }
        }
        for (case, v) in &dz {
            let n = v.len() as f64;
            let mean = v.iter().map(|d| d.0).sum::<f64>() / n;
            let worst = v.iter().fold(0.0f64, |a, x| a.max(x.0.abs()));
            let mean_r = v.iter().map(|d| d.1).sum::<f64>() / n;
            let worst_r = v.iter().fold(0.0f64, |a, x| a.max(x.1.abs()));
            eprintln!(
                "{case}: mean Δζ {mean:+.4}, worst seed {worst:.4}; mean Δreduction {mean_r:+.3}, worst seed {worst_r:.3}"
            );
            assert!(mean_r.abs() <= 0.05, "{case}: mean Δreduction {mean_r}");
            if case.contains(" 0.003 g") {
                assert!(mean.abs() <= 0.01, "{case}: mean Δζ {mean}");
            } else {
                // At 0.03 g the run's ζ mixes the law's decay with the settled tail above
                // the stop amplitude the noise raised, and moves with where the law stops:
                // one seed's Δζ scatters by up to 0.02 (sd ≈ 0.01), the mean of four by a
                // standard error of 0.005. The clip must cost no damping beyond the 0.01
                // and two standard errors: −0.02; it may leave more.
                assert!(mean >= -0.02, "{case}: mean Δζ {mean}");
            }
        }
    }

    /// A run in `mode` of `pulse` on `preset` with `faults` (2 s, default noise).
    fn faulted(preset: Preset, pulse: &str, noise: f64, mode: Mode, f: &[&str]) -> LoopResult {
        let sc = Scenario {
            preset: preset.name().into(),
            pulse: pulse.into(),
            tau_hat: (pulse == "versed-sine").then_some(0.44),
            noise_g_rms: noise,
            faults: faults(f),
            ..Default::default()
        };
        healthy_ranges(&sc, preset, mode)
    }

    /// `sc` against the default controller for `preset` (the observer, the ADCs' ranges).
    fn healthy_ranges(sc: &Scenario, preset: Preset, mode: Mode) -> LoopResult {
        let c = cfg(preset, EstimatorKind::Observer, (None, None));
        run_scenario(sc, c, mode, &mut |_| {}).unwrap()
    }

    /// An overload of the base channel past its ride-through bound (its default 10.1 g range:
    /// √(2·5 mm / 99.1 m/s²) = 10.0 ms) latches the invalid-samples fault at the bound, as
    /// before the ride-through; one within it is ridden through.
    #[test]
    fn a_clip_past_its_bound_latches_the_fault() {
        let preset = Preset::Nylon12V;
        let fs = rig_model::sensor::Calibration::base_default().full_scale_mps2();
        let bound = health::clip_bound_s(preset.params().period_on(), 5e-3, fs);
        assert!((bound - 10.05e-3).abs() < 0.05e-3, "{bound}");
        let r = faulted(
            preset,
            "versed-sine",
            0.003,
            Mode::Combined,
            &["saturate:base@0.205+0.03"],
        );
        let (t, code, text) = r.fault.clone().expect("a fault");
        eprintln!("30 ms at the rail: {t:.4} s {code}: {text} (bound {bound})");
        assert_eq!(code, FaultCode::InvalidSamples);
        assert!(
            (t - 0.205 - bound).abs() <= 2e-4,
            "latched at {t}, bound {bound}"
        );
        assert!(r.sensor_alarms.iter().any(|a| a.1.contains("past the")));
        for d in ["0.001", "0.005"] {
            let r = faulted(
                preset,
                "versed-sine",
                0.003,
                Mode::Combined,
                &[&format!("saturate@0.205+{d}")],
            );
            eprintln!(
                "both channels at the rail for {d} s: ζ {:?}, fault {:?}",
                r.zeta, r.fault
            );
            assert_eq!(r.fault, None, "{d}");
        }
    }

    /// The first alarm on `channel` saying `what`, s.
    fn alarm_at(r: &LoopResult, channel: &str, what: &[&str]) -> Option<f64> {
        r.sensor_alarms
            .iter()
            .find(|a| {
                a.1.starts_with(&format!("{channel} channel"))
                    && what.iter().any(|w| a.1.contains(w))
            })
            .map(|a| a.0)
    }

    /// A mass channel frozen for 0.3 s in the decay of a tap (from 50 ms after it), four presets, the envelope's
    /// noise: an alarm within two blocks of the frozen test (an eighth of the coils-on
    /// period each), the coils off (the safe state) until the channel is back, then the law
    /// acts again.
    #[test]
    fn a_frozen_mass_channel_makes_the_coils_safe_until_it_is_back() {
        let mut cases = Vec::new();
        for preset in Preset::ALL {
            for noise in [0.002, 0.003, 0.01, 0.03] {
                cases.push((preset, noise));
            }
        }
        let got = par_map(&cases, |&(preset, noise)| {
            // A tap four times the default (0.2 m/s), so that the vibration is still past
            // the start amplitude when the channel comes back on the stiffest rig.
            let sc = Scenario {
                preset: preset.name().into(),
                pulse: "impulse".into(),
                amplitude: Some(0.2),
                noise_g_rms: noise,
                faults: faults(&["freeze:mass@0.25+0.3"]),
                ..Default::default()
            };
            let mut coil = Vec::new();
            let r = run_scenario(
                &sc,
                cfg(preset, EstimatorKind::Observer, (None, None)),
                Mode::Residual,
                &mut |p| coil.push((p.t_s, p.truth.coil_on())),
            )
            .unwrap();
            (r, coil)
        });
        for (&(preset, noise), (r, coil)) in cases.iter().zip(&got) {
            let label = format!("{} {noise} g", preset.name());
            let block = health::block_samples(preset.params().period_on(), 1e-4) as f64 * 1e-4;
            let seen = alarm_at(r, "mass", &["frozen", "dead"])
                .unwrap_or_else(|| panic!("{label}: {:?}", r.sensor_alarms));
            let back = alarm_at(r, "mass", &["back"])
                .unwrap_or_else(|| panic!("{label}: {:?}", r.sensor_alarms));
            let switched_after = coil
                .windows(2)
                .filter(|w| w[0].0 > back && w[0].1 != w[1].1)
                .count();
            eprintln!(
                "{label}: seen after {:.1} ms (block {:.1} ms), back after {:.1} ms, {switched_after} switches after, ζ {:?}",
                (seen - 0.25) * 1e3,
                block * 1e3,
                (back - 0.55) * 1e3,
                r.zeta
            );
            assert!(seen >= 0.25 && seen - 0.25 <= 2.0 * block + 2e-4, "{label}");
            assert!(back >= 0.55 && back - 0.55 <= 2.0 * block + 2e-4, "{label}");
            assert!(
                coil.iter()
                    .filter(|(t, _)| *t > seen + 1e-3 && *t < back)
                    .all(|(_, on)| !on),
                "{label}: the coils were not held off while blind"
            );
            assert_eq!(r.fault, None, "{label}");
            assert!(switched_after >= 2, "{label}: the law did not act again");
        }
    }

    /// A dead base channel (an exact constant) is an alarm within two blocks and holds the
    /// coils safe; a noisy one (8× its noise, a loose cable) is an alarm, and control goes on.
    #[test]
    fn dead_and_noisy_channels_raise_alarms() {
        for preset in [Preset::Nylon12V, Preset::Titanium18V] {
            let block = health::block_samples(preset.params().period_on(), 1e-4) as f64 * 1e-4;
            for noise in [0.002, 0.03] {
                let label = format!("{} {noise} g", preset.name());
                let r = faulted(
                    preset,
                    "none",
                    noise,
                    Mode::Combined,
                    &["stuck:base@0.4+0.5"],
                );
                let dead = alarm_at(&r, "base", &["dead"])
                    .unwrap_or_else(|| panic!("{label}: {:?}", r.sensor_alarms));
                assert!(dead - 0.4 <= 2.0 * block + 2e-4, "{label}: {dead}");
                assert!(alarm_at(&r, "base", &["back"]).is_some_and(|t| t >= 0.9));
                for (ch, f) in [
                    ("base", "noise:base@0.4+1*8"),
                    ("mass", "noise:mass@0.4+1*8"),
                ] {
                    let r = faulted(preset, "impulse", noise, Mode::Combined, &[f]);
                    let noisy = alarm_at(&r, ch, &["noisy"])
                        .unwrap_or_else(|| panic!("{label} {ch}: {:?}", r.sensor_alarms));
                    let long = health::NOISY_BLOCKS as f64 * block;
                    eprintln!(
                        "{label}: dead seen after {:.1} ms, {ch} noisy after {:.0} ms",
                        (dead - 0.4) * 1e3,
                        (noisy - 0.4) * 1e3
                    );
                    assert!(noisy - 0.4 <= 2.0 * long + 2e-4, "{label} {ch}: {noisy}");
                    assert!(
                        alarm_at(&r, ch, &["calm again"]).is_some_and(|t| t >= 1.4),
                        "{label} {ch}: {:?}",
                        r.sensor_alarms
                    );
                    assert_eq!(r.fault, None, "{label} {ch}");
                }
            }
        }
    }

    /// Healthy channels across the envelope, every preset, noise 0.002 to 0.03 g: shocks,
    /// a tap, a sine dwell at f_on, a 5-40 Hz sweep and random base vibration, both modes
    /// that use the samples: not one sensor alarm.
    #[test]
    fn no_sensor_alarm_in_the_envelope_of_healthy_runs() {
        let mut cases = Vec::new();
        for preset in Preset::ALL {
            for noise in [0.002, 0.01, 0.03] {
                for pulse in [
                    "versed-sine",
                    "half-sine",
                    "impulse",
                    "sine",
                    "sweep",
                    "random",
                ] {
                    for mode in [Mode::Combined, Mode::Residual] {
                        cases.push((preset, noise, pulse, mode));
                    }
                }
            }
        }
        let got = par_map(&cases, |&(preset, noise, pulse, mode)| {
            let sc = Scenario {
                preset: preset.name().into(),
                pulse: pulse.into(),
                tau_hat: matches!(pulse, "versed-sine" | "half-sine").then_some(0.44),
                freq_hz: (pulse == "sine").then_some(preset.params().f_on_hz()),
                from_hz: (pulse == "sweep").then_some(5.0),
                to_hz: (pulse == "sweep").then_some(40.0),
                amplitude: matches!(pulse, "sine" | "sweep" | "random").then_some(0.6),
                noise_g_rms: noise,
                duration_s: if pulse == "sweep" { 6.0 } else { 3.0 },
                ..Default::default()
            };
            healthy_ranges(&sc, preset, mode)
        });
        let mut bad = Vec::new();
        for (c, r) in cases.iter().zip(&got) {
            if !r.sensor_alarms.is_empty() {
                bad.push(format!("{c:?}: {:?}", r.sensor_alarms));
            }
        }
        assert!(bad.is_empty(), "{}", bad.join("\n"));
    }
}
