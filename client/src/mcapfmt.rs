//! How the rig's payloads are stored in MCAP.
//!
//! Every message is the payload's own bytes behind the 4-byte CDR encapsulation header
//! (little-endian): the `#[repr(C)]` layouts have every field aligned to its size and no
//! padding, which is exactly ROS 2 CDR. So the channels declare a `ros2msg` schema with
//! `cdr` encoding: ROS 2 readers decode them without a plugin (checked with the MCAP
//! project's `mcap-ros2-support`, and by `rig_tests::ros2` from the schema texts alone), while
//! rigctl reads them back with a single copy.
//!
//! Beside the streams, a recording holds rigd's controller snapshots (`<rig>/snapshot`,
//! [`SNAPSHOT`]) and, in `rigd_config` metadata records ([`CONFIG_METADATA`]), rigd's
//! effective configuration read from them: what `rigctl replay` needs to start a rigd like
//! the recorded one, and what `rigctl analyze` and `rigctl export --config` show.

use std::collections::BTreeMap;

use anyhow::{Context, Result, bail};
use rig_protocol::{
    AccelSample, CoilCommand, DaqStatus, Event, RigStatus, SimTruth, SnapshotFrame, Telemetry,
    Topic,
};

/// A field of a stored payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ty {
    U64,
    F64,
    U32,
    /// UTF-8 text, NUL-padded, of this many bytes.
    Text(usize),
}

impl Ty {
    pub fn size(self) -> usize {
        match self {
            Ty::U64 | Ty::F64 => 8,
            Ty::U32 => 4,
            Ty::Text(n) => n,
        }
    }

    fn ros2(self) -> String {
        match self {
            Ty::U64 => "uint64".into(),
            Ty::F64 => "float64".into(),
            Ty::U32 => "uint32".into(),
            Ty::Text(n) => format!("uint8[{n}]"),
        }
    }
}

/// One recorded stream: its topic suffix, schema name and fields in layout order.
#[derive(Debug, Clone, Copy)]
pub struct Stream {
    pub suffix: &'static str,
    pub schema: &'static str,
    pub fields: &'static [(&'static str, Ty)],
    pub size: usize,
}

macro_rules! f {
    ($($name:ident : $ty:expr),* $(,)?) => { &[$((stringify!($name), $ty)),*] };
}

use Ty::*;

pub const ACCEL: Stream = Stream {
    suffix: AccelSample::SUFFIX,
    schema: "rig_msgs/msg/AccelSample",
    fields: f!(seq: U64, t_ns: U64, publish_mono_ns: U64, base_accel_mps2: F64, mass_accel_mps2: F64, version: U32, flags: U32),
    size: size_of::<AccelSample>(),
};

pub const COIL: Stream = Stream {
    suffix: CoilCommand::SUFFIX,
    schema: "rig_msgs/msg/CoilCommand",
    fields: f!(seq: U64, answers_seq: U64, sample_t_ns: U64, publish_mono_ns: U64, level: F64, version: U32, state: U32, reason: U32, stage: U32),
    size: size_of::<CoilCommand>(),
};

pub const TELEMETRY: Stream = Stream {
    suffix: Telemetry::SUFFIX,
    schema: "rig_msgs/msg/Telemetry",
    fields: f!(seq: U64, t_ns: U64, base_accel_mps2: F64, mass_accel_mps2: F64, mass_disp_m: F64,
        mass_vel_mps: F64, base_disp_m: F64, base_vel_mps: F64, rel_disp_m: F64, energy_j: F64,
        decay_ratio: F64, zeta_eq: F64, period_s: F64, coil_level: F64, compute_ns: U64,
        sample_age_ns: U64, switch_count: U64, lost_samples: U64, rejected_samples: U64,
        version: U32, stage: U32, coil_state: U32, mode: U32, flags: U32, fault: U32,
        coil_temperature_c: F64),
    size: size_of::<Telemetry>(),
};

pub const EVENTS: Stream = Stream {
    suffix: Event::SUFFIX,
    schema: "rig_msgs/msg/Event",
    fields: f!(seq: U64, sample_seq: U64, t_ns: U64, mono_ns: U64, value_a: F64, value_b: F64,
        version: U32, kind: U32, stage_from: U32, stage_to: U32, code: U32, coil: U32,
        text: Text(rig_protocol::EVENT_TEXT_LEN)),
    size: size_of::<Event>(),
};

pub const STATUS: Stream = Stream {
    suffix: RigStatus::SUFFIX,
    schema: "rig_msgs/msg/RigStatus",
    fields: f!(last_seq: U64, last_t_ns: U64, samples: U64, lost_samples: U64, rejected_samples: U64,
        switch_count: U64, events: U64, uptime_s: F64, sample_rate_hz: F64, sigma: F64,
        zeta_eq_theory: F64, zeta_eq_live: F64, actuation_delay_s: F64, delay_limit_s: F64, measured_delay_s: F64,
        compute_p99_ns: U64, compute_max_ns: U64, version: U32, stage: U32, mode: U32,
        coil_state: U32, armed: U32, fault: U32, samples_flowing: U32, realtime: U32,
        ident_f_on_hz: F64, ident_f_off_hz: F64, ident_sigma: F64, ident_zeta_on: F64,
        ident_zeta_off: F64, ident_zeta_eq: F64, ident_f_on_sd_hz: F64, ident_f_off_sd_hz: F64,
        ident_sigma_sd: F64, ident_switch_offset_s: F64, coil_temperature_c: F64,
        coil_power_w: F64, ident_samples: U64, ident_decays: U32, ident_flags: U32,
        thermal_state: U32, ident_refused: U32, sensor_health: U32, wait_fallbacks: U32),
    size: size_of::<RigStatus>(),
};

pub const TRUTH: Stream = Stream {
    suffix: SimTruth::SUFFIX,
    schema: "rig_msgs/msg/SimTruth",
    fields: f!(seq: U64, t_ns: U64, disp_m: F64, vel_mps: F64, accel_mps2: F64, base_disp_m: F64,
        base_vel_mps: F64, base_accel_mps2: F64, k_eff_npm: F64, coil_current_a: F64,
        secondary_disp_m: F64, secondary_vel_mps: F64, energy_j: F64, version: U32,
        coil_applied: U32, attached: U32, flags: U32),
    size: size_of::<SimTruth>(),
};

pub const DAQ: Stream = Stream {
    suffix: DaqStatus::SUFFIX,
    schema: "rig_msgs/msg/DaqStatus",
    fields: f!(seq: U64, mono_ns: U64, frames_ok: U64, crc_errors: U64, framing_errors: U64,
        seq_gaps: U64, bytes_read: U64, connects: U64, commands_written: U64, board_rate_hz: F64,
        version: U32, connected: U32, format: U32, board_protocol: U32),
    size: size_of::<DaqStatus>(),
};

pub const STREAMS: [Stream; 7] = [ACCEL, COIL, TELEMETRY, EVENTS, STATUS, TRUTH, DAQ];

/// The CDR encapsulation header: plain CDR, little-endian.
pub const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The channel of rigd's controller snapshots.
///
/// A snapshot's bytes are its own versioned, checksummed encoding (protocol/PROTOCOL.md
/// part 3, `rig_control::snapshot`), of any length up to a frame. They are stored as one
/// ROS 2 `uint8[]` (CDR: the encapsulation header, a u32 length, the bytes) so that every
/// channel of a recording stays `cdr` with a `ros2msg` schema, which ROS 2 tools and the
/// recordings' own check (`rig_tests::ros2::check_recording`) expect; what the bytes are is
/// said by the schema's comments and by the channel's metadata ([`SNAPSHOT_ENCODING`]).
pub struct SnapshotChannel {
    pub suffix: &'static str,
    pub schema: &'static str,
    pub schema_text: &'static str,
}

pub const SNAPSHOT: SnapshotChannel = SnapshotChannel {
    suffix: SnapshotFrame::SUFFIX,
    schema: "rig_msgs/msg/Snapshot",
    schema_text: "# A controller snapshot of rigd: the bytes of its own encoding, rig-snapshot-v1\n\
                  # (protocol/PROTOCOL.md part 3): the RIGSNAP magic, a 128-byte header, rigd's\n\
                  # effective configuration (TOML), the pipeline state (postcard), CRC-32.\n\
                  uint8[] data\n",
};

/// The snapshot channel's metadata key `encoding`: what its `data` bytes are.
pub const SNAPSHOT_ENCODING: &str = "rig-snapshot-v1";

/// The name of the metadata records of rigd's effective configuration. One is written when
/// the first snapshot arrives and one more whenever the configuration read from the
/// snapshots changes (an operator's `rigctl set`), each with the keys
/// - `toml`: the configuration, exactly what `rigd --print-config` prints, or `error`: why
///   the snapshot did not give it (damaged, or of a state format this rigctl cannot read);
/// - `log_time_ns`: the log time of the snapshot it was read from;
/// - `snapshot`: that snapshot's index among the recorded ones;
/// - `index`: the record's own index (0, 1, ...);
/// - `reason` and `rig`: from the snapshot's header, when it has one.
pub const CONFIG_METADATA: &str = "rigd_config";

/// A snapshot's bytes as stored on [`SNAPSHOT`]'s channel.
pub fn encode_snapshot(bytes: &[u8], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&CDR_HEADER);
    out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
}

/// The snapshot's bytes of a stored message (None if it is not one).
pub fn decode_snapshot(data: &[u8]) -> Option<&[u8]> {
    let (header, rest) = data.split_at_checked(4)?;
    let (len, bytes) = rest.split_at_checked(4)?;
    let len = u32::from_le_bytes(len.try_into().ok()?) as usize;
    (header == CDR_HEADER && bytes.len() == len).then_some(bytes)
}

impl Stream {
    /// The `ros2msg` schema text.
    pub fn schema_text(&self) -> String {
        self.fields
            .iter()
            .map(|(n, t)| format!("{} {n}\n", t.ros2()))
            .collect()
    }

    /// The stream of a recorded topic `/<rig>/<suffix>`.
    pub fn of_topic(topic: &str) -> Option<Stream> {
        let suffix = topic.rsplit('/').next()?;
        STREAMS.iter().copied().find(|s| s.suffix == suffix)
    }

    /// Byte offset of a field.
    pub fn offset(&self, name: &str) -> Option<(usize, Ty)> {
        let mut off = 0;
        for (n, t) in self.fields {
            if *n == name {
                return Some((off, *t));
            }
            off += t.size();
        }
        None
    }

    /// A numeric field of one message (CDR header included in `data`).
    pub fn get(&self, data: &[u8], name: &str) -> Option<f64> {
        let (off, ty) = self.offset(name)?;
        let b = data.get(4 + off..4 + off + ty.size())?;
        Some(match ty {
            Ty::U64 => u64::from_le_bytes(b.try_into().ok()?) as f64,
            Ty::F64 => f64::from_le_bytes(b.try_into().ok()?),
            Ty::U32 => u32::from_le_bytes(b.try_into().ok()?) as f64,
            Ty::Text(_) => return None,
        })
    }

    /// The fields of one message as CSV cells.
    pub fn csv_row(&self, data: &[u8]) -> Result<String> {
        if data.len() != 4 + self.size {
            bail!(
                "{}: message of {} bytes, expected {}",
                self.schema,
                data.len(),
                4 + self.size
            );
        }
        let mut cells = Vec::with_capacity(self.fields.len());
        let mut off = 4;
        for (_, t) in self.fields {
            let b = &data[off..off + t.size()];
            cells.push(match t {
                Ty::U64 => u64::from_le_bytes(b.try_into()?).to_string(),
                Ty::F64 => format!("{:e}", f64::from_le_bytes(b.try_into()?)),
                Ty::U32 => u32::from_le_bytes(b.try_into()?).to_string(),
                Ty::Text(_) => {
                    let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
                    let s = String::from_utf8_lossy(&b[..end]).replace('"', "\"\"");
                    format!("\"{s}\"")
                }
            });
            off += t.size();
        }
        Ok(cells.join(","))
    }

    pub fn csv_header(&self) -> String {
        self.fields
            .iter()
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(",")
    }
}

fn bytes_of<T: Topic>(value: &T) -> &[u8] {
    // SAFETY: every payload is #[repr(C)] with explicit padding fields, so all of its
    // size_of::<T>() bytes are initialised.
    unsafe { std::slice::from_raw_parts(value as *const T as *const u8, size_of::<T>()) }
}

/// A payload's bytes with the CDR header, ready to store.
pub fn encode<T: Topic>(value: &T, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&CDR_HEADER);
    out.extend_from_slice(bytes_of(value));
}

/// The same into a fixed buffer; returns the length (None if it does not fit).
pub fn encode_into<T: Topic>(value: &T, out: &mut [u8]) -> Option<usize> {
    let n = 4 + size_of::<T>();
    if out.len() < n {
        return None;
    }
    out[..4].copy_from_slice(&CDR_HEADER);
    out[4..n].copy_from_slice(bytes_of(value));
    Some(n)
}

/// A payload read back from stored bytes (CDR header included).
pub fn decode<T: Topic>(data: &[u8]) -> Option<T> {
    if data.len() != 4 + size_of::<T>() || data[..4] != CDR_HEADER {
        return None;
    }
    // SAFETY: the payloads consist of integers, floats and byte arrays, for which every bit
    // pattern is valid; the length was checked; read_unaligned copes with any alignment.
    Some(unsafe { std::ptr::read_unaligned(data[4..].as_ptr() as *const T) })
}

/// One recorded controller snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotMessage {
    /// The source time of the last sample the snapshot's state has taken, ns (its header's
    /// `last_t_ns`): the clock of the other streams' log times, so a snapshot sorts among
    /// the samples it follows.
    pub log_time: u64,
    /// rigd's CLOCK_MONOTONIC when it published the snapshot, ns.
    pub publish_time: u64,
    /// The snapshot in its own encoding (protocol/PROTOCOL.md part 3): what
    /// `rig_control::snapshot::decode` reads and `SnapshotFrame::of` carries.
    pub bytes: Vec<u8>,
}

/// One [`CONFIG_METADATA`] record: rigd's effective configuration from a snapshot on.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedConfig {
    /// The log time of the snapshot it was read from, ns (see [`SnapshotMessage::log_time`]).
    pub log_time: u64,
    /// The configuration text (`rigd --print-config`), or why the snapshot did not give it.
    pub toml: Result<String, String>,
}

/// All messages of a recording, grouped by stream suffix, in file order.
pub struct Recording {
    pub rig: String,
    pub messages: BTreeMap<&'static str, Vec<Vec<u8>>>,
    /// The recorder's metadata (`rigctl.recording`: counts, gaps, silences), every record
    /// but the configuration's.
    pub metadata: BTreeMap<String, String>,
    /// rigd's controller snapshots, in file order ([`Recording::snapshots`]).
    pub snapshots: Vec<SnapshotMessage>,
    /// rigd's configuration records, in file order ([`Recording::configs`]).
    pub configs: Vec<RecordedConfig>,
    /// Messages on the snapshot channel that were not a snapshot's `uint8[]`.
    damaged_snapshots: usize,
}

impl Recording {
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// [`Recording::load`] of a file already in memory; `name` labels the messages (the
    /// fuzz target `mcap_reader` feeds it arbitrary bytes).
    ///
    /// A recorder that was killed leaves its last chunk unwritten and no footer: what it did
    /// write is still read, up to where the file ends. No record may make the reader
    /// allocate more than the file holds: chunks decompress to at most the file's length,
    /// and a record whose length fields do not fit inside it is damage (the mcap crate would
    /// reserve a string's declared length, up to 4 GiB, before reading it).
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let mut rec = Self {
            rig: String::new(),
            messages: BTreeMap::new(),
            metadata: BTreeMap::new(),
            snapshots: Vec::new(),
            configs: Vec::new(),
            damaged_snapshots: 0,
        };
        let mut topics = BTreeMap::new();
        let mut read = 0usize;
        let mut records = Records::new(bytes);
        while let Some(record) = records.next_record() {
            let record = match record.and_then(|r| rec.take(&mut topics, r)) {
                Ok(r) => r,
                Err(e) if read > 0 => {
                    rig_runtime::say!(
                        "rigctl: {name} ends early after {read} messages ({e}): the recorder did not finish it"
                    );
                    break;
                }
                Err(e) => return Err(e.context(format!("{name}: not an MCAP recording"))),
            };
            read += record as usize;
        }
        if rec.damaged_snapshots > 0 {
            rig_runtime::say!(
                "rigctl: {name}: {} snapshot messages are not a uint8[] of CDR and were skipped",
                rec.damaged_snapshots
            );
        }
        Ok(rec)
    }

    /// Files one record: channels name topics, messages of the rig's streams are kept,
    /// metadata is collected. Returns whether it was a message.
    fn take(
        &mut self,
        topics: &mut BTreeMap<u16, String>,
        record: mcap::records::Record<'_>,
    ) -> Result<bool> {
        use mcap::records::Record;
        match record {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            Record::Metadata(m) if m.name == CONFIG_METADATA => {
                self.configs.push(RecordedConfig::of(m.metadata));
            }
            Record::Metadata(m) => self.metadata.extend(m.metadata),
            Record::Message { header, data } => {
                let topic = topics
                    .get(&header.channel_id)
                    .with_context(|| format!("message on unknown channel {}", header.channel_id))?;
                let stream = Stream::of_topic(topic);
                let snapshot = topic.rsplit('/').next() == Some(SNAPSHOT.suffix);
                if (stream.is_some() || snapshot) && self.rig.is_empty() {
                    let rig = topic.trim_start_matches('/').split('/').next();
                    self.rig = rig.unwrap_or_default().to_string();
                }
                if let Some(s) = stream {
                    let list = self.messages.entry(s.suffix).or_default();
                    list.push(data.into_owned());
                } else if snapshot {
                    match decode_snapshot(&data) {
                        Some(bytes) => self.snapshots.push(SnapshotMessage {
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            bytes: bytes.to_vec(),
                        }),
                        None => self.damaged_snapshots += 1,
                    }
                }
                return Ok(true);
            }
            _ => {}
        }
        Ok(false)
    }

    /// The payloads of one stream.
    pub fn decoded<T: Topic>(&self) -> Vec<T> {
        self.messages
            .get(T::SUFFIX)
            .map(|v| v.iter().filter_map(|d| decode::<T>(d)).collect())
            .unwrap_or_default()
    }

    /// rigd's controller snapshots in file order (which is the order rigd published them
    /// in); each one's bytes decode with `rig_control::snapshot::decode` and go back into a
    /// `SnapshotFrame` with `SnapshotFrame::of`. Empty for a recording made by an older
    /// rigctl or while no rigd ran.
    pub fn snapshots(&self) -> &[SnapshotMessage] {
        &self.snapshots
    }

    /// Every configuration record in file order: the configuration at the first snapshot,
    /// then each change (and each snapshot it could not be read from).
    pub fn configs(&self) -> &[RecordedConfig] {
        &self.configs
    }

    /// The configuration rigd had when the recording began (the first one read from a
    /// snapshot): what `rigd --config` takes to run as the recorded rigd did. None when no
    /// configuration was recorded.
    pub fn config(&self) -> Option<&str> {
        self.configs.iter().find_map(|c| c.toml.as_deref().ok())
    }

    /// The configurations rigd ran with, in order: (log time of the snapshot it was first
    /// read from, text), each one different from the one before (a record written after an
    /// unreadable snapshot that repeats the configuration before it is no change).
    pub fn config_history(&self) -> Vec<(u64, &str)> {
        let mut out: Vec<(u64, &str)> = Vec::new();
        for c in &self.configs {
            if let Ok(text) = c.toml.as_deref()
                && out.last().is_none_or(|l| l.1 != text)
            {
                out.push((c.log_time, text));
            }
        }
        out
    }

    /// The configuration in force at `log_time` (ns, the clock of the samples' `t_ns`): the
    /// last one read from a snapshot at or before it, else the first one.
    pub fn config_at(&self, log_time: u64) -> Option<&str> {
        self.configs
            .iter()
            .rev()
            .filter(|c| c.log_time <= log_time)
            .find_map(|c| c.toml.as_deref().ok())
            .or_else(|| self.config())
    }
}

impl RecordedConfig {
    /// A record's keys (see [`CONFIG_METADATA`]); a record without `toml` holds its
    /// `error`, or says that it holds neither.
    fn of(mut keys: BTreeMap<String, String>) -> Self {
        let log_time = keys
            .get("log_time_ns")
            .and_then(|t| t.parse().ok())
            .unwrap_or(0);
        let toml = match (keys.remove("toml"), keys.remove("error")) {
            (Some(text), _) => Ok(text),
            (None, Some(e)) => Err(e),
            (None, None) => Err("the record holds neither a configuration nor an error".into()),
        };
        Self { log_time, toml }
    }
}

/// The records of an MCAP file in memory, chunks decompressed (the mcap crate's sans-I/O
/// reader, bounded by the file's length), each checked by [`fields_fit`] before parsing.
struct Records<'a> {
    reader: mcap::sans_io::LinearReader,
    rest: &'a [u8],
}

impl<'a> Records<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(bytes.len());
        Self {
            reader: mcap::sans_io::LinearReader::new_with_options(options),
            rest: bytes,
        }
    }

    fn next_record(&mut self) -> Option<Result<mcap::records::Record<'static>>> {
        use mcap::sans_io::LinearReadEvent;
        loop {
            match self.reader.next_event()? {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.rest.len());
                    self.reader.insert(n).copy_from_slice(&self.rest[..n]);
                    self.reader.notify_read(n);
                    self.rest = &self.rest[n..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    if !fields_fit(opcode, data) {
                        return Some(Err(anyhow::anyhow!(
                            "record {opcode:#04x} of {} bytes with a length field beyond its end",
                            data.len()
                        )));
                    }
                    let parsed = mcap::parse_record(opcode, data).map(|r| r.into_owned());
                    return Some(parsed.map_err(anyhow::Error::new));
                }
                Err(e) => return Some(Err(anyhow::Error::new(e))),
            }
        }
    }
}

/// A record field, as far as the length checks need the layouts (MCAP specification).
#[derive(Clone, Copy)]
enum Field {
    Fixed(usize),
    /// u32 length, UTF-8.
    Str,
    /// u32 or u64 length, bytes.
    Bytes32,
    Bytes64,
    /// u32 length of key-value string pairs.
    StrMap,
    /// u32 length of fixed-size entries.
    Array,
}

fn layout(opcode: u8) -> &'static [Field] {
    use Field::*;
    match opcode {
        0x01 => &[Str, Str],                                   // header
        0x03 => &[Fixed(2), Str, Str, Bytes32],                // schema
        0x04 => &[Fixed(4), Str, Str, StrMap],                 // channel
        0x06 => &[Fixed(28), Str, Bytes64],                    // chunk
        0x07 => &[Fixed(2), Array],                            // message index
        0x08 => &[Fixed(32), Array, Fixed(8), Str, Fixed(16)], // chunk index
        0x09 => &[Fixed(16), Str, Str, Bytes64, Fixed(4)],     // attachment
        0x0A => &[Fixed(40), Str, Str],                        // attachment index
        0x0B => &[Fixed(42), Array],                           // statistics
        0x0C => &[Str, StrMap],                                // metadata
        0x0D => &[Fixed(16), Str],                             // metadata index
        _ => &[], // fixed fields, or the rest of the record (message data)
    }
}

/// Splits `n` bytes off the front of `body`.
fn skip<'a>(body: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
    let (head, tail) = (body.get(..n)?, body.get(n..)?);
    *body = tail;
    Some(head)
}

/// A u32- or u64-prefixed run of bytes that lies inside `body`.
fn prefixed<'a>(body: &mut &'a [u8], wide: bool) -> Option<&'a [u8]> {
    let len = if wide {
        u64::from_le_bytes(skip(body, 8)?.try_into().ok()?)
    } else {
        u64::from(u32::from_le_bytes(skip(body, 4)?.try_into().ok()?))
    };
    skip(body, usize::try_from(len).ok()?)
}

/// Whether every length field of the record lies inside it.
fn fields_fit(opcode: u8, mut body: &[u8]) -> bool {
    layout(opcode).iter().all(|f| match *f {
        Field::Fixed(n) => skip(&mut body, n).is_some(),
        Field::Str | Field::Bytes32 | Field::Array => prefixed(&mut body, false).is_some(),
        Field::Bytes64 => prefixed(&mut body, true).is_some(),
        Field::StrMap => prefixed(&mut body, false).is_some_and(|mut map| {
            while !map.is_empty() {
                if prefixed(&mut map, false).is_none() || prefixed(&mut map, false).is_none() {
                    return false;
                }
            }
            true
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the fuzz target mcap_reader: a header record whose profile string claims
    /// 4 GiB made the mcap crate reserve them; now it is a damaged file, refused.
    #[test]
    fn a_string_longer_than_its_record_is_damage_not_an_allocation() {
        let mut file = b"\x89MCAP0\r\n".to_vec();
        file.push(0x01); // header record
        file.extend_from_slice(&8u64.to_le_bytes());
        file.extend_from_slice(&u32::MAX.to_le_bytes()); // profile: "4 GiB"
        file.extend_from_slice(&0u32.to_le_bytes()); // library: ""
        let Err(e) = Recording::from_bytes(&file, "evil.mcap") else {
            panic!("accepted");
        };
        assert!(
            format!("{e:#}").contains("length field beyond its end"),
            "{e:#}"
        );
        // The same header with an honest profile is read (an empty recording).
        let end = file.len();
        file[17..21].copy_from_slice(&0u32.to_le_bytes());
        file[9..17].copy_from_slice(&8u64.to_le_bytes());
        assert!(Recording::from_bytes(&file[..end], "ok.mcap").is_ok());
        assert!(fields_fit(0x01, &file[17..25]));
        assert!(!fields_fit(0x04, &[0; 5]));
    }

    #[test]
    fn stream_layouts_match_the_payloads() {
        for s in STREAMS {
            let total: usize = s.fields.iter().map(|f| f.1.size()).sum();
            assert_eq!(total, s.size, "{}", s.schema);
        }
        assert_eq!(
            TELEMETRY.offset("rel_disp_m").unwrap().0,
            core::mem::offset_of!(Telemetry, rel_disp_m)
        );
        assert_eq!(
            TELEMETRY.offset("fault").unwrap().0,
            core::mem::offset_of!(Telemetry, fault)
        );
        assert_eq!(
            EVENTS.offset("text").unwrap().0,
            core::mem::offset_of!(Event, text)
        );
        assert_eq!(
            TRUTH.offset("flags").unwrap().0,
            core::mem::offset_of!(SimTruth, flags)
        );
        assert_eq!(
            STATUS.offset("samples_flowing").unwrap().0,
            core::mem::offset_of!(RigStatus, samples_flowing)
        );
        assert_eq!(
            COIL.offset("stage").unwrap().0,
            core::mem::offset_of!(CoilCommand, stage)
        );
        assert_eq!(
            DAQ.offset("board_protocol").unwrap().0,
            core::mem::offset_of!(DaqStatus, board_protocol)
        );
    }

    #[test]
    fn encode_decode_and_field_access() {
        let t = Telemetry {
            seq: 42,
            rel_disp_m: -1.5e-4,
            stage: 3,
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode(&t, &mut buf);
        assert_eq!(decode::<Telemetry>(&buf), Some(t));
        assert_eq!(TELEMETRY.get(&buf, "seq"), Some(42.0));
        assert_eq!(TELEMETRY.get(&buf, "rel_disp_m"), Some(-1.5e-4));
        assert_eq!(TELEMETRY.get(&buf, "stage"), Some(3.0));
        let row = TELEMETRY.csv_row(&buf).unwrap();
        assert_eq!(row.split(',').count(), TELEMETRY.fields.len());
        assert!(
            TELEMETRY
                .schema_text()
                .starts_with("uint64 seq\nuint64 t_ns\nfloat64 base_accel_mps2\n")
        );
        let mut e = Event::default();
        rig_protocol::write_text(&mut e.text, "a \"quoted\" text");
        encode(&e, &mut buf);
        assert!(
            EVENTS
                .csv_row(&buf)
                .unwrap()
                .ends_with("\"a \"\"quoted\"\" text\"")
        );
    }
}
