//! The controller snapshot (protocol/PROTOCOL.md, part 3) through `snapshot::decode`: any
//! bytes are refused by name or decode to a snapshot, never a panic; a snapshot that decodes
//! is adopted (`Pipeline::restore`) and the pipeline runs on fuzzed samples with every
//! command a valid coil state of level 0 or 1, never a panic or an unsafe state.
//!
//! Random bytes never pass the checksum, so the input is one of:
//! - raw bytes, as a damaged or foreign recorder's frame brings them;
//! - bytes with their CRC-32 made right (everything the checksum guards: the header's
//!   fields and lengths, the version, the UTF-8, the body);
//! - a real snapshot's state body (one of a session's: fresh, zeroing, armed, shock,
//!   residual, settled) patched, then encoded with a header that agrees with it (what a
//!   crafted snapshot reaches: the body decoder and `PipelineState::validate`);
//! - a real snapshot patched anywhere, its lengths and CRC-32 made right.
#![no_main]

use std::sync::OnceLock;

use arbitrary::{Arbitrary, Unstructured};
use libfuzzer_sys::fuzz_target;
use rig_control::publish::{self, StatusTiming};
use rig_control::snapshot::{self, Header, Reason};
use rig_control::{Config, Operator, Outcome, Pipeline, PipelineState, SampleIn};
use rig_fuzz::{check_command, next_sample};
use rig_model::sensor::{Accelerometer, SensorParams};
use rig_model::{Plant, Preset, Pulse};
use rig_protocol::{Mode, Stage, sample_flags};

/// What every input shares, built once (`Pipeline::new` runs the delay-limit study, far
/// slower than a whole input): a pipeline of the default configuration, its
/// `--print-config` text, the sample period, and real snapshots taken along a session.
struct Base {
    pipe: Pipeline,
    config_toml: String,
    period_ns: u64,
    /// Per point of the session: its state, encoded as rigd encodes it.
    snapshots: Vec<(PipelineState, Vec<u8>)>,
}

/// The snapshot's bound in these tests: far more than a state (~170 kB, the delay line
/// and the rings), as the frame rigd publishes it in bounds it.
const MAX: usize = 1 << 20;

fn encode(cfg_toml: &str, st: &PipelineState) -> Vec<u8> {
    let header = Header::of(st, Reason::Periodic, 1_000, "fuzz");
    let mut out = Vec::new();
    snapshot::encode(&header, cfg_toml, st, MAX, &mut out).expect("a real state encodes");
    out
}

/// A closed-loop session (combined mode, the versed-sine shock of chapter 3 at 0.5 s,
/// sensor noise, the coil read-back one sample late, as core/control/tests/snapshot.rs
/// runs it), its state kept at points of every stage.
fn base() -> &'static Base {
    static BASE: OnceLock<Base> = OnceLock::new();
    BASE.get_or_init(|| {
        let cfg = Config::default();
        let config_toml = cfg.to_toml();
        let rate = cfg.timing.rate_hz;
        let period_ns = (1e9 / rate).round() as u64;
        let pipe = Pipeline::new(cfg);
        let mut snapshots = vec![pipe.state()];
        let rig = Preset::Nylon12V.params();
        let pulse = Pulse::VersedSine {
            amplitude_m: 0.5e-3,
            tau_s: 0.44 * rig.period_on(),
        };
        let mut plant = Plant::new(rig, pulse, 0.5, 1.0);
        let mut mass = Accelerometer::new(SensorParams::mass_default(), 21);
        let mut base = Accelerometer::new(SensorParams::base_default(), 22);
        let mut p = pipe.clone();
        let mut out = Outcome::default();
        p.operator(Operator::SetMode(Mode::Combined), &mut out)
            .expect("a mode change before the first sample");
        p.operator(Operator::Arm, &mut out)
            .expect("arming before the first sample");
        let mut seen = [0u32; 16];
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
            p.process(&s, &mut out);
            plant.schedule().at(t + 1.0 / rate, out.command.level());
            let stage = out.report.stage;
            // The first sample of each stage, a few into it, and while zeroing.
            let count = &mut seen[stage as usize % 16];
            if i == 40 || *count == 0 || *count == 5 {
                snapshots.push(p.state());
            }
            *count += 1;
        }
        snapshots.push(p.state());
        let snapshots = snapshots
            .into_iter()
            .map(|st| {
                let bytes = encode(&config_toml, &st);
                (st, bytes)
            })
            .collect();
        Base {
            pipe,
            config_toml,
            period_ns,
            snapshots,
        }
    })
}

/// The CRC-32 of all but the last 4 bytes written into them.
fn fix_crc(bytes: &mut [u8]) {
    if let Some(n) = bytes.len().checked_sub(4) {
        let crc = snapshot::crc32(&bytes[..n]);
        bytes[n..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// Values that break arithmetic, as the bytes postcard writes them: f64s (8 bytes,
/// little-endian) and the largest varints of u32, u64 (and so usize).
const SPECIAL: [&[u8]; 12] = [
    &f64::NAN.to_le_bytes(),
    &f64::INFINITY.to_le_bytes(),
    &f64::NEG_INFINITY.to_le_bytes(),
    &f64::MAX.to_le_bytes(),
    &(-1.0f64).to_le_bytes(),
    &0.0f64.to_le_bytes(),
    &5e-324f64.to_le_bytes(),
    &1e300f64.to_le_bytes(),
    &[0xFF, 0xFF, 0xFF, 0xFF, 0x0F],
    &[0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x01],
    &[0x00],
    &[0x01],
];

/// Counts and indices that break arithmetic or index past a buffer.
const SPECIAL_INTS: [u64; 10] = [
    u64::MAX,
    u64::MAX - 1,
    1 << 63,
    u32::MAX as u64,
    u32::MAX as u64 + 1,
    16_383,
    16_384,
    65_536,
    1_000_000_000,
    0,
];

/// Postcard's varint of `v` (LEB128, 7 bits a byte, low first).
fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Up to four changes to `bytes`: bytes overwritten, inserted or removed, a special value
/// written over what is there, or the varint at a place (a count, an index, a time)
/// replaced by another, the rest of the body still in step.
fn patch(u: &mut Unstructured<'_>, bytes: &mut Vec<u8>) -> arbitrary::Result<()> {
    for _ in 0..=u8::arbitrary(u)? % 4 {
        let at = u32::arbitrary(u)? as usize % (bytes.len() + 1);
        match u8::arbitrary(u)? % 5 {
            4 => {
                let len = bytes[at..]
                    .iter()
                    .take(10)
                    .position(|&b| b & 0x80 == 0)
                    .map_or(0, |i| i + 1);
                let v = match u8::arbitrary(u)? {
                    n if usize::from(n) < SPECIAL_INTS.len() => SPECIAL_INTS[usize::from(n)],
                    _ => u64::arbitrary(u)?,
                };
                let mut new = Vec::new();
                varint(v, &mut new);
                bytes.splice(at..at + len, new);
            }
            0 => {
                let n = usize::from(u8::arbitrary(u)? % 16);
                let new = u.bytes(n)?;
                let end = (at + new.len()).min(bytes.len());
                bytes.splice(at..end, new.iter().copied());
            }
            1 => {
                let n = usize::from(u8::arbitrary(u)? % 16);
                let new = u.bytes(n)?;
                bytes.splice(at..at, new.iter().copied());
            }
            2 => {
                let end = (at + usize::from(u8::arbitrary(u)? % 16)).min(bytes.len());
                bytes.drain(at..end);
            }
            _ => {
                let new = SPECIAL[usize::from(u8::arbitrary(u)?) % SPECIAL.len()];
                let end = (at + new.len()).min(bytes.len());
                bytes.splice(at..end, new.iter().copied());
            }
        }
    }
    Ok(())
}

/// The header's lengths (config_len at 56, state_len at 60) made those of `bytes`, the
/// configuration text kept: what an encoder that wrote a wrong body would produce.
fn fix_lengths(bytes: &mut [u8]) {
    if bytes.len() < snapshot::HEADER_LEN + 4 {
        return;
    }
    let config_len = u32::from_le_bytes(bytes[56..60].try_into().unwrap()) as usize;
    let rest = bytes.len() - snapshot::HEADER_LEN - 4;
    let config_len = config_len.min(rest);
    bytes[56..60].copy_from_slice(&(config_len as u32).to_le_bytes());
    bytes[60..64].copy_from_slice(&((rest - config_len) as u32).to_le_bytes());
}

/// The snapshot bytes an input stands for.
fn snapshot_bytes(u: &mut Unstructured<'_>) -> arbitrary::Result<Vec<u8>> {
    let b = base();
    let how = u8::arbitrary(u)?;
    Ok(match how % 4 {
        0 | 1 => {
            let len = usize::from(u16::arbitrary(u)?).min(u.len());
            let mut bytes = u.bytes(len)?.to_vec();
            if how % 4 == 1 {
                fix_crc(&mut bytes);
            }
            bytes
        }
        2 => {
            let (st, _) = u.choose(&b.snapshots)?;
            let mut body = postcard::to_allocvec(st).expect("a real state serialises");
            patch(u, &mut body)?;
            match postcard::from_bytes::<PipelineState>(&body) {
                // A crafted state with an honest header and checksum.
                Ok(st) => {
                    let header = Header::of(&st, Reason::Request, 0, "fuzz");
                    let mut out = Vec::new();
                    snapshot::encode(&header, &b.config_toml, &st, MAX, &mut out)
                        .expect("a decoded state encodes");
                    out
                }
                // The body as it is, behind the real header: the body decoder refuses it.
                Err(_) => {
                    let (_, real) = u.choose(&b.snapshots)?;
                    let mut bytes = real[..snapshot::HEADER_LEN + b.config_toml.len()].to_vec();
                    bytes.extend_from_slice(&body);
                    bytes.extend_from_slice(&[0; 4]);
                    fix_lengths(&mut bytes);
                    fix_crc(&mut bytes);
                    bytes
                }
            }
        }
        _ => {
            let (_, real) = u.choose(&b.snapshots)?;
            let mut bytes = real.clone();
            patch(u, &mut bytes)?;
            if bool::arbitrary(u)? {
                fix_lengths(&mut bytes);
            }
            fix_crc(&mut bytes);
            bytes
        }
    })
}

fn run(u: &mut Unstructured<'_>) -> arbitrary::Result<()> {
    let b = base();
    let bytes = snapshot_bytes(u)?;
    let header = snapshot::decode_header(&bytes);
    let snap = match snapshot::decode(&bytes) {
        Ok(snap) => snap,
        Err(e) => {
            // A refusal is named (its text is what rigctl prints).
            assert!(!e.to_string().is_empty());
            return Ok(());
        }
    };
    // The header of a snapshot that decodes is the one `decode_header` reads.
    assert_eq!(header.as_ref(), Ok(&snap.header));
    assert_eq!(snap.header.format, snapshot::FORMAT_VERSION);
    let st = &snap.state;
    assert!(st.validate().is_ok());
    // Adopted the way rigd adopts it: into its own pipeline of the same configuration.
    let mut pipe = b.pipe.clone();
    pipe.restore(st);
    // What was adopted is what a snapshot of it says, and it passes its checks again.
    let again = encode(&b.config_toml, &pipe.state());
    if let Err(e) = snapshot::decode(&again) {
        panic!("the adopted state does not decode again: {e}");
    }
    let _ = pipe.status();
    let mut out = Outcome::default();
    let mut prev = SampleIn {
        seq: st.last_seq(),
        t_ns: st.last_t_ns(),
        flags: sample_flags::SIMULATED,
        ..SampleIn::default()
    };
    for _ in 0..64 {
        if u.is_empty() {
            break;
        }
        match u8::arbitrary(u)? {
            0 => {
                if pipe.samples_stopped(&mut out) {
                    check_command(&out.command);
                    assert_eq!(out.command.state, pipe.config().safety.safe_coil);
                }
            }
            1 => {
                if pipe.control_stalled(&mut out, f64::from(u16::arbitrary(u)?)) {
                    check_command(&out.command);
                    assert_eq!(out.command.state, pipe.config().safety.safe_coil);
                }
            }
            _ => {
                let s = next_sample(u, &prev, b.period_ns)?;
                pipe.process(&s, &mut out);
                prev = s;
                check_command(&out.command);
                let level = out.command.level();
                assert!(level == 0.0 || level == 1.0, "level {level}");
                if !out.duplicate && out.report.stage == Stage::Fault {
                    assert_eq!(
                        out.command.state,
                        pipe.config().safety.safe_coil,
                        "fault without the safe state"
                    );
                }
                // What rigd publishes of it is built without a panic.
                let _ = publish::telemetry(&out.report, 0, 0);
                for e in out.events() {
                    let _ = publish::event(e, 0);
                }
                let _ = publish::status(&pipe.status(), &StatusTiming::default());
            }
        }
    }
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    let _ = run(&mut Unstructured::new(data));
});
