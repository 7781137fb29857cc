//! `rigctl record`: samples, telemetry, coil commands, events, status and simulator truth to
//! MCAP. A reader thread drains the iceoryx2 subscribers into a bounded queue; the writer
//! (this thread) compresses and writes. Nothing is dropped silently: every stream's sequence
//! numbers are checked, and the gaps are printed and written into the file's metadata.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use crossbeam::channel::{Receiver, RecvTimeoutError, Sender, bounded};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use rig_protocol::{
    AccelSample, CoilCommand, DaqStatus, Event, RigName, RigStatus, SimTruth, Telemetry, Topic,
    service::RECORDER_BUFFER,
};
use rig_runtime::lifecycle::{self, Flow, OpenError, Task, node, subscriber};
use rig_runtime::{RigNode, mono_ns};
use serde_json::json;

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
    pub fn cdr(&self) -> &[u8] {
        &self.data[..self.len]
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
    counts: [StreamCount; 7],
    skips: Skips,
    tx: Sender<Msg>,
    silences: Sender<Silence>,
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
    ) -> Result<Self, OpenError> {
        let node = node(rig, node_name)?;
        Ok(Self {
            accel: recorder_subscriber(&node, 0)?,
            coil: recorder_subscriber(&node, 0)?,
            tele: recorder_subscriber(&node, 0)?,
            events: recorder_subscriber(&node, <Event as Topic>::SETTINGS.history_size)?,
            status: recorder_subscriber(&node, 1)?,
            truth: recorder_subscriber(&node, 0)?,
            daq: recorder_subscriber(&node, 1)?,
            _node: node,
            counts: [StreamCount::default(); 7],
            skips: Skips::default(),
            tx,
            silences,
            idle_turns: 0,
        })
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

    /// Takes what every subscriber holds; returns how many messages.
    fn drain(&mut self) -> usize {
        self.drain_counting().0
    }

    /// Takes what every subscriber holds; returns how many messages, and how many of them
    /// came on the per-sample streams (accel, coil, telemetry, truth).
    fn drain_counting(&mut self) -> (usize, usize) {
        let mut n = 0;
        while let Ok(Some(s)) = self.accel.receive() {
            self.counts[0].seq(s.seq);
            let _ = self.heard(0);
            let _ = self.tx.send(Msg::of(0, &*s, s.t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.coil.receive() {
            self.counts[1].messages += 1;
            let _ = self.heard(1);
            let _ = self.tx.send(Msg::of(1, &*s, s.sample_t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.tele.receive() {
            let after_silence = self.heard(2);
            if let Some(j) = self.counts[2].telemetry(s.seq, s.lost_samples, after_silence) {
                self.skips.jump(&mut self.counts[2], j);
            }
            let _ = self.tx.send(Msg::of(2, &*s, s.t_ns));
            n += 1;
        }
        let per_sample = n;
        while let Ok(Some(s)) = self.events.receive() {
            self.counts[3].seq(s.seq);
            self.skips.event(&s);
            let _ = self.tx.send(Msg::of(3, &*s, s.t_ns));
            n += 1;
        }
        while let Ok(Some(s)) = self.status.receive() {
            self.counts[4].messages += 1;
            let _ = self.tx.send(Msg::of(4, &*s, s.last_t_ns));
            n += 1;
        }
        let mut truth = 0;
        while let Ok(Some(s)) = self.truth.receive() {
            self.counts[5].seq(s.seq);
            let _ = self.tx.send(Msg::of(5, &*s, s.t_ns));
            n += 1;
            truth += 1;
        }
        while let Ok(Some(s)) = self.daq.receive() {
            self.counts[6].messages += 1;
            let _ = self.tx.send(Msg::of(6, &*s, s.mono_ns));
            n += 1;
        }
        (n, per_sample + truth)
    }
}

impl Task for Reader {
    type Ready = ();
    type Error = Infallible;
    /// Every stream's counters.
    type Output = [StreamCount; 7];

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
    fn safe(mut self) -> [StreamCount; 7] {
        while self.drain() > 0 {}
        self.skips.settle(&mut self.counts[2]);
        self.counts
    }
}

type McapWriter = mcap::Writer<BufWriter<File>>;

/// Creates the MCAP file with one channel per stream; returns the writer and the channel ids.
fn create_file(rig: &RigName, out: &Path) -> Result<(McapWriter, [u16; 7])> {
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .chunk_size(Some(1 << 20))
        .library(format!("rigctl {}", env!("CARGO_PKG_VERSION")));
    let mut w = opts
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(|e| anyhow!("cannot start the MCAP file: {e}"))?;
    let mut channels = [0u16; 7];
    for (i, s) in mcapfmt::STREAMS.iter().enumerate() {
        let schema = w.add_schema(s.schema, "ros2msg", s.schema_text().as_bytes())?;
        channels[i] = w.add_channel(
            schema,
            &format!("/{}/{}", rig.as_str(), s.suffix),
            "cdr",
            &BTreeMap::new(),
        )?;
    }
    Ok((w, channels))
}

/// What the writer wrote.
struct Written {
    messages: u64,
    silences: Vec<Silence>,
}

/// Writes the reader's messages until it is over (its queue disconnects); sets `stop` when
/// the duration has passed. Silences are printed as they are reported.
fn write_messages(
    w: &mut McapWriter,
    channels: &[u16; 7],
    rx: &Receiver<Msg>,
    silences: &Receiver<Silence>,
    stop: &AtomicBool,
    duration: Option<f64>,
) -> Result<Written> {
    let started = Instant::now();
    let mut sequence = [0u32; 7];
    let mut out = Written {
        messages: 0,
        silences: Vec::new(),
    };
    loop {
        if let Some(d) = duration
            && started.elapsed().as_secs_f64() >= d
        {
            stop.store(true, Ordering::Relaxed);
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => {
                let header = mcap::records::MessageHeader {
                    channel_id: channels[m.stream],
                    sequence: sequence[m.stream],
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                };
                sequence[m.stream] = sequence[m.stream].wrapping_add(1);
                w.write_to_known_channel(&header, m.cdr())?;
                out.messages += 1;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(s) = silences.try_recv() {
            rig_runtime::say!(
                "rigctl: {} was silent for {:.0} ms (its publisher stopped, stalled or restarted)",
                NAMES[s.stream],
                (s.to_ns - s.from_ns) as f64 / 1e6
            );
            out.silences.push(s);
        }
    }
    Ok(out)
}

/// The recording's metadata: per-stream counts, gaps, restarts and the silences. Returns
/// the recorder's gaps in all (accel's are the source's, not the recorder's).
fn write_metadata(
    w: &mut McapWriter,
    rig: &RigName,
    elapsed: f64,
    counts: &[StreamCount; 7],
    silences: &[Silence],
) -> Result<u64> {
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
    w.write_metadata(&mcap::records::Metadata {
        name: "rigctl.recording".into(),
        metadata: md,
    })?;
    Ok(total_gaps)
}

/// Every stream of a rig, as the reader thread delivers it: what `record` writes and `serve`
/// forwards.
pub(crate) struct Feed {
    pub reader: lifecycle::Running<Reader>,
    pub messages: Receiver<Msg>,
    pub silences: Receiver<Silence>,
}

impl Feed {
    /// Starts the reader thread (node `node_name`) that runs until `stop`.
    pub fn start(rig: &RigName, node_name: &str, stop: Arc<AtomicBool>) -> Result<Self> {
        let (tx, messages) = bounded::<Msg>(1 << 18);
        let (stx, silences) = bounded::<Silence>(4096);
        let (rig, node_name) = (rig.clone(), node_name.to_string());
        let thread = format!("{node_name}-reader");
        let (reader, ()) = lifecycle::spawn(&thread, stop, move || {
            Reader::open(&rig, &node_name, tx, stx)
        })?;
        Ok(Self {
            reader,
            messages,
            silences,
        })
    }

    /// Waits for the reader (after `stop`): every stream's counters.
    pub fn join(reader: lifecycle::Running<Reader>) -> Result<[StreamCount; 7]> {
        match reader.join() {
            Ok(Ok(counts)) => Ok(counts),
            Ok(Err(never)) => match never {},
            Err(_) => Err(anyhow!("the reader thread panicked")),
        }
    }
}

pub fn run(rig: &RigName, a: &RecordArgs) -> Result<()> {
    let (mut w, channels) = create_file(rig, &a.out)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    let Feed {
        reader,
        messages: rx,
        silences: srx,
    } = Feed::start(rig, "rigctl-record", stop.clone())?;
    rig_runtime::say!(
        "rigctl: recording rig {} to {}{}",
        rig.as_str(),
        a.out.display(),
        a.duration
            .map_or(" until Ctrl-C".into(), |d| format!(" for {d} s"))
    );
    let started = Instant::now();
    let written = write_messages(&mut w, &channels, &rx, &srx, &stop, a.duration)?;
    let counts = Feed::join(reader)?;
    let elapsed = started.elapsed().as_secs_f64();
    let silences = &written.silences;
    let total_gaps = write_metadata(&mut w, rig, elapsed, &counts, silences)?;
    w.finish()?;
    let summary = json!({
        "file": a.out.display().to_string(),
        "rig": rig.as_str(),
        "duration_s": elapsed,
        "messages_written": written.messages,
        "streams": NAMES.iter().zip(counts.iter()).map(|(n, c)| (n.to_string(), json!({"messages": c.messages, "gaps": c.gaps, "restarts": c.restarts}))).collect::<serde_json::Map<_, _>>(),
        "silences": silences.iter().map(|s| json!({"stream": NAMES[s.stream], "from_mono_ns": s.from_ns, "to_mono_ns": s.to_ns, "ms": (s.to_ns - s.from_ns) as f64 / 1e6})).collect::<Vec<_>>(),
        "recorder_gaps": total_gaps,
        "accel_sequence_gaps": counts[0].gaps,
        "skipped_by_rigd": counts[2].skipped,
    });
    rig_runtime::say!(
        "rigctl: {} messages in {elapsed:.1} s: accel {} (gaps {}), telemetry {} (gaps {}), \
         coil {}, events {} (gaps {}), truth {} (gaps {}); recorder gaps in all: {total_gaps}",
        written.messages,
        counts[0].messages,
        counts[0].gaps,
        counts[2].messages,
        counts[2].gaps,
        counts[1].messages,
        counts[3].messages,
        counts[3].gaps,
        counts[5].messages,
        counts[5].gaps,
    );
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_protocol::EventKind;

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
