//! A rig's streams taken from the lab's Zenoh instead of iceoryx2: `rigctl record --zenoh`
//! writes the same MCAP as the local recorder from them, with the same accounting of the
//! payloads' own numbers ([`crate::record::Accounting`]), and beside it the network's: every
//! stream's samples against the bridge's numbers ([`NetStream`]).
//!
//! A jump in a bridge's numbers is a loss of the network's, unless nothing at all came from
//! the rig for longer than [`OUTAGE`] before it (the router or the link was down: the
//! bridge published into the void): then the missing samples are the outage's, counted
//! apart and written with its times. A bridge that restarted numbers from 0 under a new
//! session: a restart, not a loss.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use crossbeam::channel::{Sender, bounded};
use rig_protocol::RigName;
use rig_runtime::mono_ns;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;

use super::{BRIDGE_EVENTS, Header, SNAPSHOT_STREAM, STREAM_COUNT};
use crate::mcapfmt;
use crate::record::{
    self, Accounting, FEED_QUEUE, Feed, Msg, ReaderCounts, RecordArgs, SILENCE_QUEUE, Silence,
    Snap, SnapshotCount,
};

/// The metadata record of a recording from Zenoh: the network's counts.
pub const NETWORK_METADATA: &str = "rigctl.network";

/// Nothing from a rig for this long (its status alone comes at 10 Hz) is an outage.
pub const OUTAGE: Duration = Duration::from_millis(300);

/// After an outage, the router declares the routes again key by key: what one stream
/// misses in this long after the rig came back is the reconnection's, counted apart.
pub const SETTLE: Duration = Duration::from_secs(1);

/// How long the reader lets a rig's messages gather before it takes them.
const BATCH: Duration = Duration::from_millis(1);

/// Delivery latencies kept for the percentiles (a minute of the four per-sample streams at
/// 10 kHz would be 2.4 million; the first million tell the distribution).
const LATENCIES_KEPT: usize = 1_000_000;

/// One stream's samples against the bridge's numbers.
#[derive(Debug, Default, Clone, Copy)]
pub struct NetStream {
    pub received: u64,
    /// Missing numbers while samples flowed: the network's loss.
    pub lost: u64,
    /// Missing numbers across an outage (nothing came from the rig for [`OUTAGE`]).
    pub outage_missed: u64,
    /// Missing numbers within [`SETTLE`] after an outage, while the routes came back.
    pub reconnect_lost: u64,
    /// The bridge started again (a new session, numbers from 0).
    pub bridge_restarts: u64,
    /// Numbers already seen (a duplicate, or one overtaken): not recorded twice.
    pub late: u64,
    session: u64,
    next: Option<u64>,
    outage: bool,
    settling: bool,
}

impl NetStream {
    /// Every number missing so far, whatever the cause (loss, outage, reconnection).
    pub fn missed(&self) -> u64 {
        self.lost + self.outage_missed + self.reconnect_lost
    }

    /// A sample numbered `seq` of bridge `session` arrived; false if it is late (already
    /// counted past), which the caller drops.
    pub fn arrived(&mut self, session: u64, seq: u64) -> bool {
        self.received += 1;
        if let Some(next) = self.next {
            if session != self.session {
                self.bridge_restarts += 1;
            } else if seq < next {
                self.late += 1;
                return false;
            } else if seq > next {
                if self.outage {
                    self.outage_missed += seq - next;
                } else if self.settling {
                    self.reconnect_lost += seq - next;
                } else {
                    self.lost += seq - next;
                }
            }
        }
        self.session = session;
        self.next = Some(seq + 1);
        self.outage = false;
        true
    }
}

/// What the network did to one rig's streams.
#[derive(Debug, Default, Clone)]
pub struct NetworkCounts {
    pub streams: [NetStream; STREAM_COUNT],
    /// Samples on the rig's keys without a bridge's header, or whose bytes are not one of
    /// the stream's: not recorded.
    pub foreign: u64,
    /// Outages: nothing from the rig, from the last sample before to the first after, mono ns.
    pub outages: Vec<(u64, u64)>,
    /// The bridge's own events (rigd silent or restarted, the router lost), as it sent them.
    pub bridge_events: Vec<String>,
    /// Bridge in to recorder out, µs (same host only): p50, p99, max, and how many.
    pub latency_us: Option<(f64, f64, f64, usize)>,
}

impl NetworkCounts {
    /// Network losses in all (outages apart).
    pub fn lost(&self) -> u64 {
        self.streams.iter().map(|s| s.lost).sum()
    }

    pub fn metadata(&self) -> BTreeMap<String, String> {
        let mut md = BTreeMap::new();
        for (i, s) in self.streams.iter().enumerate() {
            let n = super::suffix(i);
            md.insert(format!("{n}_received"), s.received.to_string());
            md.insert(format!("{n}_lost"), s.lost.to_string());
            md.insert(format!("{n}_outage_missed"), s.outage_missed.to_string());
            md.insert(format!("{n}_reconnect_lost"), s.reconnect_lost.to_string());
            md.insert(
                format!("{n}_bridge_restarts"),
                s.bridge_restarts.to_string(),
            );
            md.insert(format!("{n}_late"), s.late.to_string());
        }
        md.insert("network_lost".into(), self.lost().to_string());
        md.insert("foreign".into(), self.foreign.to_string());
        md.insert(
            "outages".into(),
            self.outages
                .iter()
                .map(|(a, b)| format!("{a} {:.1}ms", (b - a) as f64 / 1e6))
                .collect::<Vec<_>>()
                .join("; "),
        );
        md.insert("bridge_events".into(), self.bridge_events.join("\n"));
        if let Some((p50, p99, max, n)) = self.latency_us {
            md.insert(
                "latency_us".into(),
                format!("p50 {p50:.1} p99 {p99:.1} max {max:.1} of {n}"),
            );
        }
        md
    }

    pub fn summary(&self) -> Value {
        json!({
            "lost": self.lost(),
            "foreign": self.foreign,
            "streams": (0..STREAM_COUNT).map(|i| {
                let s = &self.streams[i];
                (super::suffix(i).to_string(), json!({"received": s.received, "lost": s.lost,
                    "outage_missed": s.outage_missed, "reconnect_lost": s.reconnect_lost,
                    "bridge_restarts": s.bridge_restarts,
                    "late": s.late}))
            }).collect::<serde_json::Map<_, _>>(),
            "outages": self.outages.iter().map(|(a, b)| json!({"from_mono_ns": a, "to_mono_ns": b, "ms": (b - a) as f64 / 1e6})).collect::<Vec<_>>(),
            "bridge_events": self.bridge_events,
            "latency_us": self.latency_us.map(|(p50, p99, max, n)| json!({"p50": p50, "p99": p99, "max": max, "samples": n})),
        })
    }

    pub fn line(&self) -> String {
        let missed: u64 = self.streams.iter().map(|s| s.outage_missed).sum();
        let settling: u64 = self.streams.iter().map(|s| s.reconnect_lost).sum();
        format!(
            "network: lost {} against the bridge's numbers, {} outage(s) ({missed} messages \
             published while the rig was out of reach, {settling} while the routes came \
             back){}",
            self.lost(),
            self.outages.len(),
            self.latency_us
                .map_or(String::new(), |(p50, p99, _, _)| format!(
                    ", delivery p50 {p50:.0} µs p99 {p99:.0} µs"
                ))
        )
    }
}

/// The `q` quantile of latencies in 0.1 µs, in µs.
fn percentile(sorted: &[u32], q: f64) -> f64 {
    sorted
        .get(((sorted.len() as f64 * q) as usize).min(sorted.len().saturating_sub(1)))
        .map_or(0.0, |v| *v as f64 / 10.0)
}

/// The reader of one rig's Zenoh streams: what the iceoryx2 reader is to the local recorder.
struct RemoteReader {
    sub: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    acct: Accounting,
    net: NetworkCounts,
    tx: Sender<Msg>,
    snaps: Sender<Snap>,
    snapshot_count: SnapshotCount,
    last_any: u64,
    /// Until when (mono ns) the streams settle after the last outage.
    settle_until: u64,
    latencies: Vec<u32>,
    /// To ask the bridge, at the end, for its events that an outage kept from the stream.
    session: zenoh::Session,
    rig: String,
    started_ns: u64,
}

impl RemoteReader {
    fn take(&mut self, sample: &Sample) {
        let now = mono_ns();
        let key = sample.key_expr().as_str();
        let chunk = key.rsplit('/').next().unwrap_or_default();
        if chunk == BRIDGE_EVENTS {
            if let Ok(text) = sample.payload().try_to_string() {
                self.net.bridge_events.push(text.into_owned());
            }
            return;
        }
        let (Some(i), Some(h)) = (super::stream_of(chunk), Header::of(sample.attachment())) else {
            self.net.foreign += 1;
            return;
        };
        if self.last_any != 0 && now.saturating_sub(self.last_any) > OUTAGE.as_nanos() as u64 {
            self.net.outages.push((self.last_any, now));
            self.settle_until = now + SETTLE.as_nanos() as u64;
            for s in &mut self.net.streams {
                s.outage = true;
                s.settling = true;
            }
        } else if self.settle_until != 0 && now > self.settle_until {
            self.settle_until = 0;
            for s in &mut self.net.streams {
                s.settling = false;
            }
        }
        self.last_any = now;
        if !self.net.streams[i].arrived(h.session, h.seq) {
            return;
        }
        let bytes = sample.payload().to_bytes();
        if crate::serve::per_sample(i) && self.latencies.len() < LATENCIES_KEPT {
            // In 0.1 µs: a u32 holds 7 minutes, a backlog's delays among them.
            self.latencies
                .push((now.saturating_sub(h.bridge_in_ns) / 100).min(u32::MAX as u64) as u32);
        }
        if i == SNAPSHOT_STREAM {
            let Some(snap) = mcapfmt::decode_snapshot(&bytes) else {
                self.net.foreign += 1;
                return;
            };
            self.snapshot_count.received += 1;
            let snap = Snap {
                mono_ns: h.log_time,
                bytes: snap.to_vec(),
            };
            if self.snaps.try_send(snap).is_err() {
                self.snapshot_count.dropped += 1;
            }
            return;
        }
        if bytes.len() > Msg::CAPACITY || !self.acct.recorded(i, &bytes) {
            self.net.foreign += 1;
            return;
        }
        let _ = self
            .tx
            .send(Msg::from_cdr(i, &bytes, h.log_time, h.bridge_in_ns));
    }

    /// The bridge's events since the recording started that did not come live (a bridge
    /// says "the router is back" before the routes to its receivers are), from its query.
    fn missed_bridge_events(&mut self) {
        let selector = format!("{}?last=1000", super::key(&self.rig, BRIDGE_EVENTS));
        let Ok(Some((bytes, _))) = super::fleet::ask(&self.session, &selector) else {
            return;
        };
        let Ok(state) = serde_json::from_slice::<Value>(&bytes) else {
            return;
        };
        let mono_of = |e: &Value| e["mono_ns"].as_u64().unwrap_or(0);
        let mut all: Vec<(u64, String)> = self
            .net
            .bridge_events
            .drain(..)
            .map(|e| {
                let t = serde_json::from_str::<Value>(&e).map_or(0, |v| mono_of(&v));
                (t, e)
            })
            .collect();
        let seen: std::collections::BTreeSet<u64> = all.iter().map(|(t, _)| *t).collect();
        for e in state["events"].as_array().into_iter().flatten() {
            let t = mono_of(e);
            if t >= self.started_ns && !seen.contains(&t) {
                all.push((t, e.to_string()));
            }
        }
        all.sort_by_key(|(t, _)| *t);
        self.net.bridge_events = all.into_iter().map(|(_, e)| e).collect();
    }

    fn finish(mut self) -> ReaderCounts {
        while let Ok(Some(s)) = self.sub.try_recv() {
            self.take(&s);
        }
        self.missed_bridge_events();
        self.latencies.sort_unstable();
        if !self.latencies.is_empty() {
            self.net.latency_us = Some((
                percentile(&self.latencies, 0.5),
                percentile(&self.latencies, 0.99),
                percentile(&self.latencies, 1.0),
                self.latencies.len(),
            ));
        }
        ReaderCounts {
            streams: self.acct.settle(),
            snapshots: self.snapshot_count,
            network: Some(self.net),
        }
    }
}

/// The events a bridge keeps since rigd started, oldest first, with their headers.
pub fn event_history(
    session: &zenoh::Session,
    rig: &str,
    last: Option<usize>,
) -> Result<Vec<(Vec<u8>, Header)>> {
    let selector = match last {
        Some(n) => format!("{}?last={n}", super::key(rig, "events")),
        None => super::key(rig, "events"),
    };
    let replies = session
        .get(&selector)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow!("cannot ask {selector}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(s) = r.result()
            && let Some(h) = Header::of(s.attachment())
        {
            out.push((s.payload().to_bytes().into_owned(), h));
        }
    }
    out.sort_by_key(|(_, h)| h.seq);
    Ok(out)
}

/// Starts reading `rig`'s streams from the lab's Zenoh into a [`Feed`], until `stop`: the
/// subscriber first, then the bridge's event history (what a local recorder's history
/// request gives), each event once.
pub(crate) fn feed(session: &zenoh::Session, rig: &RigName, stop: Arc<AtomicBool>) -> Result<Feed> {
    let name = rig.as_str();
    let sub = session
        .declare_subscriber(super::key(name, "*"))
        .with(zenoh::handlers::FifoChannel::new(1 << 16))
        .wait()
        .map_err(|e| anyhow!("cannot subscribe rig/{name}/*: {e}"))?;
    let (tx, messages) = bounded::<Msg>(FEED_QUEUE);
    let (stx, silences) = bounded::<Silence>(SILENCE_QUEUE);
    let (snap_tx, snapshots) = bounded::<Snap>(record::SNAP_QUEUE);
    let mut reader = RemoteReader {
        sub,
        acct: Accounting::new(stx),
        net: NetworkCounts::default(),
        tx,
        snaps: snap_tx,
        snapshot_count: SnapshotCount::default(),
        last_any: 0,
        settle_until: 0,
        latencies: Vec::with_capacity(1 << 16),
        session: session.clone(),
        rig: name.to_string(),
        started_ns: mono_ns(),
    };
    let history = event_history(session, name, None).unwrap_or_else(|e| {
        rig_runtime::say!("rigctl: no event history from rig {name}'s bridge ({e:#})");
        Vec::new()
    });
    let mut live = Vec::new();
    while let Ok(Some(s)) = reader.sub.try_recv() {
        live.push(s);
    }
    // The history up to the first live event of the same bridge; the live ones after it.
    let first_live = live
        .iter()
        .filter(|s| s.key_expr().as_str().ends_with("/events"))
        .filter_map(|s| Header::of(s.attachment()))
        .map(|h| (h.session, h.seq))
        .next();
    for (bytes, h) in &history {
        if first_live.is_some_and(|(session, seq)| session == h.session && h.seq >= seq) {
            continue;
        }
        if reader.net.streams[3].arrived(h.session, h.seq) && reader.acct.recorded(3, bytes) {
            let _ = reader
                .tx
                .send(Msg::from_cdr(3, bytes, h.log_time, h.bridge_in_ns));
        }
    }
    // History is not a stream's traffic: its replies are not counted as received samples.
    reader.net.streams[3].received = 0;
    for s in &live {
        reader.take(s);
    }
    let thread = std::thread::Builder::new()
        .name(format!("zenoh-{name}"))
        .spawn(move || {
            // Drained in batches, a millisecond apart: waking for each of a rig's 40 000
            // messages a second cost more than taking them (docs/measurements.md).
            'run: while !stop.load(Ordering::Relaxed) {
                loop {
                    match reader.sub.try_recv() {
                        Ok(Some(s)) => reader.take(&s),
                        Ok(None) => break,
                        Err(_) => break 'run,
                    }
                }
                std::thread::sleep(BATCH);
            }
            reader.finish()
        })?;
    Ok(Feed {
        join: Box::new(move || {
            thread
                .join()
                .map_err(|_| anyhow!("the Zenoh reader thread panicked"))
        }),
        messages,
        silences,
        snapshots: Some(snapshots),
    })
}

/// The rigs a recording from Zenoh takes: `--rig NAME`, or every live rig matching
/// `--rigs PATTERN`.
pub fn rigs_to_record(
    session: &zenoh::Session,
    rig: Option<&str>,
    pattern: Option<&str>,
) -> Result<Vec<RigName>> {
    match (rig, pattern) {
        (_, Some(p)) => {
            let found = super::live_rigs(session, p, Duration::from_secs(2))?;
            if found.is_empty() {
                bail!("no live rig matches {p:?} (rigctl fleet --zenoh ... lists the live rigs)");
            }
            found.iter().map(|r| Ok(RigName::new(r)?)).collect()
        }
        (Some(r), None) => Ok(vec![RigName::new(r)?]),
        (None, None) => bail!("give --rig NAME or --rigs PATTERN"),
    }
}

/// `rigctl record --zenoh`: one MCAP per rig. With one rig, `a.out` is the file; with
/// `--rigs`, a directory that gets `<rig>.mcap` each. Returns the summaries.
pub fn record(
    session: &zenoh::Session,
    rigs: &[RigName],
    a: &RecordArgs,
    many: bool,
) -> Result<Vec<Value>> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    if many {
        std::fs::create_dir_all(&a.out)
            .map_err(|e| anyhow!("cannot create the directory {}: {e}", a.out.display()))?;
    }
    let mut writers = Vec::new();
    for rig in rigs {
        let args = RecordArgs {
            out: if many {
                a.out.join(format!("{}.mcap", rig.as_str()))
            } else {
                a.out.clone()
            },
            json: a.json && !many,
            ..a.clone()
        };
        let sink = record::file_sink(rig, &args.out)?;
        let feed = feed(session, rig, stop.clone())?;
        let (rig, stop) = (rig.clone(), stop.clone());
        writers.push(
            std::thread::Builder::new()
                .name(format!("record-{}", rig.as_str()))
                .spawn(move || record::write(&rig, &args, sink, feed, &stop))?,
        );
    }
    let mut out = Vec::new();
    for w in writers {
        out.push(
            w.join()
                .map_err(|_| anyhow!("a recording's writer panicked"))??,
        );
    }
    if a.json && many {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_network_s_numbers_tell_a_loss_from_an_outage_a_restart_and_a_duplicate() {
        let mut s = NetStream::default();
        for seq in 0..10 {
            assert!(s.arrived(1, seq));
        }
        assert_eq!((s.received, s.lost), (10, 0));
        assert!(s.arrived(1, 13), "a jump is taken");
        assert_eq!(s.lost, 3, "11, 12 and 10 were lost on the way");
        assert!(!s.arrived(1, 12), "a late one is not recorded twice");
        assert_eq!(s.late, 1);
        s.outage = true;
        assert!(s.arrived(1, 100));
        assert_eq!(
            (s.lost, s.outage_missed),
            (3, 86),
            "the outage's, not a loss"
        );
        assert!(s.arrived(1, 101));
        assert_eq!(s.lost, 3);
        s.settling = true;
        assert!(s.arrived(1, 104));
        assert_eq!((s.lost, s.reconnect_lost), (3, 2), "the routes coming back");
        assert_eq!(s.missed(), 3 + 86 + 2);
        s.settling = false;
        assert!(s.arrived(2, 0), "a new bridge numbers from 0");
        assert_eq!((s.bridge_restarts, s.lost), (1, 3));
        assert!(s.arrived(2, 1));
        assert_eq!(s.received, 17);
    }

    #[test]
    fn percentiles_of_the_kept_latencies() {
        let v: Vec<u32> = (1..=1000).map(|i| i * 10).collect();
        assert_eq!(percentile(&v, 0.5), 501.0);
        assert_eq!(percentile(&v, 0.99), 991.0);
        assert_eq!(percentile(&v, 1.0), 1000.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }
}
