//! `rigctl record`: samples, telemetry, coil commands, events, status and simulator truth to
//! MCAP. A reader thread drains the iceoryx2 subscribers into a bounded queue; the writer
//! (this thread) compresses and writes. Nothing is dropped silently: every stream's sequence
//! numbers are checked, and the gaps are printed and written into the file's metadata.
//!
//! rigd's controller snapshots (`<rig>/snapshot`, up to 32 KiB each at 10 Hz) take a path of
//! their own: the reader copies each one's bytes in use into a buffer of its own size on a
//! short bounded queue ([`Snap`]), so the per-sample queue's messages stay small. The writer
//! stores them on their channel ([`mcapfmt::SNAPSHOT`]) and writes rigd's effective
//! configuration, read from them, into the file's metadata ([`mcapfmt::CONFIG_METADATA`]):
//! at the first snapshot and at every change. A recording then knows the configuration that
//! made it (docs/architecture.md, *State that outlives a rigd*).

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use crossbeam::channel::{Receiver, RecvTimeoutError, Sender, bounded};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use rig_control::snapshot::{self, SnapshotError};
use rig_protocol::{
    AccelSample, CoilCommand, ControlOp, DaqStatus, Event, RigName, RigStatus, SimTruth,
    SnapshotFrame, Telemetry, Topic, service::RECORDER_BUFFER,
};
use rig_runtime::lifecycle::{self, Flow, OpenError, Task, node, subscriber};
use rig_runtime::{RigNode, mono_ns};
use serde_json::json;

use crate::ctl::Ctl;
use crate::mcapfmt;

#[derive(Debug, clap::Args, Clone)]
pub struct RecordArgs {
    /// Output file (.mcap).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// With --zenoh: every live rig whose name matches (`bench-*`, `*` for all), one file
    /// each, `<rig>.mcap` in the directory --out.
    #[arg(long, value_name = "PATTERN")]
    pub rigs: Option<String>,
}

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// The largest recorded message: CDR header and the largest payload.
const MAX_MSG: usize = 4 + max(
    max(size_of::<Event>(), size_of::<Telemetry>()),
    max(
        max(size_of::<RigStatus>(), size_of::<SimTruth>()),
        size_of::<DaqStatus>(),
    ),
);

/// One message on its way from the reader to the writer: fixed size, no allocation. `data`
/// holds the CDR encoding of the recordings (header and payload), `stream` indexes
/// [`mcapfmt::STREAMS`].
#[derive(Clone, Copy)]
pub(crate) struct Msg {
    pub stream: usize,
    pub log_time: u64,
    pub publish_time: u64,
    pub len: usize,
    pub data: [u8; MAX_MSG],
}

impl Msg {
    /// The largest CDR message a `Msg` holds.
    pub const CAPACITY: usize = MAX_MSG;

    pub fn cdr(&self) -> &[u8] {
        &self.data[..self.len]
    }

    /// A message of stored bytes (`cdr.len()` ≤ [`Msg::CAPACITY`]), as received from a bridge.
    pub fn from_cdr(stream: usize, cdr: &[u8], log_time: u64, publish_time: u64) -> Self {
        let mut data = [0u8; MAX_MSG];
        data[..cdr.len()].copy_from_slice(cdr);
        Self {
            stream,
            log_time,
            publish_time,
            len: cdr.len(),
            data,
        }
    }
}

impl Msg {
    fn of<T: Topic>(stream: usize, v: &T, log_time: u64) -> Self {
        let mut data = [0u8; MAX_MSG];
        let len = mcapfmt::encode_into(v, &mut data).expect("every recorded payload fits");
        Self {
            stream,
            log_time,
            publish_time: mono_ns(),
            len,
            data,
        }
    }
}

/// One controller snapshot on its way from the reader to the writer: the frame's bytes in
/// use, never the whole frame.
pub(crate) struct Snap {
    /// rigd's CLOCK_MONOTONIC at publish, ns.
    pub mono_ns: u64,
    pub bytes: Vec<u8>,
}

/// Snapshots the writer may lag behind by: 6 s of rigd's 10 Hz, 2 MiB at most.
pub(crate) const SNAP_QUEUE: usize = 64;

/// The reader's counts of the snapshots.
#[derive(Debug, Default, Clone, Copy)]
pub struct SnapshotCount {
    pub received: u64,
    /// Found the writer's queue full ([`SNAP_QUEUE`]): not recorded, and said so.
    pub dropped: u64,
}

/// What the reader counted: every stream's counters and the snapshots'.
#[derive(Debug, Clone)]
pub struct ReaderCounts {
    pub streams: [StreamCount; 7],
    pub snapshots: SnapshotCount,
    /// A recording from Zenoh: what the network lost, against the bridge's numbers.
    pub network: Option<crate::lab::remote::NetworkCounts>,
}

/// Per-stream counters of the reader.
#[derive(Debug, Default, Clone, Copy)]
pub struct StreamCount {
    pub messages: u64,
    pub gaps: u64,
    /// The publisher started again (its sequence numbers went back: a restarted process).
    pub restarts: u64,
    /// Telemetry: samples rigd skipped as too old (its `samples-skipped` events); the jumps
    /// they leave in the telemetry's sequence are not the recorder's loss.
    pub skipped: u64,
    last_seq: Option<u64>,
    last_lost: u64,
    last_mono: u64,
}

/// A stream that was flowing and went quiet for longer than this is a silence worth
/// recording (its publisher stopped, stalled or died); 10 Hz status streams are not judged.
const SILENCE_NS: u64 = 200_000_000;

/// A silence on one stream: from the last message before it to the first after, mono ns.
#[derive(Debug, Clone, Copy)]
pub struct Silence {
    pub stream: usize,
    pub from_ns: u64,
    pub to_ns: u64,
}

impl StreamCount {
    /// A message arrived at `now`; returns the silence it ended, if any.
    fn arrived(&mut self, stream: usize, now: u64) -> Option<Silence> {
        let last = self.last_mono;
        self.last_mono = now;
        (last != 0 && now.saturating_sub(last) > SILENCE_NS).then_some(Silence {
            stream,
            from_ns: last,
            to_ns: now,
        })
    }

    fn seq(&mut self, seq: u64) {
        self.messages += 1;
        if let Some(last) = self.last_seq {
            if seq > last + 1 {
                self.gaps += seq - last - 1;
            } else if seq + DUPLICATE_WINDOW < last || (seq == 0 && last > 0) {
                // Not a late duplicate: a new session of the publisher.
                self.restarts += 1;
                self.last_seq = Some(seq);
                return;
            }
        }
        self.last_seq = Some(self.last_seq.map_or(seq, |l| l.max(seq)));
    }

    /// Telemetry: a jump in seq that rigd itself counted as lost samples is not the
    /// recorder's loss. Returns the jump's unexplained part (first, last seq missing), which
    /// is the recorder's loss unless rigd's events say it skipped those samples
    /// ([`Skips::settle`]): the event comes after the telemetry that follows the jump.
    /// `after_silence`: the stream had been quiet; a jump in seq then is rigd not having
    /// run (stopped, restarted), not a loss of the recorder's.
    fn telemetry(&mut self, seq: u64, lost: u64, after_silence: bool) -> Option<(u64, u64)> {
        self.messages += 1;
        let mut jump = None;
        if let Some(last) = self.last_seq {
            if lost < self.last_lost || seq + DUPLICATE_WINDOW < last || after_silence {
                // rigd started again (its counters restarted) or the source did.
                self.restarts += 1;
            } else if seq > last + 1 {
                let upstream = lost.saturating_sub(self.last_lost);
                let missing = (seq - last - 1).saturating_sub(upstream);
                jump = (missing > 0).then(|| (seq - missing, seq - 1));
            }
        }
        self.last_seq = Some(seq);
        self.last_lost = lost;
        jump
    }
}

/// Samples of the telemetry's `jumps` (first, last seq missing) that none of rigd's
/// `skipped` ranges covers: the subscriber's own loss.
pub fn uncovered(jumps: &[(u64, u64)], skipped: &[(u64, u64)]) -> u64 {
    jumps
        .iter()
        .map(|&(a, b)| {
            let covered: u64 = skipped
                .iter()
                .filter(|r| r.1 >= a && r.0 <= b)
                .map(|r| r.1.min(b) - r.0.max(a) + 1)
                .sum();
            (b - a + 1).saturating_sub(covered)
        })
        .sum()
}

/// The telemetry's unexplained jumps and rigd's skipped-sample ranges, matched at the end.
#[derive(Debug, Default)]
struct Skips {
    jumps: Vec<(u64, u64)>,
    skipped: Vec<(u64, u64)>,
}

/// Jumps and ranges kept; past this many, a jump counts as the recorder's loss at once (a
/// recording with that many is broken anyway) and no more ranges are kept.
const SKIPS_KEPT: usize = 100_000;

impl Skips {
    fn jump(&mut self, count: &mut StreamCount, j: (u64, u64)) {
        if self.jumps.len() < SKIPS_KEPT {
            self.jumps.push(j);
        } else {
            count.gaps += j.1 - j.0 + 1;
        }
    }

    fn event(&mut self, e: &Event) {
        if let Some(r) = e.skipped_range()
            && self.skipped.len() < SKIPS_KEPT
        {
            self.skipped.push(r);
        }
    }

    /// Adds to the telemetry's gaps the part of each jump no skip range covers, and its
    /// skipped count.
    fn settle(&mut self, count: &mut StreamCount) {
        count.gaps += uncovered(&self.jumps, &self.skipped);
        count.skipped += self.skipped.iter().map(|r| r.1 - r.0 + 1).sum::<u64>();
        self.jumps.clear();
        self.skipped.clear();
    }
}

/// Sequence numbers this far back are a restart, not a reordering (rigd's own window).
const DUPLICATE_WINDOW: u64 = 1024;

pub(crate) const NAMES: [&str; 7] = [
    "accel",
    "coil",
    "telemetry",
    "events",
    "status",
    "truth",
    "daq_status",
];

/// A recorder's accounting of what arrives, whatever it arrives by (iceoryx2 here, Zenoh in
/// [`crate::lab::remote`]): every stream's messages, gaps and restarts, the silences (sent
/// to the writer as they end), and the telemetry's jumps settled against rigd's skips.
pub(crate) struct Accounting {
    counts: [StreamCount; 7],
    skips: Skips,
    silences: Sender<Silence>,
}

impl Accounting {
    pub fn new(silences: Sender<Silence>) -> Self {
        Self {
            counts: [StreamCount::default(); 7],
            skips: Skips::default(),
            silences,
        }
    }

    /// Stream `i` had a message; true if it ended a silence (which goes to the writer).
    fn heard(&mut self, i: usize) -> bool {
        match self.counts[i].arrived(i, mono_ns()) {
            Some(s) => {
                let _ = self.silences.try_send(s);
                true
            }
            None => false,
        }
    }

    pub fn accel(&mut self, seq: u64) {
        self.counts[0].seq(seq);
        let _ = self.heard(0);
    }

    pub fn coil(&mut self) {
        self.counts[1].messages += 1;
        let _ = self.heard(1);
    }

    pub fn telemetry(&mut self, seq: u64, lost_samples: u64) {
        let after_silence = self.heard(2);
        if let Some(j) = self.counts[2].telemetry(seq, lost_samples, after_silence) {
            self.skips.jump(&mut self.counts[2], j);
        }
    }

    pub fn event(&mut self, e: &Event) {
        self.counts[3].seq(e.seq);
        self.skips.event(e);
    }

    pub fn status(&mut self) {
        self.counts[4].messages += 1;
    }

    pub fn truth(&mut self, seq: u64) {
        self.counts[5].seq(seq);
    }

    pub fn daq(&mut self) {
        self.counts[6].messages += 1;
    }

    /// A message of stream `i` as the recordings store it (CDR); false if its bytes are
    /// not one of that stream (not counted).
    pub fn recorded(&mut self, i: usize, cdr: &[u8]) -> bool {
        use crate::mcapfmt::decode;
        match i {
            0 => decode::<AccelSample>(cdr).map(|s| self.accel(s.seq)),
            1 => decode::<CoilCommand>(cdr).map(|_| self.coil()),
            2 => decode::<Telemetry>(cdr).map(|s| self.telemetry(s.seq, s.lost_samples)),
            3 => decode::<Event>(cdr).map(|e| self.event(&e)),
            4 => decode::<RigStatus>(cdr).map(|_| self.status()),
            5 => decode::<SimTruth>(cdr).map(|s| self.truth(s.seq)),
            6 => decode::<DaqStatus>(cdr).map(|_| self.daq()),
            _ => None,
        }
        .is_some()
    }

    /// The counts at the end, the telemetry's jumps settled.
    pub fn settle(mut self) -> [StreamCount; 7] {
        self.skips.settle(&mut self.counts[2]);
        self.counts
    }
}

/// The recorder's reader as a [`Task`]: drains every subscriber into the writer's queue,
/// counting each stream's messages, gaps, restarts and silences.
pub(crate) struct Reader {
    accel: Subscriber<ipc::Service, AccelSample, ()>,
    coil: Subscriber<ipc::Service, CoilCommand, ()>,
    tele: Subscriber<ipc::Service, Telemetry, ()>,
    events: Subscriber<ipc::Service, Event, ()>,
    status: Subscriber<ipc::Service, RigStatus, ()>,
    truth: Subscriber<ipc::Service, SimTruth, ()>,
    daq: Subscriber<ipc::Service, DaqStatus, ()>,
    _node: RigNode,
    acct: Accounting,
    tx: Sender<Msg>,
    /// The snapshots' subscriber and queue: only for a recorder (`rigctl serve` does not
    /// forward them).
    snapshots: Option<(Subscriber<ipc::Service, SnapshotFrame, ()>, Sender<Snap>)>,
    snapshot_count: SnapshotCount,
    idle_turns: u32,
}

/// A recorder's subscriber: the largest buffer the service allows (at most
/// [`RECORDER_BUFFER`]) and `history` samples of the publisher's history.
fn recorder_subscriber<T: Topic>(
    node: &RigNode,
    history: usize,
) -> Result<Subscriber<ipc::Service, T, ()>, OpenError> {
    let buffer = T::SETTINGS.subscriber_max_buffer_size.min(RECORDER_BUFFER);
    subscriber::<T>(node, buffer, Some(history))
}

impl Reader {
    fn open(
        rig: &RigName,
        node_name: &str,
        tx: Sender<Msg>,
        silences: Sender<Silence>,
        snapshots: Option<Sender<Snap>>,
    ) -> Result<Self, OpenError> {
        let node = node(rig, node_name)?;
        // History 1: the last snapshot rigd published arrives at once, whenever it was.
        let snapshots = match snapshots {
            Some(tx) => Some((recorder_subscriber(&node, 1)?, tx)),
            None => None,
        };
        Ok(Self {
            accel: recorder_subscriber(&node, 0)?,
            coil: recorder_subscriber(&node, 0)?,
            tele: recorder_subscriber(&node, 0)?,
            events: recorder_subscriber(&node, <Event as Topic>::SETTINGS.history_size)?,
            status: recorder_subscriber(&node, 1)?,
            truth: recorder_subscriber(&node, 0)?,
            daq: recorder_subscriber(&node, 1)?,
            _node: node,
            acct: Accounting::new(silences),
            tx,
            snapshots,
            snapshot_count: SnapshotCount::default(),
            idle_turns: 0,
        })
    }

    /// Takes what every subscriber holds; returns how many messages.
    fn drain(&mut self) -> usize {
        self.drain_counting().0
    }

    /// Takes what every subscriber holds; returns how many messages, and how many of them
    /// came on the per-sample streams (accel, coil, telemetry, truth).
    fn drain_counting(&mut self) -> (usize, usize) {
        let mut n = 0;
        while let Ok(Some(s)) = self.accel.receive() {
            self.acct.accel(s.seq);
            let _ = self.tx.send(Msg::of(0, &*s, s.t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.coil.receive() {
            self.acct.coil();
            let _ = self.tx.send(Msg::of(1, &*s, s.sample_t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.tele.receive() {
            self.acct.telemetry(s.seq, s.lost_samples);
            let _ = self.tx.send(Msg::of(2, &*s, s.t_ns));
            n += 1;
        }
        let per_sample = n;
        while let Ok(Some(s)) = self.events.receive() {
            self.acct.event(&s);
            let _ = self.tx.send(Msg::of(3, &*s, s.t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.status.receive() {
            self.acct.status();
            let _ = self.tx.send(Msg::of(4, &*s, s.last_t_ns));
            n += 1;
        }
        let mut truth = 0;
        while let Ok(Some(s)) = self.truth.receive() {
            self.acct.truth(s.seq);
            let _ = self.tx.send(Msg::of(5, &*s, s.t_ns));
            n += 1;
            truth += 1;
        }
        while let Ok(Some(s)) = self.daq.receive() {
            self.acct.daq();
            let _ = self.tx.send(Msg::of(6, &*s, s.mono_ns));
            n += 1;
        }
        if let Some((sub, tx)) = &self.snapshots {
            while let Ok(Some(s)) = sub.receive() {
                self.snapshot_count.received += 1;
                // The writer may fall behind, but a snapshot must not hold up the samples
                // behind it: one that finds the queue full is counted, not waited for.
                let frame: &SnapshotFrame = &s;
                let snap = Snap {
                    mono_ns: frame.mono_ns,
                    bytes: frame.payload().to_vec(),
                };
                if tx.try_send(snap).is_err() {
                    self.snapshot_count.dropped += 1;
                }
                n += 1;
            }
        }
        (n, per_sample + truth)
    }
}

impl Task for Reader {
    type Ready = ();
    type Error = Infallible;
    /// Every stream's counters and the snapshots'.
    type Output = ReaderCounts;

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, Infallible> {
        // 0.5 ms while samples flow (the buffers hold far more), 5 ms once the per-sample
        // streams have been quiet for 50 ms: a recorder whose source is gone costs next to
        // nothing. rigd's status (10 Hz) and events go on then and must not keep it fast.
        if self.drain_counting().1 == 0 {
            self.idle_turns = self.idle_turns.saturating_add(1);
            std::thread::sleep(if self.idle_turns > 100 {
                Duration::from_millis(5)
            } else {
                Duration::from_micros(500)
            });
        } else {
            self.idle_turns = 0;
        }
        Ok(Flow::Continue)
    }

    /// What arrived before the stop is recorded too: drains until the subscribers are empty.
    fn safe(mut self) -> ReaderCounts {
        while self.drain() > 0 {}
        ReaderCounts {
            streams: self.acct.settle(),
            snapshots: self.snapshot_count,
            network: None,
        }
    }
}

type McapWriter = mcap::Writer<BufWriter<File>>;

/// The channel ids of a recording: one per stream, and the snapshots'.
struct Channels {
    streams: [u16; 7],
    snapshot: u16,
}

/// Creates the MCAP file with one channel per stream; returns the writer and the channel ids.
fn create_file(rig: &RigName, out: &Path) -> Result<(McapWriter, Channels)> {
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    start_file(rig, BufWriter::with_capacity(1 << 20, file))
}

/// [`create_file`] into any writer.
fn start_file<W: Write + Seek>(rig: &RigName, out: W) -> Result<(mcap::Writer<W>, Channels)> {
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .chunk_size(Some(1 << 20))
        .library(format!("rigctl {}", env!("CARGO_PKG_VERSION")));
    let mut w = opts
        .create(out)
        .map_err(|e| anyhow!("cannot start the MCAP file: {e}"))?;
    let mut streams = [0u16; 7];
    for (i, s) in mcapfmt::STREAMS.iter().enumerate() {
        let schema = w.add_schema(s.schema, "ros2msg", s.schema_text().as_bytes())?;
        streams[i] = w.add_channel(
            schema,
            &format!("/{}/{}", rig.as_str(), s.suffix),
            "cdr",
            &BTreeMap::new(),
        )?;
    }
    let s = &mcapfmt::SNAPSHOT;
    let schema = w.add_schema(s.schema, "ros2msg", s.schema_text.as_bytes())?;
    let about = BTreeMap::from([
        (
            "encoding".to_string(),
            mcapfmt::SNAPSHOT_ENCODING.to_string(),
        ),
        (
            "specification".to_string(),
            "protocol/PROTOCOL.md part 3".to_string(),
        ),
    ]);
    let snapshot = w.add_channel(
        schema,
        &format!("/{}/{}", rig.as_str(), s.suffix),
        "cdr",
        &about,
    )?;
    Ok((w, Channels { streams, snapshot }))
}

/// The writer's side of the snapshots: their channel, and rigd's configuration as read from
/// them, written as a metadata record at the first snapshot and at every change.
#[derive(Default)]
struct Snapshots {
    written: u64,
    /// The last configuration text recorded.
    config: Option<String>,
    /// Some while the last configuration record was an error: its kind. A run of snapshots
    /// that fail alike is one record, not ten a second (a checksum error's numbers differ
    /// from one snapshot to the next).
    failing: Option<std::mem::Discriminant<SnapshotError>>,
    records: u64,
    /// Changes of the configuration text after the first.
    changes: u64,
    /// Snapshots the configuration could not be read from.
    unreadable: u64,
    buf: Vec<u8>,
}

/// The file being written: its channels, their sequence numbers, the snapshots' state.
struct Sink<W: Write + Seek> {
    w: mcap::Writer<W>,
    channels: Channels,
    sequence: [u32; 7],
    snapshots: Snapshots,
    /// The latest log time written: the time of a snapshot whose header is unreadable.
    last_log_time: u64,
    messages: u64,
}

impl<W: Write + Seek> Sink<W> {
    fn new((w, channels): (mcap::Writer<W>, Channels)) -> Self {
        Self {
            w,
            channels,
            sequence: [0; 7],
            snapshots: Snapshots::default(),
            last_log_time: 0,
            messages: 0,
        }
    }

    fn message(&mut self, m: &Msg) -> Result<()> {
        let header = mcap::records::MessageHeader {
            channel_id: self.channels.streams[m.stream],
            sequence: self.sequence[m.stream],
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        self.sequence[m.stream] = self.sequence[m.stream].wrapping_add(1);
        self.w.write_to_known_channel(&header, m.cdr())?;
        self.last_log_time = self.last_log_time.max(m.log_time);
        self.messages += 1;
        Ok(())
    }

    /// Stores a snapshot, logged at the source time of its last sample (its header's
    /// `last_t_ns`, the clock of the other streams' log times; the status stream is logged
    /// the same way), and records rigd's configuration if it is the first or has changed.
    fn snapshot(&mut self, snap: &Snap) -> Result<()> {
        let header = snapshot::decode_header(&snap.bytes);
        let log_time = header.as_ref().map_or(self.last_log_time, |h| h.last_t_ns);
        let index = self.snapshots.written;
        mcapfmt::encode_snapshot(&snap.bytes, &mut self.snapshots.buf);
        let message = mcap::records::MessageHeader {
            channel_id: self.channels.snapshot,
            sequence: index as u32,
            log_time,
            publish_time: snap.mono_ns,
        };
        self.w
            .write_to_known_channel(&message, &self.snapshots.buf)?;
        self.snapshots.written += 1;
        self.messages += 1;
        self.last_log_time = self.last_log_time.max(log_time);

        let config = snapshot::decode(&snap.bytes).map(|s| s.config_toml);
        let s = &mut self.snapshots;
        let unchanged = match &config {
            Ok(text) => s.failing.is_none() && s.config.as_ref() == Some(text),
            Err(e) => {
                s.unreadable += 1;
                s.failing == Some(std::mem::discriminant(e))
            }
        };
        if unchanged {
            return Ok(());
        }
        let mut md = BTreeMap::from([
            ("index".to_string(), s.records.to_string()),
            ("log_time_ns".to_string(), log_time.to_string()),
            ("snapshot".to_string(), index.to_string()),
        ]);
        if let Ok(h) = &header {
            md.insert("reason".into(), h.reason.as_str().into());
            md.insert("rig".into(), h.rig.clone());
        }
        match config {
            Ok(text) => {
                match &s.config {
                    None => rig_runtime::say!("rigctl: rigd's configuration recorded"),
                    Some(last) if *last != text => {
                        s.changes += 1;
                        rig_runtime::say!(
                            "rigctl: rigd's configuration changed (snapshot {index}); recorded"
                        );
                    }
                    Some(_) => {}
                }
                md.insert("toml".into(), text.clone());
                s.config = Some(text);
                s.failing = None;
            }
            Err(e) => {
                let text = format!("snapshot {index} does not give the configuration: {e}");
                rig_runtime::say!("rigctl: {text} (its bytes are recorded)");
                md.insert("error".into(), text);
                s.failing = Some(std::mem::discriminant(&e));
            }
        }
        s.records += 1;
        self.w.write_metadata(&mcap::records::Metadata {
            name: mcapfmt::CONFIG_METADATA.into(),
            metadata: md,
        })?;
        Ok(())
    }
}

/// Writes the reader's messages and snapshots until it is over (its queue disconnects);
/// sets `stop` when the duration has passed. Silences are printed as they are reported.
/// Returns the silences.
fn write_messages<W: Write + Seek>(
    sink: &mut Sink<W>,
    rx: &Receiver<Msg>,
    snaps: Option<&Receiver<Snap>>,
    silences: &Receiver<Silence>,
    stop: &AtomicBool,
    duration: Option<f64>,
) -> Result<Vec<Silence>> {
    let started = Instant::now();
    let mut out = Vec::new();
    loop {
        if let Some(d) = duration
            && started.elapsed().as_secs_f64() >= d
        {
            stop.store(true, Ordering::Relaxed);
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => sink.message(&m)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        for s in snaps.into_iter().flat_map(Receiver::try_iter) {
            sink.snapshot(&s)?;
        }
        while let Ok(s) = silences.try_recv() {
            rig_runtime::say!(
                "rigctl: {} was silent for {:.0} ms (its publisher stopped, stalled or restarted)",
                NAMES[s.stream],
                (s.to_ns - s.from_ns) as f64 / 1e6
            );
            out.push(s);
        }
    }
    // The reader is gone: what it queued last (rigd's shutdown snapshot) is written too.
    for s in snaps.into_iter().flat_map(Receiver::try_iter) {
        sink.snapshot(&s)?;
    }
    Ok(out)
}

/// The recording's metadata: per-stream counts, gaps, restarts, the silences and the
/// snapshots' counts. Returns the recorder's gaps in all (accel's are the source's, not the
/// recorder's).
fn write_metadata<W: Write + Seek>(
    sink: &mut Sink<W>,
    rig: &RigName,
    elapsed: f64,
    all: &ReaderCounts,
    silences: &[Silence],
) -> Result<u64> {
    let counts = &all.streams;
    let mut md = BTreeMap::new();
    md.insert("rig".to_string(), rig.as_str().to_string());
    md.insert("duration_s".to_string(), format!("{elapsed:.3}"));
    let mut total_gaps = 0;
    for (i, c) in counts.iter().enumerate() {
        md.insert(format!("{}_messages", NAMES[i]), c.messages.to_string());
        md.insert(format!("{}_gaps", NAMES[i]), c.gaps.to_string());
        if i != 0 {
            total_gaps += c.gaps;
        }
    }
    md.insert("recorder_gaps".to_string(), total_gaps.to_string());
    for (i, c) in counts.iter().enumerate() {
        md.insert(format!("{}_restarts", NAMES[i]), c.restarts.to_string());
    }
    let silence_text: Vec<String> = silences
        .iter()
        .map(|s| {
            format!(
                "{} {} {:.1}ms",
                NAMES[s.stream],
                s.from_ns,
                (s.to_ns - s.from_ns) as f64 / 1e6
            )
        })
        .collect();
    md.insert("silences".to_string(), silence_text.join("; "));
    let s = &sink.snapshots;
    for (k, v) in [
        ("snapshot_messages", s.written),
        ("snapshot_dropped", all.snapshots.dropped),
        ("snapshot_unreadable", s.unreadable),
        ("config_records", s.records),
        ("config_changes", s.changes),
    ] {
        md.insert(k.to_string(), v.to_string());
    }
    sink.w.write_metadata(&mcap::records::Metadata {
        name: "rigctl.recording".into(),
        metadata: md,
    })?;
    Ok(total_gaps)
}

/// Every stream of a rig, as the reader thread delivers it: what `record` writes, `serve`
/// forwards and `rig-bridge` publishes; from iceoryx2 ([`Feed::start`]) or from the lab's
/// Zenoh ([`crate::lab::remote::feed`]).
pub(crate) struct Feed {
    /// Waits for the reader (after the stop): every stream's counters and the snapshots'.
    pub join: Box<dyn FnOnce() -> Result<ReaderCounts> + Send>,
    pub messages: Receiver<Msg>,
    pub silences: Receiver<Silence>,
    /// rigd's snapshots, if asked for.
    pub snapshots: Option<Receiver<Snap>>,
}

/// The reader's queue: 26 s of the four per-sample streams at 10 kHz.
pub(crate) const FEED_QUEUE: usize = 1 << 18;
/// Silences the writer may be told of before it reads them.
pub(crate) const SILENCE_QUEUE: usize = 4096;

impl Feed {
    /// Starts the reader thread (node `node_name`) that runs until `stop`; with `snapshots`,
    /// it subscribes to rigd's snapshots too.
    pub fn start(
        rig: &RigName,
        node_name: &str,
        stop: Arc<AtomicBool>,
        snapshots: bool,
    ) -> Result<Self> {
        let (tx, messages) = bounded::<Msg>(FEED_QUEUE);
        let (stx, silences) = bounded::<Silence>(SILENCE_QUEUE);
        let (snap_tx, snapshots) = snapshots.then(|| bounded::<Snap>(SNAP_QUEUE)).unzip();
        let (rig, node_name) = (rig.clone(), node_name.to_string());
        let thread = format!("{node_name}-reader");
        let (reader, ()) = lifecycle::spawn(&thread, stop, move || {
            Reader::open(&rig, &node_name, tx, stx, snap_tx)
        })?;
        Ok(Self {
            join: Box::new(move || match reader.join() {
                Ok(Ok(counts)) => Ok(counts),
                Ok(Err(never)) => match never {},
                Err(_) => Err(anyhow!("the reader thread panicked")),
            }),
            messages,
            silences,
            snapshots,
        })
    }
}

/// Asks rigd for a snapshot now, so that a recording knows the configuration from its start
/// rather than from rigd's next one. Without a rigd the recording goes on: the snapshot it
/// last published (history 1) or the first of one that starts later is recorded instead. A
/// rigd that refuses the request (one without snapshots) is said so.
fn request_snapshot(rig: &RigName) {
    if let Err(e) = Ctl::connect(rig).and_then(|mut c| c.op(ControlOp::Snapshot)) {
        rig_runtime::say!(
            "rigctl: no snapshot requested ({e:#}); rigd's configuration is recorded from the \
             next snapshot that arrives"
        );
    }
}

/// The snapshots' part of the summary.
fn snapshot_summary(s: &Snapshots, c: &SnapshotCount) -> serde_json::Value {
    json!({
        "received": c.received,
        "written": s.written,
        "dropped": c.dropped,
        "unreadable": s.unreadable,
        "configuration": {
            "recorded": s.config.is_some(),
            "records": s.records,
            "changes": s.changes,
        },
    })
}

pub fn run(rig: &RigName, a: &RecordArgs) -> Result<()> {
    let sink = file_sink(rig, &a.out)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    let feed = Feed::start(rig, "rigctl-record", stop.clone(), true)?;
    request_snapshot(rig);
    write(rig, a, sink, feed, &stop).map(drop)
}

/// A recording's file, created with its channels.
pub(crate) struct FileSink(Sink<BufWriter<File>>);

/// Creates the recording `out` of `rig` (before anything is subscribed: a path that cannot be
/// written is said first).
pub(crate) fn file_sink(rig: &RigName, out: &Path) -> Result<FileSink> {
    Ok(FileSink(Sink::new(create_file(rig, out)?)))
}

/// Writes a feed into `sink` until `stop` or `a.duration`, then the metadata, and says the
/// summary (on stdout as JSON with `a.json`); returns the summary.
pub(crate) fn write(
    rig: &RigName,
    a: &RecordArgs,
    sink: FileSink,
    feed: Feed,
    stop: &AtomicBool,
) -> Result<serde_json::Value> {
    let FileSink(mut sink) = sink;
    let Feed {
        join,
        messages: rx,
        silences: srx,
        snapshots: snaps,
    } = feed;
    rig_runtime::say!(
        "rigctl: recording rig {} to {}{}",
        rig.as_str(),
        a.out.display(),
        a.duration
            .map_or(" until Ctrl-C".into(), |d| format!(" for {d} s"))
    );
    let started = Instant::now();
    let silences = write_messages(&mut sink, &rx, snaps.as_ref(), &srx, stop, a.duration)?;
    let all = join()?;
    let counts = &all.streams;
    let elapsed = started.elapsed().as_secs_f64();
    let total_gaps = write_metadata(&mut sink, rig, elapsed, &all, &silences)?;
    if let Some(net) = &all.network {
        sink.w.write_metadata(&mcap::records::Metadata {
            name: crate::lab::remote::NETWORK_METADATA.into(),
            metadata: net.metadata(),
        })?;
    }
    sink.w.finish()?;
    let snapshots = snapshot_summary(&sink.snapshots, &all.snapshots);
    let mut summary = json!({
        "file": a.out.display().to_string(),
        "rig": rig.as_str(),
        "duration_s": elapsed,
        "messages_written": sink.messages,
        "streams": NAMES.iter().zip(counts.iter()).map(|(n, c)| (n.to_string(), json!({"messages": c.messages, "gaps": c.gaps, "restarts": c.restarts}))).collect::<serde_json::Map<_, _>>(),
        "silences": silences.iter().map(|s| json!({"stream": NAMES[s.stream], "from_mono_ns": s.from_ns, "to_mono_ns": s.to_ns, "ms": (s.to_ns - s.from_ns) as f64 / 1e6})).collect::<Vec<_>>(),
        "recorder_gaps": total_gaps,
        "accel_sequence_gaps": counts[0].gaps,
        "skipped_by_rigd": counts[2].skipped,
        "snapshots": snapshots,
    });
    rig_runtime::say!(
        "rigctl: {} messages in {elapsed:.1} s: accel {} (gaps {}), telemetry {} (gaps {}), \
         coil {}, events {} (gaps {}), truth {} (gaps {}), snapshots {}; recorder gaps in all: \
         {total_gaps}",
        sink.messages,
        counts[0].messages,
        counts[0].gaps,
        counts[2].messages,
        counts[2].gaps,
        counts[1].messages,
        counts[3].messages,
        counts[3].gaps,
        counts[5].messages,
        counts[5].gaps,
        sink.snapshots.written,
    );
    if all.snapshots.dropped > 0 {
        rig_runtime::say!(
            "rigctl: {} snapshots dropped: the writer fell {SNAP_QUEUE} behind (the disk is too \
             slow); the samples were not held up",
            all.snapshots.dropped
        );
    }
    if sink.snapshots.config.is_none() {
        rig_runtime::say!(
            "rigctl: {}: this recording does not know rigd's configuration (rigd was not \
             running, or publishes no snapshots)",
            if all.snapshots.received == 0 {
                "no snapshot of rigd arrived"
            } else {
                "no snapshot gave rigd's configuration"
            }
        );
    }
    if let Some(net) = &all.network {
        summary["network"] = net.summary();
        rig_runtime::say!("rigctl: {}", net.line());
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(summary)
}

/// Recordings made by the recorder's own writer, for the tests of this crate.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use rig_control::snapshot::{Header, Reason};
    use rig_control::{Config, Outcome, Pipeline, SampleIn};
    use rig_protocol::SNAPSHOT_FRAME_BYTES;

    /// The bytes of a snapshot as rigd publishes it: of a pipeline of `cfg` that has taken
    /// `samples` samples, 1 ms apart from 1 ms on.
    pub fn snapshot_of(cfg: &Config, samples: u64) -> Vec<u8> {
        let mut p = Pipeline::new(cfg.clone());
        let mut out = Outcome::default();
        for seq in 0..samples {
            let s = SampleIn {
                seq,
                t_ns: (seq + 1) * 1_000_000,
                base_accel_mps2: 0.0,
                mass_accel_mps2: 0.0,
                flags: 0,
            };
            p.process(&s, &mut out);
        }
        let st = p.state();
        let h = Header::of(&st, Reason::Periodic, 1, "rec-test");
        let mut v = Vec::new();
        snapshot::encode(&h, &cfg.to_toml(), &st, SNAPSHOT_FRAME_BYTES, &mut v)
            .expect("a snapshot fits its frame");
        v
    }

    /// What a test recording holds, in file order.
    pub enum Item {
        Accel(AccelSample),
        Telemetry(Telemetry),
        Snapshot(Vec<u8>),
    }

    /// A recording of `items` written as `rigctl record` writes one, as the file's bytes.
    pub fn recording(items: &[Item]) -> Vec<u8> {
        let rig = RigName::new("rec-test").unwrap();
        let file = std::io::Cursor::new(Vec::new());
        let mut sink = Sink::new(start_file(&rig, file).unwrap());
        let mut counts = ReaderCounts {
            streams: [StreamCount::default(); 7],
            snapshots: SnapshotCount::default(),
            network: None,
        };
        for item in items {
            match item {
                Item::Accel(s) => {
                    counts.streams[0].seq(s.seq);
                    sink.message(&Msg::of(0, s, s.t_ns)).unwrap();
                }
                Item::Telemetry(t) => {
                    counts.streams[2].seq(t.seq);
                    sink.message(&Msg::of(2, t, t.t_ns)).unwrap();
                }
                Item::Snapshot(bytes) => {
                    counts.snapshots.received += 1;
                    let snap = Snap {
                        mono_ns: 7_000 + counts.snapshots.received,
                        bytes: bytes.clone(),
                    };
                    sink.snapshot(&snap).unwrap();
                }
            }
        }
        write_metadata(&mut sink, &rig, 1.0, &counts, &[]).unwrap();
        sink.w.finish().unwrap();
        sink.w.into_inner().into_inner()
    }

    /// A path of its own under the temporary directory, removed (file or directory) when it
    /// goes out of scope.
    pub struct TempPath(std::path::PathBuf);

    impl std::ops::Deref for TempPath {
        type Target = std::path::Path;
        fn deref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl AsRef<std::path::Path> for TempPath {
        fn as_ref(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl Drop for TempPath {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    pub fn temp_path(name: &str) -> TempPath {
        let name = format!("rigctl-test-{}-{name}", std::process::id());
        let path = TempPath(std::env::temp_dir().join(name));
        let _ = std::fs::remove_file(&*path);
        path
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{Item, recording, snapshot_of};
    use super::*;
    use crate::mcapfmt::Recording;
    use rig_control::Config;
    use rig_protocol::EventKind;

    /// Snapshots go into the file byte for byte, logged at their last sample's time, and the
    /// configuration they carry into metadata at the first one and at each change: a damaged
    /// snapshot is stored and its error recorded, a repeat of the configuration is no record.
    #[test]
    fn snapshots_and_the_configuration_round_trip_through_the_file() {
        let a = Config::default();
        let mut b = Config::default();
        b.residual.hysteresis *= 2.0;
        let (a1, a2, b1) = (
            snapshot_of(&a, 10),
            snapshot_of(&a, 20),
            snapshot_of(&b, 30),
        );
        let mut damaged = snapshot_of(&a, 25);
        damaged[200] ^= 0x55;
        let tel = |seq: u64| {
            Item::Telemetry(Telemetry {
                seq,
                t_ns: (seq + 1) * 1_000_000,
                ..Default::default()
            })
        };
        let file = recording(&[
            tel(0),
            Item::Snapshot(a1.clone()),
            tel(1),
            Item::Snapshot(a2.clone()),
            Item::Snapshot(damaged.clone()),
            Item::Snapshot(a2.clone()),
            Item::Snapshot(b1.clone()),
            tel(40),
        ]);
        let rec = Recording::from_bytes(&file, "round-trip.mcap").unwrap();
        assert_eq!(rec.rig, "rec-test");
        assert_eq!(rec.decoded::<Telemetry>().len(), 3);
        let snaps = rec.snapshots();
        let bytes: Vec<&[u8]> = snaps.iter().map(|s| &s.bytes[..]).collect();
        assert_eq!(bytes, [&a1[..], &a2, &damaged, &a2, &b1]);
        // The damaged one's header is unreadable: it takes the latest log time before it.
        let times: Vec<u64> = snaps.iter().map(|s| s.log_time).collect();
        assert_eq!(
            times,
            [10_000_000, 20_000_000, 20_000_000, 20_000_000, 30_000_000]
        );
        assert_eq!(snaps[0].publish_time, 7_001);
        let back = rig_control::snapshot::decode(&snaps[4].bytes).unwrap();
        assert_eq!(back.config_toml, b.to_toml());

        let (ta, tb) = (a.to_toml(), b.to_toml());
        let configs: Vec<Result<&str, &str>> = rec
            .configs()
            .iter()
            .map(|c| c.toml.as_deref().map_err(String::as_str))
            .collect();
        assert_eq!(configs.len(), 4, "{configs:?}");
        assert_eq!(configs[0], Ok(ta.as_str()));
        assert!(
            configs[1].is_err_and(
                |e| e.starts_with("snapshot 2 does not give the configuration")
                    && e.contains("checksum")
            ),
            "{configs:?}"
        );
        assert_eq!(configs[2..], [Ok(ta.as_str()), Ok(tb.as_str())]);
        assert_eq!(rec.config(), Some(ta.as_str()));
        assert_eq!(
            rec.config_history(),
            [(10_000_000, ta.as_str()), (30_000_000, tb.as_str())]
        );
        assert_eq!(rec.config_at(0), Some(ta.as_str()));
        assert_eq!(rec.config_at(29_999_999), Some(ta.as_str()));
        assert_eq!(rec.config_at(30_000_000), Some(tb.as_str()));
        // The recorder's own metadata holds the counts, not the configuration.
        let md = &rec.metadata;
        assert!(
            !md.contains_key("toml") && !md.contains_key("error"),
            "{md:?}"
        );
        assert_eq!(md["snapshot_messages"], "5");
        assert_eq!(md["snapshot_unreadable"], "1");
        assert_eq!(md["config_records"], "4");
        assert_eq!(md["config_changes"], "1");
        assert_eq!(md["snapshot_dropped"], "0");
        assert_eq!(md["telemetry_messages"], "3");
    }

    /// The reader takes a snapshot off `<rig>/snapshot` (here published by the test, on a rig
    /// of its own, before the recorder subscribed: the service's history of one delivers
    /// it) onto the snapshots' queue, the frame's bytes in use and nothing more.
    #[test]
    fn the_reader_queues_the_snapshots_of_the_rig() {
        use iceoryx2::port::update_connections::UpdateConnections;
        let rig = RigName::new(&format!("rec-snap-{}", std::process::id())).unwrap();
        let node = lifecycle::node(&rig, "fake-rigd").unwrap();
        let publisher = lifecycle::publisher::<SnapshotFrame>(&node).unwrap();
        let bytes = snapshot_of(&Config::default(), 3);
        let frame = Box::new(SnapshotFrame::of(&bytes, 123).unwrap());
        publisher.send_copy(*frame).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let feed = Feed::start(&rig, "rec-test", stop.clone(), true).unwrap();
        let queue = feed.snapshots.as_ref().unwrap();
        let started = Instant::now();
        let snap = loop {
            // A publisher hands its history to subscribers that came after it when it next
            // updates its connections.
            publisher.update_connections().unwrap();
            match queue.recv_timeout(Duration::from_millis(20)) {
                Ok(s) => break s,
                Err(_) if started.elapsed() < Duration::from_secs(10) => {}
                Err(e) => panic!("no snapshot arrived: {e}"),
            }
        };
        assert_eq!((snap.mono_ns, &snap.bytes), (123, &bytes));
        stop.store(true, Ordering::Relaxed);
        let counts = (feed.join)().unwrap();
        assert_eq!(
            (counts.snapshots.received, counts.snapshots.dropped),
            (1, 0)
        );
        drop((publisher, node));
        rig_runtime::remove_prefix_resources(&rig.iceoryx2_prefix()).unwrap();
    }

    /// A recording made by an older rigctl (no snapshot channel, no configuration) and one
    /// during which no snapshot arrived load as before, with neither.
    #[test]
    fn recordings_without_snapshots_still_load() {
        let mut w = mcap::WriteOptions::new()
            .create(std::io::Cursor::new(Vec::new()))
            .unwrap();
        let s = &mcapfmt::TELEMETRY;
        let schema = w
            .add_schema(s.schema, "ros2msg", s.schema_text().as_bytes())
            .unwrap();
        let ch = w
            .add_channel(schema, "/old-rig/telemetry", "cdr", &BTreeMap::new())
            .unwrap();
        let mut buf = Vec::new();
        for seq in 0..5 {
            let t = Telemetry {
                seq,
                ..Default::default()
            };
            mcapfmt::encode(&t, &mut buf);
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq as u32,
                log_time: seq,
                publish_time: seq,
            };
            w.write_to_known_channel(&header, &buf).unwrap();
        }
        let md = BTreeMap::from([("recorder_gaps".to_string(), "0".to_string())]);
        w.write_metadata(&mcap::records::Metadata {
            name: "rigctl.recording".into(),
            metadata: md,
        })
        .unwrap();
        w.finish().unwrap();
        let old = w.into_inner().into_inner();
        let rec = Recording::from_bytes(&old, "old.mcap").unwrap();
        assert_eq!(
            (rec.rig.as_str(), rec.decoded::<Telemetry>().len()),
            ("old-rig", 5)
        );
        assert!(rec.snapshots().is_empty() && rec.configs().is_empty());
        assert_eq!((rec.config(), rec.config_at(3)), (None, None));
        assert_eq!(rec.metadata["recorder_gaps"], "0");

        let quiet = recording(&[Item::Telemetry(Telemetry::default())]);
        let rec = Recording::from_bytes(&quiet, "quiet.mcap").unwrap();
        assert!(rec.snapshots().is_empty() && rec.config().is_none());
        assert_eq!(rec.metadata["snapshot_messages"], "0");
    }

    fn skipped(a: u64, b: u64) -> Event {
        Event {
            kind: EventKind::SamplesSkipped as u32,
            value_a: a as f64,
            value_b: b as f64,
            ..Default::default()
        }
    }

    /// rigd skipped 101..=400 (its event comes after the telemetry past the jump), lost 3
    /// samples before 600 (counted in its telemetry), and the recorder itself lost 700..=709.
    #[test]
    fn telemetry_jumps_rigd_skipped_or_lost_are_not_the_recorders() {
        let (mut c, mut k) = (StreamCount::default(), Skips::default());
        let feed = |c: &mut StreamCount, k: &mut Skips, seq: u64, lost: u64| {
            if let Some(j) = c.telemetry(seq, lost, false) {
                k.jump(c, j);
            }
        };
        for s in 0..=100 {
            feed(&mut c, &mut k, s, 0);
        }
        for s in 401..600 - 3 {
            feed(&mut c, &mut k, s, 0);
        }
        for s in 600..700 {
            feed(&mut c, &mut k, s, 3);
        }
        for s in 710..800 {
            feed(&mut c, &mut k, s, 3);
        }
        k.event(&skipped(101, 400));
        k.event(&Event::default());
        k.settle(&mut c);
        assert_eq!((c.gaps, c.skipped, c.restarts), (10, 300, 0));
    }
}
