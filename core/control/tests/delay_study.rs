//! The actuation delay measured from the coil read-back under latency spikes: the rule rigd
//! adopts it by (`rig_control::delay`, the confirmed floor of the last five switches) against
//! the median of seven it replaced, on seeded sequences of measurements. The figures are in
//! docs/measurements.md, *The delay read-back under load*; the table is printed
//! (`cargo test --release -p rig-control --test delay_study -- --nocapture`).
//!
//! A measurement is the rig's delay `D` (0.2-5 ms, whole samples: the plant applies it in
//! sample time) plus the read-back's quantisation (uniform in one sample) plus, with
//! probability `p` per switch, a latency spike of 0.4-3 ms: spikes only add (a late process
//! or a late command never makes the coils switch early). A start under load begins with a
//! burst of three or four spiked switches that agree loosely (one level, 0.3 ms apart at
//! most), as a rigd started beside CPU hogs measured them (0.8-3 ms for 0.4 ms). The
//! configured delay is 0 (rigd's default) until one is adopted.

use rig_control::config::DelayConfig;
use rig_control::delay::Delay;
use rig_model::Preset;
use rig_model::sensor::Rng;
use rig_protocol::sample_flags;

const MS: f64 = 1e-3;
/// The error the delay in use may have: a sixth of the nylon rig's App. D limit (7.4 ms), a
/// change of the switching instant that costs no measurable damping.
const ERR: f64 = 0.3 * MS;
const SWITCHES: usize = 30;
const SEEDS: u64 = 250;
const DTS: [f64; 2] = [1e-4, 2e-4];
const PS: [f64; 4] = [0.0, 0.1, 0.3, 0.5];

/// The rule as it was: the median of the last seven (at least three), adopted when its
/// neighbours agree within two samples and 10 %; a private copy, for the comparison.
fn old_recent(delays: &[f64; 16], n: usize, dt: f64) -> Option<f64> {
    let k = n.min(7);
    if k < 3 {
        return None;
    }
    let mut sorted: Vec<f64> = (0..k).map(|i| delays[(n - 1 - i) % 16]).collect();
    sorted.sort_unstable_by(f64::total_cmp);
    let median = sorted[k / 2];
    let tol = 2.0 * dt + 0.1 * median;
    (sorted[k / 2 + 1] - sorted[k / 2 - 1] <= tol).then_some(median)
}

/// A rule fed one measurement at a time; the delay in use after each.
trait Rule {
    /// Returns whether a new delay was adopted.
    fn measure(&mut self, m: f64) -> bool;
    fn in_use(&self) -> f64;
}

struct Old {
    ring: [f64; 16],
    n: usize,
    adopted: Option<f64>,
    dt: f64,
}

impl Rule for Old {
    fn measure(&mut self, m: f64) -> bool {
        self.ring[self.n % 16] = m;
        self.n += 1;
        let Some(med) = old_recent(&self.ring, self.n, self.dt) else {
            return false;
        };
        if self
            .adopted
            .is_some_and(|a| (med - a).abs() < 1.5 * self.dt)
        {
            return false;
        }
        self.adopted = Some(med);
        true
    }
    fn in_use(&self) -> f64 {
        self.adopted.unwrap_or(0.0)
    }
}

/// rigd's own `Delay`, through its read-back path: switches 10 ms apart, each shown by the
/// read-back `m` after its command.
struct New {
    d: Delay,
    i: u64,
    dt: f64,
}

impl Rule for New {
    fn measure(&mut self, m: f64) -> bool {
        let t0 = self.i * 10_000_000;
        let on = self.i % 2 == 1;
        self.i += 1;
        self.d.switched(t0, on);
        let (old, new) = if on {
            (0, sample_flags::COIL_ON)
        } else {
            (sample_flags::COIL_ON, 0)
        };
        assert_eq!(self.d.observe(t0 + 50_000, old, self.dt), None);
        self.d
            .observe(t0 + (m * 1e9).round() as u64, new, self.dt)
            .is_some()
    }
    fn in_use(&self) -> f64 {
        self.d.in_use_s()
    }
}

fn old_rule(dt: f64) -> Old {
    Old {
        ring: [0.0; 16],
        n: 0,
        adopted: None,
        dt,
    }
}

fn new_rule(dt: f64) -> New {
    let cfg = DelayConfig::default();
    let mut d = Delay::new(&cfg, true);
    d.configure(&cfg, &Preset::Nylon12V.params(), dt);
    New { d, i: 0, dt }
}

/// One sequence: the true delay at each switch and the measurements, with which were spiked.
struct Sequence {
    truth: Vec<f64>,
    measured: Vec<f64>,
    spiked: Vec<bool>,
}

/// A delay of 0.2-5 ms in whole samples.
fn whole_samples(rng: &mut Rng, lo: f64, hi: f64, dt: f64) -> f64 {
    ((lo + (hi - lo) * rng.uniform()) / dt).round() * dt
}

/// `truth` per switch, spikes with probability `p`, the first `burst` spiked at one level.
fn sequence(rng: &mut Rng, truth: Vec<f64>, p: f64, burst: usize, dt: f64) -> Sequence {
    let level = 0.4 * MS + 2.6 * MS * rng.uniform();
    let mut s = Sequence {
        measured: Vec::new(),
        spiked: Vec::new(),
        truth,
    };
    for (i, &d) in s.truth.iter().enumerate() {
        let q = dt * rng.uniform();
        let spike = if i < burst {
            Some(level + 0.3 * MS * rng.uniform())
        } else if rng.uniform() < p {
            Some(0.4 * MS + 2.6 * MS * rng.uniform())
        } else {
            None
        };
        s.measured.push(d + q + spike.unwrap_or(0.0));
        s.spiked.push(spike.is_some());
    }
    s
}

/// The delay in use after each switch, and whether it was adopted there.
fn run(rule: &mut dyn Rule, s: &Sequence) -> (Vec<f64>, Vec<bool>) {
    s.measured
        .iter()
        .map(|&m| {
            let adopted = rule.measure(m);
            (rule.in_use(), adopted)
        })
        .unzip()
}

/// Figures of one rule over the sequences of one (p, burst).
#[derive(Default)]
struct Start {
    sequences: usize,
    /// Off by more than `ERR` at the fifth switch.
    wrong_at_5: usize,
    /// Off by more than `ERR` at some switch from the fifth on.
    wrong_after_5: usize,
    /// Switches from the fifth on off by more than `ERR`, of `switches`.
    wrong_switches: usize,
    switches: usize,
    /// A value off by more than `ERR` was adopted at some switch from the fifth on (not just
    /// the configured one still in use, or a start-up burst adopted at the third, which no
    /// rule tells from a real delay).
    wrong_adopted: usize,
    /// The largest error from the fifth switch on, s.
    worst: f64,
}

impl Start {
    fn add(&mut self, s: &Sequence, in_use: &[f64], adopted: &[bool]) {
        self.sequences += 1;
        let err: Vec<f64> = in_use
            .iter()
            .zip(&s.truth)
            .map(|(u, d)| (u - d).abs())
            .collect();
        self.wrong_at_5 += usize::from(err[4] > ERR);
        let after = &err[4..];
        self.wrong_after_5 += usize::from(after.iter().any(|&e| e > ERR));
        self.wrong_switches += after.iter().filter(|&&e| e > ERR).count();
        self.switches += after.len();
        self.wrong_adopted += usize::from(
            adopted[4..]
                .iter()
                .zip(&err[4..])
                .any(|(&a, &e)| a && e > ERR),
        );
        self.worst = after.iter().fold(self.worst, |w, &e| w.max(e));
    }

    fn pct(a: usize, of: usize) -> f64 {
        100.0 * a as f64 / of.max(1) as f64
    }

    fn row(&self) -> String {
        format!(
            "{:5.1} % {:5.1} % {:5.1} % {:5.1} % {:5.2} ms",
            Self::pct(self.wrong_at_5, self.sequences),
            Self::pct(self.wrong_after_5, self.sequences),
            Self::pct(self.wrong_switches, self.switches),
            Self::pct(self.wrong_adopted, self.sequences),
            self.worst / MS
        )
    }
}

#[test]
fn the_floor_rejects_start_up_spikes_the_median_adopted() {
    let mut rng = Rng::new(0x5eed_de1a);
    eprintln!(
        "start (configured 0), {SEEDS} sequences × dt {DTS:?} per row, {SWITCHES} switches; \
         error > {:.1} ms: at the 5th switch / at some switch from the 5th / of the switches \
         from the 5th / a wrong value adopted from the 5th; worst error from the 5th switch",
        ERR / MS
    );
    eprintln!(
        "  p   burst | old rule (median of 7)                     | new rule (confirmed floor of 5)"
    );
    let mut totals = [Start::default(), Start::default()];
    for burst in [0, 3, 4] {
        for p in PS {
            let (mut old, mut new) = (Start::default(), Start::default());
            for dt in DTS {
                for _ in 0..SEEDS {
                    let d = whole_samples(&mut rng, 0.2 * MS, 5.0 * MS, dt);
                    let s = sequence(&mut rng, vec![d; SWITCHES], p, burst, dt);
                    let (u_old, a_old) = run(&mut old_rule(dt), &s);
                    let (u_new, a_new) = run(&mut new_rule(dt), &s);
                    old.add(&s, &u_old, &a_old);
                    new.add(&s, &u_new, &a_new);
                    check_new(&s, &u_new, &a_new, dt, p, burst);
                    if p == 0.0 && burst == 0 {
                        // An unknown delay without load: adopted at the third switch, as the
                        // median did, and the two agree to a sample throughout.
                        for r in [&u_old, &u_new] {
                            assert!(r[..2].iter().all(|&u| u == 0.0), "{r:?}");
                            assert!(r[2..].iter().all(|&u| (u - d).abs() < dt + 1e-12));
                        }
                        assert!(u_old.iter().zip(&u_new).all(|(a, b)| (a - b).abs() < dt));
                    }
                }
            }
            eprintln!("  {p:.1} {burst}     | {} | {}", old.row(), new.row());
            if burst > 0 && p <= 0.5 {
                for (t, r) in totals.iter_mut().zip([&old, &new]) {
                    t.sequences += r.sequences;
                    t.wrong_at_5 += r.wrong_at_5;
                    t.wrong_after_5 += r.wrong_after_5;
                    t.wrong_switches += r.wrong_switches;
                    t.switches += r.switches;
                    t.wrong_adopted += r.wrong_adopted;
                    t.worst = t.worst.max(r.worst);
                }
            }
            assert!(
                new.wrong_after_5 <= old.wrong_after_5,
                "{} vs {}",
                new.row(),
                old.row()
            );
            assert!(
                new.wrong_switches <= old.wrong_switches,
                "{} vs {}",
                new.row(),
                old.row()
            );
        }
    }
    eprintln!(
        "  all starts under load (burst 3-4, p ≤ 0.5): old {} | new {}",
        totals[0].row(),
        totals[1].row()
    );
    // The defect and its fix, in figures: the median kept the start-up burst past the fifth
    // switch in every start under load; the floor adopts a wrong value only from five
    // spikes in a row (`check_new`), and is in error at a fifth of the switches the median
    // was.
    let [old, new] = &totals;
    assert_eq!(old.wrong_at_5, old.sequences, "{}", old.row());
    assert!(
        new.wrong_at_5 < old.wrong_at_5,
        "{} vs {}",
        new.row(),
        old.row()
    );
    assert!(
        new.wrong_switches * 5 < old.wrong_switches,
        "{} vs {}",
        new.row(),
        old.row()
    );
}

/// What the floor guarantees on every sequence, not just on average, wherever the last five
/// switches all had the delay of the current one, from the fifth switch on: while two of
/// them are unspiked, the delay in use is the true one to 2.5 samples (one of quantisation,
/// 1.5 of the adoption's hysteresis); and a value off by more than `ERR` is only ever
/// adopted from a window without any unspiked measurement.
fn check_new(s: &Sequence, in_use: &[f64], adopted: &[bool], dt: f64, p: f64, burst: usize) {
    for i in 0..s.measured.len() {
        let from = i.saturating_sub(4);
        if (from..=i).any(|j| s.truth[j] != s.truth[i]) {
            continue;
        }
        let clean = (from..=i).filter(|&j| !s.spiked[j]).count();
        let err = (in_use[i] - s.truth[i]).abs();
        let what = || {
            format!(
                "p {p} burst {burst} dt {dt}: switch {i}: in use {:.3} ms for {:.3} ms, \
                 measured {:?}",
                in_use[i] / MS,
                s.truth[i] / MS,
                &s.measured[from..=i]
            )
        };
        if i >= 4 && clean >= 2 {
            assert!(err <= 2.5 * dt + 1e-12, "{}", what());
        }
        if adopted[i] && err > ERR {
            assert_eq!(clean, 0, "adopted with clean measurements: {}", what());
        }
    }
}

/// The switches from the change at `at` until the delay in use is within `ERR` of the new
/// delay and stays there; `None`: never.
fn followed_after(in_use: &[f64], truth: &[f64], at: usize) -> Option<usize> {
    let ok = |i: usize| (in_use[i] - truth[i]).abs() <= ERR;
    (at..in_use.len())
        .find(|&i| (i..in_use.len()).all(ok))
        .map(|i| i - at + 1)
}

#[test]
fn a_real_change_of_the_delay_is_followed_within_five_switches() {
    let mut rng = Rng::new(0xc4a_46e5);
    let at = SWITCHES / 2;
    eprintln!(
        "a real change at switch {}, {SEEDS} sequences × dt {DTS:?} per row: the switch showing \
         the new delay from which the delay in use stays within {:.1} ms of it (worst; % \
         later than the 5th; % never)",
        at + 1,
        ERR / MS
    );
    eprintln!("  change  p   | old rule              | new rule");
    for up in [true, false] {
        for p in PS {
            let mut figures = [(0usize, 0usize, 0usize); 2];
            for dt in DTS {
                for _ in 0..SEEDS {
                    let lo = whole_samples(&mut rng, 0.2 * MS, 2.0 * MS, dt);
                    let hi = lo + whole_samples(&mut rng, 0.5 * MS, 3.0 * MS, dt);
                    let (a, b) = if up { (lo, hi) } else { (hi, lo) };
                    let truth: Vec<f64> =
                        (0..SWITCHES).map(|i| if i < at { a } else { b }).collect();
                    let s = sequence(&mut rng, truth, p, 0, dt);
                    let (u_old, _) = run(&mut old_rule(dt), &s);
                    let (u_new, a_new) = run(&mut new_rule(dt), &s);
                    check_new(&s, &u_new, &a_new, dt, p, 0);
                    for (f, u) in figures.iter_mut().zip([&u_old, &u_new]) {
                        match followed_after(u, &s.truth, at) {
                            Some(k) => {
                                f.0 = f.0.max(k);
                                f.1 += usize::from(k > 5);
                            }
                            None => f.2 += 1,
                        }
                    }
                    if p == 0.0 {
                        // Without spikes: an increase at the fifth switch that shows it, a
                        // decrease by the second.
                        let k = followed_after(&u_new, &s.truth, at).unwrap();
                        assert!(if up { k == 5 } else { k <= 2 }, "{a} → {b}: {u_new:?}");
                    }
                }
            }
            let n = 2 * SEEDS as usize;
            let cell = |f: (usize, usize, usize)| {
                format!(
                    "{:2} {:5.1} % {:5.1} %",
                    f.0,
                    100.0 * f.1 as f64 / n as f64,
                    100.0 * f.2 as f64 / n as f64
                )
            };
            eprintln!(
                "  {:6}  {p:.1} | {} | {}",
                if up { "up" } else { "down" },
                cell(figures[0]),
                cell(figures[1])
            );
        }
    }
}
