//! `rig-bridge`: one rig's streams on the lab's Zenoh.
//!
//! The bridge reads the rig like the recorder does ([`Feed`]: iceoryx2 subscribers only, so
//! rigd never waits for it) and publishes every message on `rig/<rig>/<stream>` with the
//! recordings' bytes and a numbered [`Header`]. It holds the liveliness token
//! `rig/<rig>/alive`, answers queries for the latest status (`rig/<rig>/status`), the events
//! since rigd started (`rig/<rig>/events`, `?last=N` for the newest N) and its own state
//! (`rig/<rig>/bridge`), and with `--allow-control` takes operator commands on
//! `rig/<rig>/command/<user>` ([`super::command`]).
//!
//! What it cannot forward it says: rigd silent, rigd restarted, the router lost and found
//! again are bridge events (logged, published on `rig/<rig>/bridge`, kept for its queries).
//! A Zenoh client keeps reconnecting to its router by itself, and declares its subscribers,
//! queryables and token again when it is back; while it is away, what the bridge publishes
//! reaches nobody, and the receivers count it from the numbers (an outage, not a loss).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow, bail};
use crossbeam::channel::TryRecvError;
use rig_protocol::{Event, RigName, RigStatus};
use rig_runtime::mono_ns;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use super::{BRIDGE_EVENTS, Header, Role, SNAPSHOT_STREAM, STREAM_COUNT, ZenohArgs};
use crate::mcapfmt::{self, decode};
use crate::record::{Feed, Msg, Snap};
use crate::serve::{Decimate, per_sample};

#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "rig-bridge",
    version,
    about = "One rig's streams on the lab's Zenoh: rig/<rig>/{accel,coil,telemetry,events,status,truth,daq_status,snapshot}",
    long_about = "rig-bridge reads a rig's iceoryx2 streams like the recorder (rigd never waits \
        for it) and publishes them on the lab's Zenoh with the recordings' ROS 2 CDR bytes, \
        numbered per stream so that every receiver counts its gaps. It holds the liveliness \
        token rig/<rig>/alive (rigctl fleet lists it), answers queries for the latest status, \
        the events since rigd started and its own state, follows rigd's and the router's \
        restarts, and is read-only unless --allow-control. With --router it runs the lab's \
        Zenoh router in the process (alone, or beside the bridge of --rig).\n\n\
        Examples:\n  rig-bridge --router tcp/0.0.0.0:7447\n  \
        rig-bridge --rig bench-1 --zenoh tcp/192.168.1.10:7447 --decimate 10\n  \
        rig-bridge --rig bench-1 --zenoh tcp/192.168.1.10:7447 --zenoh-config deploy/zenoh/bridge.json5 --allow-control"
)]
pub struct BridgeArgs {
    /// The rig to bridge (its services are <rig>/...); none with --router alone.
    #[arg(long, env = "RIG")]
    pub rig: Option<String>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Run a Zenoh router in this process, listening on ENDPOINT (tcp/HOST:PORT), for a lab
    /// without one; with --zenoh as well, it connects to that router too.
    #[arg(long, value_name = "ENDPOINT")]
    pub router: Option<String>,
    /// Publish every Nth message of the per-sample streams (samples, coil commands,
    /// telemetry, simulator truth); 1 is the full rate. Events, status, board status and
    /// snapshots always go.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub decimate: u32,
    /// Take operator commands on rig/<rig>/command/<user> (the lab router's access control
    /// decides who may send them; deploy/zenoh/ shows how). Without it the bridge is
    /// read-only and declares no command queryable.
    #[arg(long)]
    pub allow_control: bool,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Print the summary as JSON on stdout at the end.
    #[arg(long)]
    pub json: bool,
    /// The Zenoh configuration of the in-process router (--router): its credentials
    /// dictionary and access control. The bridge's own session takes --zenoh-config.
    #[arg(long, value_name = "FILE", requires = "router")]
    pub router_config: Option<PathBuf>,
}

/// Events since rigd started that the bridge keeps for its queries; past this the oldest go
/// (a day of a busy rig's alarms; switch events are not stored by rigd's history either).
const EVENTS_KEPT: usize = 100_000;
/// Bridge events kept for the `rig/<rig>/bridge` query.
const BRIDGE_EVENTS_KEPT: usize = 1000;
/// rigd's status comes at 10 Hz: a second without one is a silent rigd.
const RIGD_SILENT: Duration = Duration::from_secs(1);
/// How often the bridge looks at its router and at rigd.
const WATCH_EVERY: Duration = Duration::from_millis(100);

/// What the queryables answer from: the latest status, the events since rigd started, the
/// bridge's own events and state. Written by the forwarding loop, read by the queryables'
/// callbacks (a query waits for a lock held for a copy, never for the network).
struct Shared {
    status: Option<(Vec<u8>, Header, Instant)>,
    events: VecDeque<(Vec<u8>, Header)>,
    bridge_events: VecDeque<Value>,
    rigd: RigdState,
    router_connected: bool,
}

/// Each stream's next number, which is also how many of its messages went out: the
/// forwarding loop counts, the bridge's state query reads (no lock per message).
type Numbers = [AtomicU64; STREAM_COUNT];

#[derive(Debug, Clone, Copy, PartialEq)]
enum RigdState {
    NeverSeen,
    Running,
    Silent { since: Instant },
}

/// The bridge's process identity in every header: its start, ns since the epoch.
fn session_id() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64)
}

/// Runs the bridge (and/or the router) until Ctrl-C, SIGTERM or the duration.
pub fn run(a: &BridgeArgs) -> Result<()> {
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration {d}: give a positive number of seconds");
    }
    let rig = a.rig.as_deref().map(RigName::new).transpose()?;
    if rig.is_none() && a.router.is_none() {
        bail!(
            "give --rig NAME to bridge a rig (with --zenoh ENDPOINT of the lab's router), or \
             --router ENDPOINT to run a router"
        );
    }
    if rig.is_some() && a.router.is_none() && a.zenoh.zenoh.is_none() {
        bail!(
            "--rig {}: give --zenoh ENDPOINT (the lab's router, e.g. tcp/192.168.1.10:7447), or \
             --router ENDPOINT to run one in this process",
            a.rig.as_deref().unwrap_or_default()
        );
    }
    if rig.is_none() && a.allow_control {
        bail!("--allow-control needs --rig: a router alone takes no commands");
    }
    let session = match &a.router {
        Some(listen) => {
            let s =
                super::open_router(listen, a.router_config.as_deref(), a.zenoh.zenoh.as_deref())?;
            rig_runtime::say!(
                "rig-bridge: Zenoh router {} listening on {listen}{}",
                s.zid(),
                if a.router_config.is_some() {
                    " (with the access control and credentials of --router-config)"
                } else {
                    ""
                }
            );
            s
        }
        None => {
            let endpoint = a.zenoh.zenoh.as_deref().unwrap_or_default();
            super::check_endpoint(endpoint)?;
            rig_runtime::say!(
                "rig-bridge: connecting to the Zenoh router at {endpoint} (waiting for it as \
                 long as it takes)"
            );
            super::open(endpoint, a.zenoh.zenoh_config.as_deref(), Role::Bridge)?
        }
    };
    // Ctrl-C and SIGTERM end the bridge in order from here on (until now, nothing was
    // open that needed closing, and a bridge waiting for its router ended at once).
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
            .map_err(|e| anyhow!("cannot handle Ctrl-C/SIGTERM: {e}"))?;
    }
    let Some(rig) = rig else {
        let started = Instant::now();
        while !stop.load(Ordering::Relaxed)
            && a.duration
                .is_none_or(|d| started.elapsed().as_secs_f64() < d)
        {
            std::thread::sleep(Duration::from_millis(50));
        }
        rig_runtime::say!("rig-bridge: router stopped");
        let _ = session.close().wait();
        return Ok(());
    };
    let summary = bridge(&session, &rig, a, &stop)?;
    let _ = session.close().wait();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

/// Says a bridge event: logged, published on `rig/<rig>/bridge`, kept for its queries.
fn bridge_event(
    shared: &Mutex<Shared>,
    publisher: &zenoh::pubsub::Publisher<'_>,
    rig: &RigName,
    kind: &str,
    text: String,
) {
    rig_runtime::say!("rig-bridge {}: {text}", rig.as_str());
    let v = json!({
        "kind": kind,
        "text": text,
        "mono_ns": mono_ns(),
        "unix_s": SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64()),
    });
    // Published first: a router that is away loses it, the query keeps it.
    let _ = publisher.put(v.to_string()).wait();
    let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
    if s.bridge_events.len() == BRIDGE_EVENTS_KEPT {
        s.bridge_events.pop_front();
    }
    s.bridge_events.push_back(v);
}

/// `?last=N` of a query's parameters: the newest N, or all.
fn last_of(query: &zenoh::query::Query) -> Option<usize> {
    query
        .parameters()
        .get("last")
        .and_then(|v| v.parse::<usize>().ok())
}

fn state_json(s: &Shared, numbers: &Numbers, rig: &RigName, a: &BridgeArgs, session: u64) -> Value {
    json!({
        "rig": rig.as_str(),
        "session": session,
        "rigd": match s.rigd {
            RigdState::NeverSeen => json!({"state": "never seen"}),
            RigdState::Running => json!({"state": "running"}),
            RigdState::Silent { since } => json!({"state": "silent", "for_s": since.elapsed().as_secs_f64()}),
        },
        "router_connected": s.router_connected,
        "decimate": a.decimate,
        "control": a.allow_control,
        "published": (0..STREAM_COUNT).map(|i| (super::suffix(i).to_string(), json!(numbers[i].load(Ordering::Relaxed)))).collect::<serde_json::Map<_, _>>(),
    })
}

/// The bridge proper: declares its Zenoh side, then forwards until `stop`; returns the
/// summary.
fn bridge(
    session: &zenoh::Session,
    rig: &RigName,
    a: &BridgeArgs,
    stop: &Arc<AtomicBool>,
) -> Result<Value> {
    let id = session_id();
    let name = rig.as_str();
    let declare = |e: zenoh::Error, what: &str| anyhow!("cannot declare {what}: {e}");
    let publishers: Vec<zenoh::pubsub::Publisher<'static>> = (0..STREAM_COUNT)
        .map(|i| {
            session
                .declare_publisher(super::key(name, super::suffix(i)))
                .encoding(super::encoding(i))
                // Block, not drop: a congested router holds the bridge back, the bridge's
                // queue and then its iceoryx2 buffers take it, and what is lost shows in the
                // payloads' own numbers. Nothing is discarded unseen.
                .congestion_control(CongestionControl::Block)
                .priority(if per_sample(i) {
                    Priority::Data
                } else {
                    Priority::DataHigh
                })
                .wait()
                .map_err(|e| declare(e, &super::key(name, super::suffix(i))))
        })
        .collect::<Result<_>>()?;
    let bridge_pub = session
        .declare_publisher(super::key(name, BRIDGE_EVENTS))
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .priority(Priority::DataHigh)
        .wait()
        .map_err(|e| declare(e, "the bridge events' publisher"))?;
    let _token = session
        .liveliness()
        .declare_token(super::alive_key(name))
        .wait()
        .map_err(|e| declare(e, "the liveliness token"))?;
    let shared = Arc::new(Mutex::new(Shared {
        status: None,
        events: VecDeque::new(),
        bridge_events: VecDeque::new(),
        rigd: RigdState::NeverSeen,
        router_connected: true,
    }));
    let numbers: Arc<Numbers> = Arc::new(std::array::from_fn(|_| AtomicU64::new(0)));
    let status_key = super::key(name, "status");
    let _status_q = {
        let (shared, key) = (shared.clone(), status_key.clone());
        session
            .declare_queryable(&status_key)
            .callback(move |q| {
                let s = shared.lock().unwrap_or_else(|e| e.into_inner());
                match &s.status {
                    Some((bytes, h, at)) => {
                        let h = Header {
                            age_ns: at.elapsed().as_nanos() as u64,
                            ..*h
                        };
                        let _ = q
                            .reply(&key, bytes.clone())
                            .encoding(super::encoding(4))
                            .attachment(h.encode().to_vec())
                            .wait();
                    }
                    None => {
                        let _ = q
                            .reply_err("no status from rigd yet (is it running?)")
                            .wait();
                    }
                }
            })
            .wait()
            .map_err(|e| declare(e, "the status queryable"))?
    };
    let events_key = super::key(name, "events");
    let _events_q = {
        let (shared, key) = (shared.clone(), events_key.clone());
        session
            .declare_queryable(&events_key)
            .callback(move |q| {
                let picked: Vec<(Vec<u8>, Header)> = {
                    let s = shared.lock().unwrap_or_else(|e| e.into_inner());
                    let skip = last_of(&q).map_or(0, |n| s.events.len().saturating_sub(n));
                    s.events.iter().skip(skip).cloned().collect()
                };
                for (bytes, h) in picked {
                    let _ = q
                        .reply(&key, bytes)
                        .encoding(super::encoding(3))
                        .attachment(h.encode().to_vec())
                        .wait();
                }
            })
            .wait()
            .map_err(|e| declare(e, "the events queryable"))?
    };
    let bridge_key = super::key(name, BRIDGE_EVENTS);
    let _bridge_q = {
        let (shared, numbers, key, a2, rig2) = (
            shared.clone(),
            numbers.clone(),
            bridge_key.clone(),
            a.clone(),
            rig.clone(),
        );
        session
            .declare_queryable(&bridge_key)
            .callback(move |q| {
                let v = {
                    let s = shared.lock().unwrap_or_else(|e| e.into_inner());
                    let mut v = state_json(&s, &numbers, &rig2, &a2, id);
                    let skip = last_of(&q).map_or(0, |n| s.bridge_events.len().saturating_sub(n));
                    v["events"] = s.bridge_events.iter().skip(skip).cloned().collect();
                    v
                };
                let _ = q
                    .reply(&key, v.to_string())
                    .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                    .wait();
            })
            .wait()
            .map_err(|e| declare(e, "the bridge's queryable"))?
    };
    let commands = if a.allow_control {
        Some(super::command::serve(session, rig, stop.clone())?)
    } else {
        None
    };
    let feed = Feed::start(rig, "rig-bridge", stop.clone(), true)?;
    rig_runtime::say!(
        "rig-bridge: rig {name} on Zenoh as rig/{name}/* ({}, {}) until {}",
        if a.decimate == 1 {
            "full rate".to_string()
        } else {
            format!("every {}th per-sample message", a.decimate)
        },
        if a.allow_control {
            format!("commands on rig/{name}/command/<user> for whom the router admits")
        } else {
            "read-only".into()
        },
        a.duration
            .map_or("Ctrl-C or SIGTERM".into(), |d| format!("{d} s have passed"))
    );
    let mut fwd = Forward {
        publishers: &publishers,
        shared: &shared,
        seq: &numbers,
        decimate: Decimate::new(a.decimate),
        session: id,
        buf: Vec::new(),
        last_uptime: None,
        last_event_seq: None,
    };
    let started = Instant::now();
    let mut watched = Instant::now();
    let mut router_lost: Option<(Instant, u64)> = None;
    let is_router = a.router.is_some();
    'run: loop {
        if stop.load(Ordering::Relaxed)
            || a.duration
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
        {
            break;
        }
        // In batches a millisecond apart, as the recorder drains iceoryx2: a wake-up per
        // message cost more than the message (docs/measurements.md).
        let mut taken = 0;
        loop {
            match feed.messages.try_recv() {
                Ok(m) => fwd.message(&m, rig, &bridge_pub),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => break 'run,
            }
            taken += 1;
            if taken == 4096 {
                break;
            }
        }
        if taken < 4096 {
            std::thread::sleep(BATCH);
        }
        for s in feed.snapshots.iter().flat_map(|r| r.try_iter()) {
            fwd.snapshot(&s);
        }
        if watched.elapsed() < WATCH_EVERY {
            continue;
        }
        watched = Instant::now();
        // rigd: silent when its 10 Hz status has stopped for a second.
        let silent_for = {
            let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
            match (&s.status, s.rigd) {
                (Some((_, _, at)), RigdState::Running) if at.elapsed() > RIGD_SILENT => {
                    let d = at.elapsed();
                    s.rigd = RigdState::Silent {
                        since: Instant::now() - d,
                    };
                    Some(d)
                }
                _ => None,
            }
        };
        if let Some(d) = silent_for {
            bridge_event(
                &shared,
                &bridge_pub,
                rig,
                "rigd-silent",
                format!(
                    "rigd silent: no status for {:.1} s (stopped, stalled or restarting); the \
                     bridge waits for it",
                    d.as_secs_f64()
                ),
            );
        }
        if !is_router {
            let routers = session.info().routers_zid().wait().count();
            match (routers, router_lost) {
                (0, None) => {
                    router_lost = Some((Instant::now(), fwd.total()));
                    shared
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .router_connected = false;
                    rig_runtime::say!(
                        "rig-bridge {name}: the Zenoh router is gone; reconnecting (what is \
                         published meanwhile reaches nobody, and the receivers count it)"
                    );
                }
                (n, Some((since, published))) if n > 0 => {
                    router_lost = None;
                    shared
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .router_connected = true;
                    bridge_event(
                        &shared,
                        &bridge_pub,
                        rig,
                        "router-reconnected",
                        format!(
                            "the Zenoh router is back after {:.1} s; {} messages were published \
                             while it was away",
                            since.elapsed().as_secs_f64(),
                            fwd.total() - published
                        ),
                    );
                }
                _ => {}
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    let Feed {
        join,
        messages,
        snapshots,
        ..
    } = feed;
    let counts = join()?.streams;
    // What the reader drained at its stop goes out too.
    for m in messages.try_iter() {
        fwd.message(&m, rig, &bridge_pub);
    }
    for s in snapshots.iter().flat_map(|r| r.try_iter()) {
        fwd.snapshot(&s);
    }
    if let Some(c) = commands {
        c.join();
    }
    let elapsed = started.elapsed().as_secs_f64();
    let published: [u64; STREAM_COUNT] =
        std::array::from_fn(|i| numbers[i].load(Ordering::Relaxed));
    rig_runtime::say!(
        "rig-bridge {name}: {elapsed:.1} s, telemetry {} received, {} published; events {}; \
         snapshots {}",
        counts[2].messages,
        published[2],
        published[3],
        published[SNAPSHOT_STREAM]
    );
    Ok(json!({
        "rig": name,
        "session": id,
        "duration_s": elapsed,
        "decimate": a.decimate,
        "control": a.allow_control,
        "streams": (0..STREAM_COUNT).map(|i| {
            let mut v = json!({"published": published[i]});
            if i < 7 {
                v["received"] = counts[i].messages.into();
                v["gaps"] = counts[i].gaps.into();
                v["restarts"] = counts[i].restarts.into();
            }
            (super::suffix(i).to_string(), v)
        }).collect::<serde_json::Map<_, _>>(),
    }))
}

/// How long the bridge lets the rig's messages gather before it publishes them.
const BATCH: Duration = Duration::from_millis(1);

/// The forwarding loop's state: the publishers, each stream's next number, the decimation.
struct Forward<'a> {
    publishers: &'a [zenoh::pubsub::Publisher<'static>],
    shared: &'a Mutex<Shared>,
    seq: &'a Numbers,
    decimate: Decimate,
    session: u64,
    buf: Vec<u8>,
    /// rigd's uptime in its last status: a smaller one is a restarted rigd.
    last_uptime: Option<f64>,
    last_event_seq: Option<u64>,
}

impl Forward<'_> {
    fn total(&self) -> u64 {
        self.seq.iter().map(|n| n.load(Ordering::Relaxed)).sum()
    }

    fn header(&mut self, i: usize, log_time: u64, bridge_in_ns: u64) -> Header {
        Header {
            session: self.session,
            seq: self.seq[i].fetch_add(1, Ordering::Relaxed),
            log_time,
            bridge_in_ns,
            age_ns: 0,
        }
    }

    fn put(&self, i: usize, bytes: &[u8], h: &Header) {
        // A put fails only on a closed session; the numbers tell the receivers of the loss.
        let _ = self.publishers[i]
            .put(bytes.to_vec())
            .attachment(h.encode().to_vec())
            .wait();
    }

    fn message(&mut self, m: &Msg, rig: &RigName, bridge_pub: &zenoh::pubsub::Publisher<'_>) {
        if !self.decimate.keep(m.stream) {
            return;
        }
        let h = self.header(m.stream, m.log_time, m.publish_time);
        self.put(m.stream, m.cdr(), &h);
        // Only the events and the status are kept for the queries: the per-sample streams
        // take no lock.
        let said = match m.stream {
            3 => {
                self.event(m.cdr(), h);
                None
            }
            4 => self.status(m.cdr(), h),
            _ => None,
        };
        if let Some((kind, text)) = said {
            bridge_event(self.shared, bridge_pub, rig, kind, text);
        }
    }

    /// An event of rigd's, kept for the events query.
    fn event(&mut self, cdr: &[u8], h: Header) {
        let mut s = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = decode::<Event>(cdr) {
            if self.last_event_seq.is_some_and(|l| e.seq < l) {
                // rigd's events started again from 0: a new rigd.
                s.events.clear();
            }
            self.last_event_seq = Some(e.seq);
        }
        if s.events.len() == EVENTS_KEPT {
            s.events.pop_front();
        }
        s.events.push_back((cdr.to_vec(), h));
    }

    /// rigd's status, kept for the status query; the bridge event it makes, if any (rigd
    /// found, back after a silence, restarted).
    fn status(&mut self, cdr: &[u8], h: Header) -> Option<(&'static str, String)> {
        let uptime = decode::<RigStatus>(cdr).map(|st| st.uptime_s);
        let restarted = matches!((self.last_uptime, uptime), (Some(l), Some(u)) if u < l);
        self.last_uptime = uptime.or(self.last_uptime);
        let mut s = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        s.status = Some((cdr.to_vec(), h, Instant::now()));
        let was = std::mem::replace(&mut s.rigd, RigdState::Running);
        match was {
            RigdState::NeverSeen => Some((
                "rigd-found",
                "rigd found: its streams are published".to_string(),
            )),
            RigdState::Silent { since } if restarted => Some((
                "rigd-restarted",
                format!(
                    "rigd restarted (silent {:.1} s, its uptime started again); the bridge \
                     follows it",
                    since.elapsed().as_secs_f64()
                ),
            )),
            RigdState::Silent { since } => Some((
                "rigd-back",
                format!(
                    "rigd back after {:.1} s of silence",
                    since.elapsed().as_secs_f64()
                ),
            )),
            RigdState::Running if restarted => Some((
                "rigd-restarted",
                "rigd restarted (its uptime started again); the bridge follows it".to_string(),
            )),
            RigdState::Running => None,
        }
    }

    fn snapshot(&mut self, s: &Snap) {
        mcapfmt::encode_snapshot(&s.bytes, &mut self.buf);
        let h = self.header(SNAPSHOT_STREAM, s.mono_ns, mono_ns());
        let bytes = std::mem::take(&mut self.buf);
        self.put(SNAPSHOT_STREAM, &bytes, &h);
        self.buf = bytes;
    }
}
