//! The controller's snapshot: what a [`Pipeline`] learned and where it is, in a stated,
//! versioned and checksummed encoding (protocol/PROTOCOL.md, part 3), so that it outlives
//! the rigd that made it (docs/architecture.md, *State that outlives a rigd*):
//!
//! - a replay starts from any point of a recording, seeded with the snapshot before it;
//! - a restarted rigd carries on where the killed one was, without re-zeroing;
//! - the coils' temperature is always carried over, because the coils do not cool when a
//!   process dies.
//!
//! The control thread only copies the state into a preallocated slot ([`Pipeline::save`]);
//! encoding ([`encode`]) and decoding ([`decode`]) run on other threads. A snapshot is
//! trusted as far as it checks: its header (the rig, the time, the coils' temperature) by
//! the magic and the checksum, its state also by the format version, the configuration that
//! made it (the same `--print-config` text) and the state's own consistency
//! ([`PipelineState::validate`]). It never makes rigd less safe than a cold start.
//!
//! [`Pipeline`]: crate::Pipeline
//! [`Pipeline::save`]: crate::Pipeline::save

use rig_protocol::{Stage, sample_flags};

use crate::intake::SampleIn;
use crate::pipeline::PipelineState;

/// The first eight bytes of every snapshot.
pub const MAGIC: [u8; 8] = *b"RIGSNAP\0";
/// The layout of the state body this build reads and writes. Any change to a type in
/// [`PipelineState`] changes it; the header's layout is the same for every version.
pub const FORMAT_VERSION: u16 = 2;
/// Bytes of the fixed header.
pub const HEADER_LEN: usize = 128;
/// Bytes of the checksum at the end.
const CRC_LEN: usize = 4;
/// Bytes of a rig name in the header.
const RIG_LEN: usize = 64;

/// The longest stretch of source time between a snapshot and a restarted rigd's first
/// sample over which the snapshot's state is carried on, s. What a cold start re-measures
/// (the offsets, the noise, the actuation delay) are properties of the sensors and coils
/// that change over minutes (temperature); the estimates themselves restart after any gap
/// longer than the estimator bridges. Ten seconds covers a restart by the service manager
/// (`RestartSec` and start-up, docs/operating.md) many times over, and is short against
/// the drift of what is carried.
pub const RESUME_MAX_GAP_S: f64 = 10.0;

/// The largest count (samples, events, commands, switches, measurements) a decoded state
/// may hold. 2^53 samples are 28 000 years at 10 kHz, so no run reaches it; a crafted or
/// damaged state beyond it is refused, because the next `+= 1` on it could overflow (a
/// panic with overflow checks, a count that wraps to 0 without).
pub(crate) const MAX_COUNT: u64 = 1 << 53;
/// The same for the counts kept in a u32 (runs, blocks, episodes, lobes, peaks, decays):
/// each restarts long before it, and one below it has 2^31 increments to go.
pub(crate) const MAX_COUNT_U32: u32 = 1 << 31;

/// Every count within [`MAX_COUNT`] (a `usize` count passed `as u64`).
pub(crate) fn counts(values: &[u64]) -> bool {
    values.iter().all(|&v| v <= MAX_COUNT)
}

/// Every u32 count within [`MAX_COUNT_U32`].
pub(crate) fn small_counts(values: &[u32]) -> bool {
    values.iter().all(|&v| v <= MAX_COUNT_U32)
}

/// Why a snapshot was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// The 10 Hz schedule (sample time).
    Periodic = 0,
    /// A stage change.
    Stage = 1,
    /// An operator's or a client's request.
    Request = 2,
    /// rigd stopping.
    Shutdown = 3,
}

impl Reason {
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Periodic => "periodic",
            Reason::Stage => "stage",
            Reason::Request => "request",
            Reason::Shutdown => "shutdown",
        }
    }

    fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Reason::Periodic,
            1 => Reason::Stage,
            2 => Reason::Request,
            3 => Reason::Shutdown,
            _ => return None,
        })
    }
}

/// The fixed part of a snapshot, readable whatever the state's format version.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    /// The state body's format ([`FORMAT_VERSION`] when written by this build).
    pub format: u16,
    pub reason: Reason,
    /// Wall clock (UNIX time) when it was encoded, ns: the coils cooled from then on.
    pub taken_unix_ns: u64,
    /// The last sample the state has taken: its sequence number and source time, ns.
    pub last_seq: u64,
    pub last_t_ns: u64,
    pub stage: Stage,
    /// The coil thermal model: the winding's temperature, °C, whether the warning was
    /// raised for this heating, whether the thermal fault is latched.
    pub coil_temperature_c: f64,
    pub thermal_warned: bool,
    pub thermal_tripped: bool,
    /// The rig it was taken on.
    pub rig: String,
}

impl Header {
    /// The header of a state taken now.
    pub fn of(state: &PipelineState, reason: Reason, taken_unix_ns: u64, rig: &str) -> Self {
        let thermal = state.thermal();
        Self {
            format: FORMAT_VERSION,
            reason,
            taken_unix_ns,
            last_seq: state.last_seq(),
            last_t_ns: state.last_t_ns(),
            stage: state.stage(),
            coil_temperature_c: thermal.temperature_c(),
            thermal_warned: thermal.warned(),
            thermal_tripped: thermal.tripped(),
            rig: rig.into(),
        }
    }
}

/// A decoded, checked snapshot.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub header: Header,
    /// The effective configuration that made the state (`rigd --print-config`).
    pub config_toml: String,
    pub state: Box<PipelineState>,
}

/// Why a snapshot was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    #[error("too short for a snapshot ({0} bytes, the header alone is {HEADER_LEN})")]
    TooShort(usize),
    #[error("not a snapshot (no RIGSNAP magic)")]
    Magic,
    #[error("damaged: checksum {stored:#010x} stored, {computed:#010x} computed")]
    Checksum { stored: u32, computed: u32 },
    #[error("damaged: the header's lengths ({0} bytes) disagree with the snapshot's ({1})")]
    Lengths(usize, usize),
    #[error("damaged header: {0}")]
    Header(&'static str),
    #[error("state format version {found}; this rigd reads version {FORMAT_VERSION}")]
    Version { found: u16 },
    #[error("the configuration text is not UTF-8")]
    ConfigText,
    #[error("the state does not decode: {0}")]
    Body(String),
    #[error("the state is inconsistent: {0}")]
    Invalid(String),
    #[error("{0} bytes encoded, room for {1}")]
    TooLarge(usize, usize),
}

/// CRC-32 (IEEE 802.3, reflected, the one of zlib and PNG), table built at compile time.
pub fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| {
        TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8)
    })
}

/// Encodes a snapshot into `out` (cleared first): the header, the configuration text, the
/// state (postcard), the checksum. `max` bounds the result (the frame it must fit).
pub fn encode(
    header: &Header,
    config_toml: &str,
    state: &PipelineState,
    max: usize,
    out: &mut Vec<u8>,
) -> Result<(), SnapshotError> {
    let body = postcard::to_allocvec(state).map_err(|e| SnapshotError::Body(e.to_string()))?;
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&header.format.to_le_bytes());
    out.push(header.reason as u8);
    out.push(u8::from(header.thermal_warned) | u8::from(header.thermal_tripped) << 1);
    out.extend_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    out.extend_from_slice(&[0; 2]);
    for v in [header.taken_unix_ns, header.last_seq, header.last_t_ns] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(header.stage as u32).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&header.coil_temperature_c.to_le_bytes());
    out.extend_from_slice(&(config_toml.len() as u32).to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    let mut rig = [0u8; RIG_LEN];
    let n = header.rig.len().min(RIG_LEN);
    rig[..n].copy_from_slice(&header.rig.as_bytes()[..n]);
    out.extend_from_slice(&rig);
    debug_assert_eq!(out.len(), HEADER_LEN);
    out.extend_from_slice(config_toml.as_bytes());
    out.extend_from_slice(&body);
    let crc = crc32(out);
    out.extend_from_slice(&crc.to_le_bytes());
    if out.len() > max {
        return Err(SnapshotError::TooLarge(out.len(), max));
    }
    Ok(())
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// The header, the configuration text and the state's bytes of an intact snapshot (any
/// format version).
fn split(bytes: &[u8]) -> Result<(Header, &[u8], &[u8]), SnapshotError> {
    if bytes.len() < HEADER_LEN + CRC_LEN {
        return Err(SnapshotError::TooShort(bytes.len()));
    }
    if bytes[..8] != MAGIC {
        return Err(SnapshotError::Magic);
    }
    let (data, tail) = bytes.split_at(bytes.len() - CRC_LEN);
    let stored = u32_at(tail, 0);
    let computed = crc32(data);
    if stored != computed {
        return Err(SnapshotError::Checksum { stored, computed });
    }
    if u16_at(data, 12) as usize != HEADER_LEN {
        return Err(SnapshotError::Header("header length"));
    }
    let (config_len, state_len) = (u32_at(data, 56) as usize, u32_at(data, 60) as usize);
    let total = HEADER_LEN
        .saturating_add(config_len)
        .saturating_add(state_len);
    if total != data.len() {
        return Err(SnapshotError::Lengths(total, data.len()));
    }
    let reason = Reason::from_u8(data[10]).ok_or(SnapshotError::Header("reason"))?;
    let stage = Stage::from_u32(u32_at(data, 40)).ok_or(SnapshotError::Header("stage"))?;
    let coil_temperature_c = f64::from_le_bytes(data[48..56].try_into().expect("8 bytes"));
    if !(-100.0..=1000.0).contains(&coil_temperature_c) {
        return Err(SnapshotError::Header("coil temperature"));
    }
    let rig_bytes = &data[64..64 + RIG_LEN];
    let rig_end = rig_bytes.iter().position(|&b| b == 0).unwrap_or(RIG_LEN);
    let rig = std::str::from_utf8(&rig_bytes[..rig_end])
        .map_err(|_| SnapshotError::Header("rig name"))?
        .to_owned();
    let header = Header {
        format: u16_at(data, 8),
        reason,
        taken_unix_ns: u64_at(data, 16),
        last_seq: u64_at(data, 24),
        last_t_ns: u64_at(data, 32),
        stage,
        coil_temperature_c,
        thermal_warned: data[11] & 1 != 0,
        thermal_tripped: data[11] & 2 != 0,
        rig,
    };
    let (config, state) = data[HEADER_LEN..].split_at(config_len);
    Ok((header, config, state))
}

/// The header of an intact snapshot of any format version: what a rigd that cannot read
/// the state still learns (the coils' temperature).
pub fn decode_header(bytes: &[u8]) -> Result<Header, SnapshotError> {
    split(bytes).map(|(h, _, _)| h)
}

/// A snapshot this build can adopt: intact, of [`FORMAT_VERSION`], its state decoded and
/// consistent ([`PipelineState::validate`]). Whether it fits the rigd that reads it (the
/// rig, the configuration, the source session) is the reader's to check.
pub fn decode(bytes: &[u8]) -> Result<Snapshot, SnapshotError> {
    let (header, config, body) = split(bytes)?;
    if header.format != FORMAT_VERSION {
        return Err(SnapshotError::Version {
            found: header.format,
        });
    }
    let config_toml = std::str::from_utf8(config)
        .map_err(|_| SnapshotError::ConfigText)?
        .to_owned();
    let (state, rest): (PipelineState, &[u8]) =
        postcard::take_from_bytes(body).map_err(|e| SnapshotError::Body(e.to_string()))?;
    if !rest.is_empty() {
        return Err(SnapshotError::Body(format!(
            "{} bytes after the state",
            rest.len()
        )));
    }
    state.validate().map_err(SnapshotError::Invalid)?;
    if (state.last_seq(), state.last_t_ns(), state.stage())
        != (header.last_seq, header.last_t_ns, header.stage)
    {
        return Err(SnapshotError::Invalid(
            "the header and the state disagree on the last sample or the stage".into(),
        ));
    }
    Ok(Snapshot {
        header,
        config_toml,
        state: Box::new(state),
    })
}

/// Why a snapshot's state does not carry on into a sample.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Discontinuity {
    #[error("the source started a new session")]
    NewSession,
    #[error("sample {seq} is not after the snapshot's last, {last}")]
    NotAfter { seq: u64, last: u64 },
    #[error("sample time {t_s:.3} s is not after the snapshot's {last_s:.3} s")]
    TimeNotAfter { t_s: f64, last_s: f64 },
    #[error(
        "{samples} samples in {gap_s:.3} s of source time: not the session the snapshot was taken in"
    )]
    Inconsistent { samples: u64, gap_s: f64 },
    #[error(
        "{gap_s:.1} s of source time since the snapshot (carried over up to {RESUME_MAX_GAP_S} s)"
    )]
    TooOld { gap_s: f64 },
}

/// Whether sample `s` continues the source session a snapshot was taken in: no new session
/// flagged, later in sequence and in time, the time between them what that many sample
/// periods take (within a quarter of the gap and two periods: a source's clock is its own),
/// and no more than [`RESUME_MAX_GAP_S`] of source time.
pub fn continues(header: &Header, period_s: f64, s: &SampleIn) -> Result<(), Discontinuity> {
    if s.flags & sample_flags::NEW_SESSION != 0 {
        return Err(Discontinuity::NewSession);
    }
    if s.seq <= header.last_seq {
        return Err(Discontinuity::NotAfter {
            seq: s.seq,
            last: header.last_seq,
        });
    }
    if s.t_ns <= header.last_t_ns {
        return Err(Discontinuity::TimeNotAfter {
            t_s: s.t_ns as f64 * 1e-9,
            last_s: header.last_t_ns as f64 * 1e-9,
        });
    }
    let gap_s = (s.t_ns - header.last_t_ns) as f64 * 1e-9;
    let samples = s.seq - header.last_seq;
    let expected = samples as f64 * period_s;
    if (gap_s - expected).abs() > 0.25 * expected + 2.0 * period_s {
        return Err(Discontinuity::Inconsistent { samples, gap_s });
    }
    if gap_s > RESUME_MAX_GAP_S {
        return Err(Discontinuity::TooOld { gap_s });
    }
    Ok(())
}

/// serde for arrays longer than serde's own (32): a tuple of exactly `N` elements, for the
/// state's rings (`#[serde(with = "crate::snapshot::array")]`).
pub(crate) mod array {
    use core::marker::PhantomData;
    use serde::de::{Deserialize, Error, SeqAccess, Visitor};
    use serde::ser::{Serialize, SerializeTuple};

    pub fn serialize<S: serde::Serializer, T: Serialize, const N: usize>(
        a: &[T; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for x in a {
            t.serialize_element(x)?;
        }
        t.end()
    }

    pub fn deserialize<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: serde::Deserializer<'de>,
        T: Deserialize<'de> + Copy + Default,
    {
        struct Elements<T, const N: usize>(PhantomData<T>);
        impl<'de, T: Deserialize<'de> + Copy + Default, const N: usize> Visitor<'de> for Elements<T, N> {
            type Value = [T; N];
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                write!(f, "{N} elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<Self::Value, A::Error> {
                let mut out = [T::default(); N];
                for (i, x) in out.iter_mut().enumerate() {
                    *x = a
                        .next_element()?
                        .ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                Ok(out)
            }
        }
        d.deserialize_tuple(N, Elements::<T, N>(PhantomData))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(last_seq: u64, last_t_ns: u64) -> Header {
        Header {
            format: FORMAT_VERSION,
            reason: Reason::Periodic,
            taken_unix_ns: 0,
            last_seq,
            last_t_ns,
            stage: Stage::Residual,
            coil_temperature_c: 25.0,
            thermal_warned: false,
            thermal_tripped: false,
            rig: "r".into(),
        }
    }

    fn sample(seq: u64, t_ns: u64, flags: u32) -> SampleIn {
        SampleIn {
            seq,
            t_ns,
            flags,
            ..SampleIn::default()
        }
    }

    #[test]
    fn a_sample_continues_a_snapshot_only_in_its_own_session_and_within_the_bound() {
        // 10 kHz: snapshot at seq 1000 (0.1 s).
        let h = header(1000, 100_000_000);
        let dt = 1e-4;
        assert_eq!(continues(&h, dt, &sample(1001, 100_100_000, 0)), Ok(()));
        // A restart's gap of 1 s, the time agreeing with the samples.
        assert_eq!(continues(&h, dt, &sample(11_000, 1_100_000_000, 0)), Ok(()));
        assert_eq!(
            continues(
                &h,
                dt,
                &sample(11_000, 1_100_000_000, sample_flags::NEW_SESSION)
            ),
            Err(Discontinuity::NewSession)
        );
        assert!(matches!(
            continues(&h, dt, &sample(1000, 100_000_000, 0)),
            Err(Discontinuity::NotAfter { .. })
        ));
        assert!(matches!(
            continues(&h, dt, &sample(1001, 90_000_000, 0)),
            Err(Discontinuity::TimeNotAfter { .. })
        ));
        // A restarted source that happens to be past the old sequence number: its time
        // does not agree with that many samples.
        assert!(matches!(
            continues(&h, dt, &sample(5000, 150_000_000, 0)),
            Err(Discontinuity::Inconsistent { .. })
        ));
        // Past the bound.
        let late = 1000 + (RESUME_MAX_GAP_S / dt) as u64 + 10;
        let t = 100_000_000 + (late - 1000) * 100_000;
        assert!(matches!(
            continues(&h, dt, &sample(late, t, 0)),
            Err(Discontinuity::TooOld { .. })
        ));
    }
}
