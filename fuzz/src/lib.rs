//! What the fuzz targets share: cutting a byte stream at fuzzer-chosen points, the
//! segment model of a delimiter-framed stream, and the checks on what the pipeline publishes.

use rig_control::publish::{self, StatusTiming};
use rig_control::{Command, Outcome, Pipeline};
use rig_protocol::{CoilState, CommandReason, Stage};

/// Cuts `data` into chunks whose lengths (1 to 64 bytes) follow from `seed`; seed 0 hands
/// the whole stream over at once. A decoder must give the same results for every cut.
pub fn chunks(seed: u8, data: &[u8]) -> Vec<&[u8]> {
    if seed == 0 {
        return vec![data];
    }
    let mut state = u32::from(seed) | 0x100;
    let mut rest = data;
    let mut out = Vec::new();
    while !rest.is_empty() {
        // xorshift32: cheap, deterministic, every length reachable.
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        let n = (state % 64 + 1) as usize;
        let (head, tail) = rest.split_at(n.min(rest.len()));
        out.push(head);
        rest = tail;
    }
    out
}

/// One stretch of a delimiter-framed stream: its bytes and whether a delimiter ended it.
pub struct Segment<'a> {
    pub bytes: &'a [u8],
    pub terminated: bool,
}

/// The stream cut at every `delimiter` (the model the streaming decoders must follow).
pub fn segments(data: &[u8], delimiter: u8) -> Vec<Segment<'_>> {
    let mut out: Vec<Segment<'_>> = data
        .split(|&b| b == delimiter)
        .map(|bytes| Segment {
            bytes,
            terminated: true,
        })
        .collect();
    if let Some(last) = out.last_mut() {
        last.terminated = false;
    }
    out
}

/// A published command is a valid coil state with its level in [0, 1].
pub fn check_command(c: &Command) {
    let wire = publish::command(c, 0);
    assert!(
        (0.0..=1.0).contains(&wire.level),
        "level {} of {c:?}",
        wire.level
    );
    assert!(CoilState::from_u32(wire.state).is_some(), "{wire:?}");
    assert!(CommandReason::from_u32(wire.reason).is_some(), "{wire:?}");
    assert!(Stage::from_u32(wire.stage).is_some(), "{wire:?}");
    assert_eq!(wire.level, if c.state == CoilState::On { 1.0 } else { 0.0 });
}

/// Nothing the pipeline publishes for this outcome (command, telemetry, events, status)
/// holds a NaN.
pub fn check_published(p: &Pipeline, out: &Outcome) {
    check_command(&out.command);
    let t = publish::telemetry(&out.report, 0, 0);
    let fields = [
        ("base_accel", t.base_accel_mps2),
        ("mass_accel", t.mass_accel_mps2),
        ("mass_disp", t.mass_disp_m),
        ("mass_vel", t.mass_vel_mps),
        ("base_disp", t.base_disp_m),
        ("base_vel", t.base_vel_mps),
        ("rel_disp", t.rel_disp_m),
        ("energy", t.energy_j),
        ("decay_ratio", t.decay_ratio),
        ("zeta_eq", t.zeta_eq),
        ("period", t.period_s),
        ("coil_level", t.coil_level),
    ];
    for (name, v) in fields {
        assert!(!v.is_nan(), "telemetry {name} is NaN: {t:?}");
    }
    for e in out.events() {
        let w = publish::event(e, 0);
        assert!(!w.value_a.is_nan() && !w.value_b.is_nan(), "event {e:?}");
    }
    let s = publish::status(&p.status(), &StatusTiming::default());
    let fields = [
        ("sigma", s.sigma),
        ("zeta_eq_theory", s.zeta_eq_theory),
        ("zeta_eq_live", s.zeta_eq_live),
        ("actuation_delay", s.actuation_delay_s),
        ("delay_limit", s.delay_limit_s),
        ("measured_delay", s.measured_delay_s),
    ];
    for (name, v) in fields {
        assert!(!v.is_nan(), "status {name} is NaN: {s:?}");
    }
}

/// What one framing (binary or ASCII) brings to [`check_stream`].
pub struct Framing<D> {
    pub decoder: fn() -> D,
    pub delimiter: u8,
    /// The decoder's buffer: a segment longer than this is oversize.
    pub max_len: usize,
    /// The segment's outcome as the one-frame decoder sees it (`None`: ignored, e.g. blank).
    pub model: fn(&[u8]) -> Option<Result<Message, DecodeError>>,
    /// The checks on a message decoded from `segment` (checksum, re-encoding).
    pub check_frame: fn(segment: &[u8], msg: &Message),
    /// A valid message's encoding, delimiter included, fed after the stream.
    pub probe: fn() -> Vec<u8>,
}

use rig_protocol::wire::{DecodeError, Message, StreamDecoder};

/// The invariants of a streaming decoder on `data` cut by `seed`: no panic, the partial
/// frame never outgrows the buffer, the results are those of the segment model whatever the
/// cut, the counters add up, every frame yielded passes `check_frame`, and a valid frame
/// after the garbage (and a delimiter) is decoded.
pub fn check_stream<D: StreamDecoder>(f: &Framing<D>, seed: u8, data: &[u8]) {
    let mut d = (f.decoder)();
    let mut got = Vec::new();
    for chunk in chunks(seed, data) {
        d.push_results(chunk, |r| got.push(r));
        assert!(d.pending() <= f.max_len, "pending {} bytes", d.pending());
    }
    let mut expected = Vec::new();
    for s in segments(data, f.delimiter) {
        if s.bytes.len() > f.max_len {
            expected.push(Err(DecodeError::Oversize { max: f.max_len }));
        } else if s.terminated {
            expected.extend((f.model)(s.bytes).map(|r| Ok((r, s.bytes))));
        }
    }
    let model: Vec<_> = expected
        .iter()
        .map(|e| match e {
            Ok((r, _)) => *r,
            Err(e) => Err(*e),
        })
        .collect();
    assert_eq!(got, model, "stream decoder and segment model differ");
    for (r, segment) in expected.iter().flatten() {
        if let Ok(msg) = r {
            (f.check_frame)(segment, msg);
        }
    }
    let st = *d.stats();
    assert_eq!(st.bytes_received, data.len() as u64);
    assert!(st.bytes_discarded <= st.bytes_received, "{st:?}");
    assert_eq!(st.frames_ok + st.errors(), got.len() as u64, "{st:?}");
    assert!(st.oversize + st.unknown_type <= st.framing_errors, "{st:?}");
    let probe = (f.probe)();
    let mut tail = vec![f.delimiter];
    tail.extend_from_slice(&probe);
    let mut last = None;
    d.push_results(&tail, |r| last = Some(r));
    let expected = (f.model)(&probe[..probe.len() - 1]);
    assert!(
        matches!(last, Some(Ok(_))),
        "no resynchronisation: {last:?}"
    );
    assert_eq!(last, expected);
}

use arbitrary::{Arbitrary, Result as ArbResult, Unstructured};
use rig_control::SampleIn;
use rig_model::sensor::Calibration;
use rig_protocol::sample_flags;

/// Accelerations the pipeline must survive: specials (NaN, ±inf, subnormals, the extremes),
/// arbitrary bit patterns, and plausible values (±327 m/s² in 0.01 steps) often enough
/// to reach the shock and residual stages.
/// An acceleration: special values, any bits, ordinary values, and for the sensor checks
/// the channel's last value again (a frozen or dead channel) or a rail of the default
/// calibration (a clip).
fn accel(u: &mut Unstructured<'_>, prev: f64, rails: (f64, f64)) -> ArbResult<f64> {
    const SPECIAL: [f64; 9] = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        5e-324,
        -2.2e-308,
        f64::MAX,
        f64::MIN,
        -0.0,
        1e300,
    ];
    Ok(match u8::arbitrary(u)? % 16 {
        0 => SPECIAL[usize::from(u8::arbitrary(u)?) % SPECIAL.len()],
        1 => f64::from_bits(u64::arbitrary(u)?),
        2 | 3 => prev,
        4 if bool::arbitrary(u)? => rails.0,
        4 => rails.1,
        _ => f64::from(i16::arbitrary(u)?) * 0.01,
    })
}

/// The next sample after `prev`: mostly the next sequence number one period later, else a
/// duplicate, a step back, a jump; time standing, going back or leaping; any flags.
pub fn next_sample(
    u: &mut Unstructured<'_>,
    prev: &SampleIn,
    period_ns: u64,
) -> ArbResult<SampleIn> {
    let how = u8::arbitrary(u)?;
    let seq = match how % 8 {
        0..=4 => prev.seq.wrapping_add(1),
        5 => prev.seq,
        6 => prev.seq.wrapping_sub(u64::from(u16::arbitrary(u)?)),
        _ => prev.seq.wrapping_add(u64::from(u32::arbitrary(u)?)),
    };
    let t_ns = match (how >> 3) % 8 {
        0..=4 => prev.t_ns.wrapping_add(period_ns),
        5 => prev.t_ns,
        6 => prev.t_ns.wrapping_sub(u64::from(u32::arbitrary(u)?)),
        _ => prev
            .t_ns
            .wrapping_add(u64::arbitrary(u)? >> u8::arbitrary(u)? % 64),
    };
    let flags = match how >> 6 {
        0 | 1 => sample_flags::SIMULATED,
        2 => 0,
        _ => u32::arbitrary(u)?,
    };
    Ok(SampleIn {
        seq,
        t_ns,
        base_accel_mps2: accel(
            u,
            prev.base_accel_mps2,
            Calibration::base_default().rails_mps2(),
        )?,
        mass_accel_mps2: accel(
            u,
            prev.mass_accel_mps2,
            Calibration::mass_default().rails_mps2(),
        )?,
        flags,
    })
}

/// A pipeline driven the way rigd's control thread drives it, checked after every call.
pub struct Rig {
    pub pipe: Pipeline,
    pub out: Outcome,
    prev: SampleIn,
    period_ns: u64,
}

impl Rig {
    /// A fresh pipeline for `cfg`: a clone of one built before for the same configuration
    /// (`Pipeline::new` runs the delay-limit study, far slower than a whole input).
    pub fn new(cfg: rig_control::Config) -> Self {
        thread_local! {
            static BUILT: std::cell::RefCell<std::collections::HashMap<String, Pipeline>> =
                Default::default();
        }
        let period_ns = (1e9 / cfg.timing.rate_hz).round() as u64;
        let pipe = BUILT.with_borrow_mut(|built| {
            built
                .entry(cfg.to_toml())
                .or_insert_with(|| Pipeline::new(cfg))
                .clone()
        });
        Rig {
            pipe,
            out: Outcome::default(),
            prev: SampleIn::default(),
            period_ns,
        }
    }

    /// One fuzzer-made sample through `Pipeline::process`. A latched fault commands the
    /// safe coil state.
    pub fn sample(&mut self, u: &mut Unstructured<'_>) -> ArbResult<()> {
        let s = next_sample(u, &self.prev, self.period_ns)?;
        self.pipe.process(&s, &mut self.out);
        self.prev = s;
        check_published(&self.pipe, &self.out);
        if !self.out.duplicate && self.out.report.stage == Stage::Fault {
            let safe = self.pipe.config().safety.safe_coil;
            assert_eq!(self.out.command.state, safe, "fault without the safe state");
        }
        let blind = self.out.report.flags & rig_protocol::telemetry_flags::SENSOR_BLIND != 0;
        let sensing = matches!(
            self.out.report.stage,
            Stage::Armed | Stage::Shock | Stage::Residual | Stage::Settled
        );
        if !self.out.duplicate && blind && sensing {
            let safe = self.pipe.config().safety.safe_coil;
            assert_eq!(
                self.out.command.state, safe,
                "a frozen or dead channel without the safe state"
            );
        }
        Ok(())
    }

    /// The sample timeout (`safety.sample_timeout_ms`) or a stalled control loop: the safe
    /// coil state, commanded once, samples no longer flowing.
    pub fn timeout(&mut self, stalled_ms: Option<f64>) {
        let was_stopped = self.pipe.is_stopped();
        let any = self.pipe.status().counters.samples > 0;
        let commanded = match stalled_ms {
            None => self.pipe.samples_stopped(&mut self.out),
            Some(ms) => self.pipe.control_stalled(&mut self.out, ms),
        };
        let once = any && !was_stopped;
        assert_eq!(commanded, once, "the safe state is commanded exactly once");
        if !any {
            return;
        }
        let safe = self.pipe.config().safety.safe_coil;
        if commanded {
            check_published(&self.pipe, &self.out);
            assert_eq!(self.out.command.state, safe);
        }
        assert_eq!(
            self.pipe.coil(),
            safe,
            "not in the safe state after the timeout"
        );
        assert!(!self.pipe.status().samples_flowing);
    }
}
