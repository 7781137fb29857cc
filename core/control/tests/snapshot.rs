//! A pipeline restored from a snapshot carries on exactly as the one it was taken from:
//! the same commands and reports, bit for bit, from any point of a session (before the
//! shock, in the shock stage, in the residual decay, after it), through the snapshot's
//! encoding; and a damaged or foreign snapshot is refused by name.

use rig_control::config::Config;
use rig_control::snapshot::{self, Header, Reason, SnapshotError};
use rig_control::{Operator, Outcome, Pipeline, SampleIn};
use rig_model::sensor::{Accelerometer, SensorParams};
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{Mode, Stage};

const RATE: f64 = 2_000.0;

/// One session in closed loop (combined mode, the versed-sine shock of chapter 3 at 0.5 s, sensor noise, the
/// coil read-back one sample late): the samples and, per sample, the command and report as
/// text (every float's shortest round-trip form, so bit-for-bit).
fn session(cfg: &Config, seconds: f64) -> (Vec<SampleIn>, Vec<String>, Vec<Stage>) {
    let rig = Preset::Nylon12V.params();
    let pulse = Pulse::VersedSine {
        amplitude_m: 0.5e-3,
        tau_s: 0.44 * rig.period_on(),
    };
    let mut plant = Plant::new(rig, pulse, 0.5, 1.0);
    let mut mass = Accelerometer::new(SensorParams::mass_default(), 21);
    let mut base = Accelerometer::new(SensorParams::base_default(), 22);
    let mut pipe = Pipeline::new(cfg.clone());
    let mut out = Outcome::default();
    pipe.operator(Operator::SetMode(Mode::Combined), &mut out)
        .unwrap();
    pipe.operator(Operator::Arm, &mut out).unwrap();
    let (mut samples, mut outputs, mut stages) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..(seconds * RATE) as u64 {
        let t = i as f64 / RATE;
        plant.advance_to(t);
        let o = plant.observe();
        let s = SampleIn::simulated(
            i,
            (t * 1e9).round() as u64,
            base.measure(o.base.accel_mps2).accel_mps2,
            mass.measure(o.vdd).accel_mps2,
            o.coil_on(),
        );
        pipe.process(&s, &mut out);
        plant.schedule().at(t + 1.0 / RATE, out.command.level());
        samples.push(s);
        outputs.push(format!("{:?} {:?}", out.command, out.report));
        stages.push(out.report.stage);
    }
    (samples, outputs, stages)
}

fn encoded(pipe: &Pipeline, cfg: &Config) -> Vec<u8> {
    let st = pipe.state();
    let header = Header::of(&st, Reason::Periodic, 1_000, "snap-test");
    let mut bytes = Vec::new();
    snapshot::encode(&header, &cfg.to_toml(), &st, 1 << 20, &mut bytes).unwrap();
    bytes
}

#[test]
fn a_restored_pipeline_continues_bit_for_bit_from_any_point_of_a_session() {
    let cfg = Config::default();
    let (samples, reference, stages) = session(&cfg, 4.0);
    let first = |s: Stage| stages.iter().position(|&x| x == s).unwrap();
    let (shock, residual) = (first(Stage::Shock), first(Stage::Residual));
    assert!(shock > 0 && residual > shock, "{shock} {residual}");
    // Before the shock (during and after the auto-zero), one sample into the shock stage,
    // inside the residual decay, and late in it.
    let points = [
        40,
        (0.3 * RATE) as usize,
        shock + 1,
        residual + 5,
        residual + (0.5 * RATE) as usize,
        samples.len() - 200,
    ];
    for k in points {
        let mut pipe = Pipeline::new(cfg.clone());
        let mut out = Outcome::default();
        pipe.operator(Operator::SetMode(Mode::Combined), &mut out)
            .unwrap();
        pipe.operator(Operator::Arm, &mut out).unwrap();
        for s in &samples[..=k] {
            pipe.process(s, &mut out);
        }
        let bytes = encoded(&pipe, &cfg);
        let snap = snapshot::decode(&bytes).unwrap();
        assert_eq!(snap.header.last_seq, k as u64);
        assert_eq!(snap.config_toml, cfg.to_toml());
        // A fresh pipeline of the same configuration, never armed: all of it comes from
        // the snapshot.
        let mut fresh = Pipeline::new(cfg.clone());
        fresh.restore(&snap.state);
        for (i, s) in samples.iter().enumerate().skip(k + 1) {
            fresh.process(s, &mut out);
            let got = format!("{:?} {:?}", out.command, out.report);
            assert_eq!(got, reference[i], "restored at sample {k}, differs at {i}");
        }
        println!(
            "restored at sample {k} ({:?}): {} samples identical, snapshot {} bytes",
            stages[k],
            samples.len() - k - 1,
            bytes.len()
        );
    }
}

#[test]
fn the_slot_copy_is_the_state() {
    let cfg = Config::default();
    let (samples, _, _) = session(&cfg, 1.0);
    let mut pipe = Pipeline::new(cfg.clone());
    let mut out = Outcome::default();
    let mut slot = pipe.state();
    for s in &samples {
        pipe.process(s, &mut out);
    }
    pipe.save(&mut slot);
    assert_eq!(format!("{slot:?}"), format!("{:?}", pipe.state()));
}

#[test]
fn damaged_foreign_and_newer_snapshots_are_refused_by_name() {
    let cfg = Config::default();
    let (samples, _, _) = session(&cfg, 0.5);
    let mut pipe = Pipeline::new(cfg.clone());
    let mut out = Outcome::default();
    for s in &samples {
        pipe.process(s, &mut out);
    }
    let bytes = encoded(&pipe, &cfg);
    // Any one byte changed: the checksum (or, for the magic, the magic) refuses it.
    for at in [0, 9, 20, 130, bytes.len() / 2, bytes.len() - 1] {
        let mut b = bytes.clone();
        b[at] ^= 0x20;
        let e = snapshot::decode(&b).unwrap_err();
        assert!(
            matches!(e, SnapshotError::Checksum { .. } | SnapshotError::Magic),
            "byte {at}: {e}"
        );
    }
    // Cut short anywhere.
    for len in [0, 10, 127, 131, bytes.len() - 1] {
        assert!(snapshot::decode(&bytes[..len]).is_err(), "{len} bytes");
    }
    // A format this build does not read: refused, but its header (the coils) still read.
    let mut newer = bytes.clone();
    let next = snapshot::FORMAT_VERSION + 1;
    newer[8..10].copy_from_slice(&next.to_le_bytes());
    let n = newer.len() - 4;
    let crc = snapshot::crc32(&newer[..n]);
    newer[n..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(
        snapshot::decode(&newer).unwrap_err(),
        SnapshotError::Version { found: next }
    );
    let h = snapshot::decode_header(&newer).unwrap();
    assert_eq!(h.rig, "snap-test");
    assert_eq!(h.coil_temperature_c, pipe.status().thermal.temperature_c);
    // An intact snapshot whose state lies about itself: refused by the state's checks.
    let st = {
        let mut p = Pipeline::new(cfg.clone());
        p.restore(&pipe.state());
        p.set_coil_temperature(5000.0, false);
        p.state()
    };
    let header = Header::of(&st, Reason::Request, 0, "snap-test");
    let mut b = Vec::new();
    // The header's own range check catches the temperature first.
    snapshot::encode(&header, "", &st, 1 << 20, &mut b).unwrap();
    assert_eq!(
        snapshot::decode(&b).unwrap_err(),
        SnapshotError::Header("coil temperature")
    );
}

#[test]
fn crc32_is_the_ieee_one() {
    // The check value of CRC-32/ISO-HDLC (zlib, PNG).
    assert_eq!(snapshot::crc32(b"123456789"), 0xCBF4_3926);
}
