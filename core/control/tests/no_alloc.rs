//! The per-sample path allocates nothing: a counting global allocator watches the pipeline
//! through a whole shock (onset, shock stage, residual law, switches, events, settle), a
//! sequence gap, NaN samples and a fault, and the sensor paths (clipped, frozen, dead and
//! noisy channels), with the state copied into a snapshot slot as rigd does (10 Hz).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use rig_control::config::Config;
use rig_control::{Operator, Outcome, Pipeline, SampleIn};
use rig_model::ResidualForm;
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{FaultCode, Mode, Stage};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded to the system allocator with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: ptr came from alloc with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The allocations counted, the stages passed and the faults latched.
fn drive(
    cfg: Config,
    pulse: Pulse,
    samples: &mut Vec<SampleIn>,
) -> (u64, Vec<Stage>, Vec<FaultCode>) {
    let (allocs, stages, faults, _) = drive_with(cfg, pulse, samples, &mut |_, _| {});
    (allocs, stages, faults)
}

/// [`drive`] with each sample changed by `perturb` (sample index, sample) before the
/// pipeline sees it; also returns the sensor alarms raised.
fn drive_with(
    cfg: Config,
    pulse: Pulse,
    samples: &mut Vec<SampleIn>,
    perturb: &mut dyn FnMut(u64, &mut SampleIn),
) -> (u64, Vec<Stage>, Vec<FaultCode>, u32) {
    // Produce the samples first (the plant model may allocate), then count only the pipeline.
    let rig = Preset::Nylon12V.params();
    let mut plant = Plant::new(rig, pulse, 0.1, 1.0);
    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    pipe.operator(Operator::Arm, &mut out).unwrap();
    // rigd's snapshot slot, made once; the copies into it are counted with the samples.
    let mut slot = pipe.state();
    let mut stages = Vec::with_capacity(64);
    let mut faults = Vec::with_capacity(64);
    let mut level = 1.0;
    samples.clear();
    // Closed loop needs the commands, so the plant runs inside; its allocations are
    // excluded by switching the counter around the pipeline call only.
    let mut allocs = 0;
    let mut sensor_alarms = 0;
    for i in 0..15_000u64 {
        let t = i as f64 * 1e-4;
        plant.schedule().at(t, level);
        plant.advance_to(t);
        let o = plant.observe();
        let mut s = SampleIn {
            seq: i + if i > 9000 { 5 } else { 0 }, // a sequence gap
            t_ns: (t * 1e9) as u64,
            base_accel_mps2: o.base.accel_mps2,
            mass_accel_mps2: o.vdd,
            flags: 0,
        };
        if (12_000..12_100).contains(&i) {
            s.mass_accel_mps2 = f64::NAN; // a run of NaN: fault
        }
        perturb(i, &mut s);
        ALLOCS.store(0, Ordering::Relaxed);
        COUNTING.store(true, Ordering::Relaxed);
        pipe.process(&s, &mut out);
        let st = pipe.status();
        if i % 1000 == 0 {
            pipe.save(&mut slot);
        }
        COUNTING.store(false, Ordering::Relaxed);
        allocs += ALLOCS.load(Ordering::Relaxed);
        sensor_alarms += out
            .events()
            .iter()
            .filter(|e| e.code == FaultCode::Sensor)
            .count() as u32;
        level = out.command.level();
        if st.fault != FaultCode::None && faults.last() != Some(&st.fault) {
            faults.push(st.fault);
        }
        let stage = st.stage;
        if stages.last() != Some(&stage) {
            stages.push(stage);
        }
    }
    (allocs, stages, faults, sensor_alarms)
}

#[test]
fn the_per_sample_path_allocates_nothing() {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let mut samples = Vec::new();
    let (allocs, stages, _) = drive(Config::default(), pulse.clone(), &mut samples);
    assert!(
        stages.contains(&Stage::Shock) && stages.contains(&Stage::Residual),
        "{stages:?}"
    );
    assert!(stages.contains(&Stage::Fault), "{stages:?}");
    assert_eq!(allocs, 0, "allocations in the per-sample path");

    // Predictive delay compensation and the other law form too.
    let mut cfg = Config::default();
    cfg.delay.actuation_delay_s = 0.005;
    cfg.delay.compensation = rig_control::config::Compensation::Predictive;
    cfg.residual.law = ResidualForm::AccelVel;
    cfg.control.mode = Mode::Combined;
    let (allocs, _, _) = drive(cfg, pulse.clone(), &mut samples);
    assert_eq!(allocs, 0, "allocations with prediction");

    // The thermal guard's warning and fault (a 0.1 s time constant at 18 V: 0.15 s).
    let mut cfg = Config::default();
    cfg.coil.supply_v = 18.0;
    cfg.coil.thermal_time_constant_s = 0.1;
    let (allocs, _, faults) = drive(cfg, pulse, &mut samples);
    assert_eq!(faults.first(), Some(&FaultCode::Thermal), "{faults:?}");
    assert_eq!(allocs, 0, "allocations with the thermal guard tripping");

    the_sensor_fault_paths_allocate_nothing();
}

/// The sensor paths too: noisy channels clipped at a 1.5 g range through the shock, the
/// mass channel frozen, the base channel stuck, then noisy. (Called from the one test: the
/// counter is global, and tests of one binary run in parallel.)
fn the_sensor_fault_paths_allocate_nothing() {
    use rig_model::sensor::{G, Rng};
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let mut cfg = Config::default();
    cfg.calibration_base.full_scale_g = Some(1.5);
    cfg.calibration_mass.full_scale_g = Some(1.5);
    let fs = 1.5 * G;
    let mut rng = Rng::new(4);
    let (mut held, mut stuck) = (0.0, 0.0);
    let mut perturb = |i: u64, s: &mut SampleIn| {
        let sd = 0.003 * G;
        let factor = if (10_000..11_500).contains(&i) {
            8.0
        } else {
            1.0
        };
        s.base_accel_mps2 = (s.base_accel_mps2 + factor * sd * rng.gaussian()).clamp(-fs, fs);
        s.mass_accel_mps2 = (s.mass_accel_mps2 + sd * rng.gaussian()).clamp(-fs, fs);
        if i == 5000 {
            held = s.mass_accel_mps2;
        }
        if (5000..6000).contains(&i) {
            s.mass_accel_mps2 = held + 0.1 * sd * rng.gaussian();
        }
        if i == 7000 {
            stuck = s.base_accel_mps2;
        }
        if (7000..8000).contains(&i) {
            s.base_accel_mps2 = stuck;
        }
    };
    let mut samples = Vec::new();
    let (allocs, stages, _, alarms) = drive_with(cfg, pulse, &mut samples, &mut perturb);
    assert!(stages.contains(&Stage::Shock), "{stages:?}");
    // Clipped, frozen and back, dead and back, noisy and calm: eight at least.
    assert!(alarms >= 8, "{alarms} sensor alarms");
    assert_eq!(allocs, 0, "allocations in the sensor paths");
}
