//! Writes real controller snapshots (protocol/PROTOCOL.md, part 3) for the fuzz target
//! `snapshot`'s seeds (fuzz/seeds/make_corpus.py): one closed-loop session of the default
//! configuration (combined mode, the versed-sine shock of chapter 3 at 0.5 s, sensor noise,
//! the coil read-back one sample late), encoded as rigd encodes it at the first sample of
//! each stage it reaches and at the end.
//!
//!     cargo run --release -p rig-control --example snapshot_seed -- OUT_DIR

use rig_control::snapshot::{self, Header, Reason};
use rig_control::{Config, Operator, Outcome, Pipeline, SampleIn};
use rig_model::sensor::{Accelerometer, SensorParams};
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{Mode, SNAPSHOT_FRAME_BYTES};

fn main() {
    let out_dir = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .expect("usage: snapshot_seed OUT_DIR"),
    );
    std::fs::create_dir_all(&out_dir).expect("the output folder");
    let cfg = Config::default();
    let toml = cfg.to_toml();
    let rate = cfg.timing.rate_hz;
    let period_ns = (1e9 / rate).round() as u64;
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let mut plant = Plant::new(rig, pulse, 0.5, 1.0);
    let mut mass = Accelerometer::new(SensorParams::mass_default(), 21);
    let mut base = Accelerometer::new(SensorParams::base_default(), 22);
    let mut pipe = Pipeline::new(cfg);
    let mut out = Outcome::default();
    pipe.operator(Operator::SetMode(Mode::Combined), &mut out)
        .expect("a mode change before the first sample");
    pipe.operator(Operator::Arm, &mut out)
        .expect("arming before the first sample");
    let write = |name: &str, pipe: &Pipeline, reason: Reason| {
        let st = pipe.state();
        let header = Header::of(&st, reason, 1_766_000_000_000_000_000, "rig");
        let mut bytes = Vec::new();
        snapshot::encode(&header, &toml, &st, SNAPSHOT_FRAME_BYTES, &mut bytes)
            .expect("a snapshot fits its frame");
        std::fs::write(out_dir.join(name), &bytes).expect("write a snapshot");
        println!("{name}: {} bytes", bytes.len());
    };
    let (mut last, mut n) = (None, 0);
    for i in 0..(2.0 * rate) as u64 {
        let t = i as f64 / rate;
        plant.advance_to(t);
        let o = plant.observe();
        let s = SampleIn::simulated(
            i,
            i * period_ns,
            base.measure(o.base.accel_mps2).accel_mps2,
            mass.measure(o.vdd).accel_mps2,
            o.coil_on(),
        );
        pipe.process(&s, &mut out);
        plant.schedule().at(t + 1.0 / rate, out.command.level());
        let stage = out.report.stage;
        if last != Some(stage) {
            write(&format!("{n}_{stage}"), &pipe, Reason::Stage);
            (last, n) = (Some(stage), n + 1);
        }
    }
    write(&format!("{n}_end"), &pipe, Reason::Shutdown);
}
