//! `rigctl replay`: a recording's samples through a running rigd, bit for bit. rigctl is the
//! source: it publishes the recorded `<rig>/accel` samples (their own sequence numbers, sample
//! times and flags) in lock-step, each once rigd has answered the one before, and collects
//! rigd's commands. The pipeline decides from sample time only, so the same configuration
//! gives the same commands; a changed one shows what the change would have done on real data.
//! A recording that began inside a source session (or `--from`) starts from the recorded
//! rigd's snapshot before its first replayed sample: rigd is seeded with it
//! (docs/architecture.md, *State that outlives a rigd*), so that it carries on from the
//! recorded state instead of measuring its offsets on other samples.
//! Where the recorded rigd saw its samples stop (a wall-clock timeout), the replay stops
//! them as long, so that rigd sees what it saw; the samples it skipped as too old (its
//! `samples-skipped` events: its loop or the machine stood still) go out aged past any
//! sample timeout, so that rigd skips the same ones.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use rig_control::config::{Config, RuntimeKey, differing_keys, shapes_decisions};
use rig_control::snapshot::{self, Snapshot};
use rig_protocol::service::ACCEL_BUFFER;
use rig_protocol::{
    AccelSample, CoilCommand, CoilState, CommandReason, ControlOp, Event, EventKind, RigName,
    RigStatus, SeedFrame, SnapshotFrame, Stage, read_text, sample_flags,
};
use rig_runtime::lifecycle::{self, listener, node, notifier, subscriber};
use rig_runtime::{RigNode, WaitMode, create_source_publisher, mono_ns, open_topic, wait};
use serde_json::{Value, json};

use crate::ctl::Ctl;
use crate::mcapfmt::{Recording, SnapshotMessage};

#[derive(Debug, clap::Args, Clone)]
pub struct ReplayArgs {
    /// The recording (`rigctl record`). One that began inside a source session replays
    /// from the recorded rigd's first snapshot in it (rigd seeded with it); one that began
    /// before the source from its first sample.
    pub file: PathBuf,
    /// Start this many seconds after the recording's first sample: rigd is seeded with the
    /// last snapshot at or before that time and the replay carries on from there.
    #[arg(long, value_name = "S")]
    pub from: Option<f64>,
    /// Where the running rigd's configuration differs from the recorded one, set it to the
    /// recorded values first (run-time parameters; any other key needs a rigd started with
    /// the recorded configuration, `rigctl export FILE --config recorded.toml`).
    #[arg(long)]
    pub use_recorded_config: bool,
    /// Compare rigd's commands with the recorded ones, sample by sample (state, level and
    /// reason per answered sample); exit 1 on any mismatch.
    #[arg(long)]
    pub check: bool,
    /// Write one CSV row per sample: seq, the recorded and the replayed command.
    #[arg(long, value_name = "FILE")]
    pub answers: Option<PathBuf>,
    /// Print the report as JSON ({"samples", "compared", "mismatches", "first_mismatch",
    /// "switching", "zeta_eq_live", ...}).
    #[arg(long)]
    pub json: bool,
}

/// What rigd answered a sample with (the first command for it that is not a timeout or
/// shutdown command, which answer no sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    pub state: u32,
    pub level: f64,
    pub reason: u32,
    pub stage: u32,
}

impl Answer {
    fn of(c: &CoilCommand) -> Self {
        Self {
            state: c.state,
            level: c.level,
            reason: c.reason,
            stage: c.stage,
        }
    }

    fn json(&self) -> Value {
        json!({
            "state": CoilState::from_u32(self.state).map_or("?", CoilState::as_str),
            "level": self.level,
            "reason": CommandReason::from_u32(self.reason).map_or("?", CommandReason::as_str),
            "stage": Stage::from_u32(self.stage).map_or("?", Stage::as_str),
        })
    }
}

/// Commands that answer a sample (not the safe state of a timeout, a shutdown or a lost board).
fn answers_a_sample(c: &CoilCommand) -> bool {
    !matches!(
        CommandReason::from_u32(c.reason),
        Some(CommandReason::SampleTimeout | CommandReason::Shutdown | CommandReason::SourceLost)
    )
}

/// Answers per sample sequence number, the first one of each.
pub fn answers(commands: &[CoilCommand]) -> BTreeMap<u64, Answer> {
    let mut out = BTreeMap::new();
    for c in commands.iter().filter(|c| answers_a_sample(c)) {
        out.entry(c.answers_seq).or_insert_with(|| Answer::of(c));
    }
    out
}

/// The comparison of two runs' answers.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Samples answered in both.
    pub compared: u64,
    pub mismatches: u64,
    /// (seq, recorded, replayed) of the first mismatch.
    pub first: Option<(u64, Answer, Answer)>,
    /// Samples answered in one run only.
    pub unanswered: u64,
}

/// Sample by sample: state, reason and level (bit for bit) of the answer.
pub fn compare(recorded: &BTreeMap<u64, Answer>, replayed: &BTreeMap<u64, Answer>) -> Comparison {
    let mut c = Comparison {
        compared: 0,
        mismatches: 0,
        first: None,
        unanswered: 0,
    };
    for (seq, r) in recorded {
        let Some(p) = replayed.get(seq) else {
            c.unanswered += 1;
            continue;
        };
        c.compared += 1;
        let same =
            r.state == p.state && r.reason == p.reason && r.level.to_bits() == p.level.to_bits();
        if !same {
            c.mismatches += 1;
            c.first.get_or_insert((*seq, *r, *p));
        }
    }
    c.unanswered += replayed
        .keys()
        .filter(|s| !recorded.contains_key(s))
        .count() as u64;
    c
}

/// How a run switched: coil state changes, the fraction of answers with the coils on, and
/// the shocks handled (entries into the shock stage).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switching {
    pub switches: u64,
    pub on_fraction: f64,
    pub shocks: u64,
}

pub fn switching(answers: &BTreeMap<u64, Answer>) -> Switching {
    let (mut switches, mut on, mut shocks) = (0u64, 0u64, 0u64);
    let mut last: Option<&Answer> = None;
    for a in answers.values() {
        if let Some(l) = last {
            switches += u64::from(l.state != a.state);
            shocks += u64::from(a.stage == Stage::Shock as u32 && l.stage != a.stage);
        }
        on += u64::from(a.state == CoilState::On as u32);
        last = Some(a);
    }
    Switching {
        switches,
        on_fraction: if answers.is_empty() {
            0.0
        } else {
            on as f64 / answers.len() as f64
        },
        shocks,
    }
}

/// Where the recorded rigd saw its samples stop: after which sample, for how long (ms).
fn recorded_stops(events: &[Event]) -> BTreeMap<u64, f64> {
    events
        .iter()
        .filter(|e| EventKind::from_u32(e.kind) == Some(EventKind::SamplesStopped))
        .map(|e| (e.sample_seq, e.value_a))
        .collect()
}

/// The sample ranges (first, last seq) the recorded rigd skipped as too old, in order.
fn recorded_skips(events: &[Event]) -> Vec<(u64, u64)> {
    let mut v: Vec<(u64, u64)> = events.iter().filter_map(Event::skipped_range).collect();
    v.sort_unstable();
    v
}

/// Whether `seq` lies in one of the sorted `ranges`.
fn in_ranges(ranges: &[(u64, u64)], seq: u64) -> bool {
    let i = ranges.partition_point(|r| r.1 < seq);
    ranges.get(i).is_some_and(|r| r.0 <= seq)
}

/// How old a replayed sample that the recorded rigd skipped is made: past the longest sample
/// timeout a configuration may set (`safety.sample_timeout_ms` ≤ 60 000), so that any rigd
/// skips it.
const AGED_NS: u64 = 61_000_000_000;

/// rigd must answer each sample within this; a resend goes out after `RESEND`.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);
const RESEND: Duration = Duration::from_millis(200);

/// The replay's source: the ports plant-sim uses.
struct Source {
    accel: Publisher<ipc::Service, AccelSample, ()>,
    wake: Notifier<ipc::Service>,
    coil: Subscriber<ipc::Service, CoilCommand, ()>,
    coil_wake: Listener<ipc::Service>,
    _node: RigNode,
    got: Vec<CoilCommand>,
}

impl Source {
    fn open(rig: &RigName) -> Result<Self> {
        let node = node(rig, "rigctl-replay")?;
        let accel = create_source_publisher(&node).with_context(|| {
            format!("cannot be the source of rig {rig} (is plant-sim or rig-daq running on it?)")
        })?;
        let coil_topic = open_topic::<CoilCommand>(&node)?;
        if coil_topic.dynamic_config().number_of_publishers() == 0 {
            bail!(
                "rigd is not running on rig {:?} (nobody publishes {rig}/coil); start a fresh \
                 `rigd --rig {}` with the configuration to try",
                rig.as_str(),
                rig.as_str()
            );
        }
        Ok(Self {
            accel,
            wake: notifier::<AccelSample>(&node)?,
            coil: subscriber::<CoilCommand>(&node, ACCEL_BUFFER, None)?,
            coil_wake: listener::<CoilCommand>(&node)?,
            _node: node,
            got: Vec::new(),
        })
    }

    fn send(&self, s: AccelSample) -> Result<()> {
        self.send_at(s, mono_ns())
    }

    /// Publishes `s` stamped as published at `publish_mono_ns`.
    fn send_at(&self, mut s: AccelSample, publish_mono_ns: u64) -> Result<()> {
        s.publish_mono_ns = publish_mono_ns;
        self.accel
            .send_copy(s)
            .map_err(|e| anyhow!("cannot publish sample {}: {e:?}", s.seq))?;
        let _ = self.wake.notify();
        Ok(())
    }

    /// Takes rigd's commands until `done` says so (true) or the timeout (false); resends
    /// `sample` meanwhile when `resend`.
    fn until(
        &mut self,
        sample: &AccelSample,
        stop: &AtomicBool,
        resend: bool,
        done: impl Fn(&CoilCommand) -> bool,
    ) -> Result<bool> {
        let (start, mut sent) = (Instant::now(), Instant::now());
        loop {
            let mut finished = false;
            while let Ok(Some(c)) = self.coil.receive() {
                finished |= done(&c);
                self.got.push(*c);
            }
            if finished || stop.load(Ordering::Relaxed) {
                return Ok(true);
            }
            if start.elapsed() > ANSWER_TIMEOUT {
                return Ok(false);
            }
            if resend && sent.elapsed() > RESEND {
                self.send(*sample)?;
                sent = Instant::now();
            }
            wait::idle(WaitMode::Event, &self.coil_wake, Duration::from_millis(5));
        }
    }
}

/// Publishes every sample in lock-step, with the recorded sample stops and skips; returns
/// rigd's commands.
fn drive(
    rig: &RigName,
    samples: &[AccelSample],
    stops: &BTreeMap<u64, f64>,
    skips: &[(u64, u64)],
    stop: &AtomicBool,
) -> Result<Vec<CoilCommand>> {
    let mut src = Source::open(rig)?;
    for s in samples {
        if stop.load(Ordering::Relaxed) {
            bail!("interrupted");
        }
        if in_ranges(skips, s.seq) {
            // rigd answers no sample it skips: the next one follows at once, behind it in the
            // same queue. (Stamp 1, not 0: 0 says "no stamp" and is never too old.)
            src.send_at(*s, mono_ns().saturating_sub(AGED_NS).max(1))?;
            continue;
        }
        src.send(*s)?;
        if !src.until(s, stop, true, |c| {
            c.answers_seq >= s.seq && answers_a_sample(c)
        })? {
            bail!(
                "rigd did not answer sample {} within {ANSWER_TIMEOUT:?} (stopped, faulted or \
                 stuck? see rigctl status)",
                s.seq
            );
        }
        if let Some(ms) = stops.get(&s.seq) {
            // As long a silence as rigd saw (its timeout is wall clock), then its timeout
            // command, so that the next sample finds it stopped, as it did.
            std::thread::sleep(Duration::from_secs_f64(ms.clamp(0.0, 60_000.0) * 1e-3));
            let timed_out = src.until(s, stop, false, |c| {
                c.reason == CommandReason::SampleTimeout as u32
            })?;
            if !timed_out {
                rig_runtime::say!(
                    "rigctl replay: the recorded rigd saw its samples stop after seq {} ({ms:.0} \
                     ms); this rigd did not (a shorter silence than its sample timeout): the \
                     decisions after it may differ",
                    s.seq
                );
            }
        }
    }
    // The commands still on their way.
    std::thread::sleep(Duration::from_millis(50));
    while let Ok(Some(c)) = src.coil.receive() {
        src.got.push(*c);
    }
    Ok(src.got)
}

fn write_answers(
    path: &std::path::Path,
    rec: &BTreeMap<u64, Answer>,
    rep: &BTreeMap<u64, Answer>,
) -> Result<()> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(
        w,
        "seq,recorded_state,recorded_level,recorded_reason,replayed_state,replayed_level,replayed_reason"
    )?;
    let cell = |a: Option<&Answer>| {
        a.map_or(",,".into(), |a| {
            format!("{},{},{}", a.state, a.level, a.reason)
        })
    };
    let seqs: std::collections::BTreeSet<u64> = rec.keys().chain(rep.keys()).copied().collect();
    for s in seqs {
        writeln!(w, "{s},{},{}", cell(rec.get(&s)), cell(rep.get(&s)))?;
    }
    w.flush()?;
    Ok(())
}

fn switching_json(s: &Switching) -> Value {
    json!({"switches": s.switches, "on_fraction": s.on_fraction, "shocks": s.shocks})
}

/// Where a replay starts: the first sample replayed and the snapshot rigd is seeded with
/// (none: a cold start, the recording began with its source session).
struct Start {
    first: usize,
    seed: Option<(Snapshot, Vec<u8>)>,
}

/// The start of a replay: from `--from` (seconds after the first sample) or the
/// recording's beginning, the last snapshot at or before it whose next sample is in the
/// recording; a recording that began with its source session (its first sample is a new
/// session's) replays from a cold start instead when not asked for a later point.
fn start_of(
    samples: &[AccelSample],
    snapshots: &[SnapshotMessage],
    from_s: Option<f64>,
) -> Result<Start> {
    let first = &samples[0];
    let session_start = first.flags & sample_flags::NEW_SESSION != 0;
    if from_s.is_none_or(|f| f <= 0.0) && session_start {
        return Ok(Start {
            first: 0,
            seed: None,
        });
    }
    let decoded: Vec<(Snapshot, &[u8])> = snapshots
        .iter()
        .filter_map(|m| match snapshot::decode(&m.bytes) {
            Ok(s) => Some((s, m.bytes.as_slice())),
            Err(e) => {
                rig_runtime::say!("rigctl replay: a recorded snapshot is unreadable: {e}");
                None
            }
        })
        // The sample after the snapshot's state must be in the recording.
        .filter(|(s, _)| s.header.last_seq + 1 >= first.seq)
        .filter(|(s, _)| samples.last().is_some_and(|l| l.seq > s.header.last_seq))
        .collect();
    let chosen = match from_s {
        Some(f) => {
            let at = first.t_ns.saturating_add((f.max(0.0) * 1e9) as u64);
            decoded.into_iter().rfind(|(s, _)| s.header.last_t_ns <= at)
        }
        None => decoded.into_iter().next(),
    };
    let Some((snap, bytes)) = chosen else {
        if session_start {
            bail!(
                "no snapshot of rigd at or before --from {} s in the recording: it began \
                 with its source session, so a replay without --from starts at its beginning",
                from_s.unwrap_or(0.0)
            );
        }
        bail!(
            "no snapshot of rigd {} in the recording to start from (recorded by an older \
             rigctl, or no rigd ran); it began inside a source session (seq {}), where a \
             fresh rigd would measure its offsets on other samples than the recorded one did",
            from_s.map_or("at its beginning".into(), |f| format!("at or before {f} s")),
            first.seq
        );
    };
    let first = samples.partition_point(|s| s.seq <= snap.header.last_seq);
    Ok(Start {
        first,
        seed: Some((snap, bytes.to_vec())),
    })
}

/// The configuration of the rigd on `rig`, from a snapshot it publishes on request.
fn running_config(rig: &RigName, ctl: &mut Ctl) -> Result<String> {
    let node = node(rig, "rigctl-replay-config")?;
    let sub = subscriber::<SnapshotFrame>(&node, 4, None)?;
    let asked = mono_ns();
    ctl.op(ControlOp::Snapshot)
        .context("cannot ask rigd for a snapshot (its configuration)")?;
    let t0 = Instant::now();
    while t0.elapsed() < ANSWER_TIMEOUT {
        while let Ok(Some(f)) = sub.receive() {
            if f.mono_ns >= asked {
                let s =
                    snapshot::decode(SnapshotFrame::payload(&f)).context("rigd's own snapshot")?;
                return Ok(s.config_toml);
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    bail!("rigd published no snapshot within {ANSWER_TIMEOUT:?} of the request")
}

/// Sets the running rigd's run-time parameters that differ to the recorded values; fails
/// naming the others.
fn use_recorded(ctl: &mut Ctl, recorded: &str, differs: &[String], file: &str) -> Result<()> {
    let rec = Config::from_toml(recorded).context("the recorded configuration")?;
    let fixed: Vec<&str> = differs
        .iter()
        .map(String::as_str)
        .filter(|k| RuntimeKey::find(k).is_none())
        .collect();
    if !fixed.is_empty() {
        bail!(
            "{} differ(s) from the recording and is not a run-time parameter: start rigd \
             with the recorded configuration (`rigctl export {file} --config recorded.toml`, \
             then `rigd --config recorded.toml`)",
            fixed.join(", ")
        );
    }
    for k in differs {
        let v = rec.get(k)?;
        ctl.set(k, v)
            .with_context(|| format!("cannot set {k} = {v} on rigd"))?;
        rig_runtime::say!("rigctl replay: {k} = {v} (the recorded value)");
    }
    Ok(())
}

/// Offers `bytes` on `<rig>/seed` and asks rigd to carry on from it.
fn seed(rig: &RigName, ctl: &mut Ctl, bytes: &[u8]) -> Result<String> {
    let node = node(rig, "rigctl-replay-seed")?;
    let publisher = lifecycle::publisher::<SeedFrame>(&node)?;
    let frame = SnapshotFrame::of(bytes, mono_ns())
        .with_context(|| format!("the snapshot ({} bytes) does not fit a frame", bytes.len()))?;
    publisher
        .send_copy(SeedFrame { frame })
        .map_err(|e| anyhow!("cannot offer the seed: {e:?}"))?;
    let r = ctl.op(ControlOp::Seed).context("rigd refused the seed")?;
    Ok(read_text(&r.message))
}

pub fn run(rig: &RigName, a: &ReplayArgs) -> Result<bool> {
    let recording = Recording::load(&a.file)?;
    let all = recording.decoded::<AccelSample>();
    if all.is_empty() {
        bail!(
            "{} has no {}/accel samples to replay",
            a.file.display(),
            recording.rig
        );
    }
    let file = a.file.display().to_string();
    let start = start_of(&all, recording.snapshots(), a.from)?;
    let samples = &all[start.first..];
    if samples.is_empty() {
        bail!("no recorded sample after the snapshot to start from");
    }
    let from_seq = samples[0].seq;
    let recorded: BTreeMap<u64, Answer> = answers(&recording.decoded::<CoilCommand>())
        .into_iter()
        .filter(|(seq, _)| *seq >= from_seq)
        .collect();
    let events = recording.decoded::<Event>();
    let stops = recorded_stops(&events);
    let skips = recorded_skips(&events);
    let skipped: u64 = samples.iter().filter(|s| in_ranges(&skips, s.seq)).count() as u64;
    let mut ctl = Ctl::connect(rig)?;
    // The configuration the recorded decisions were made with, against the running rigd's.
    let recorded_config = match &start.seed {
        Some((s, _)) => Some(s.config_toml.clone()),
        None => recording.config_at(samples[0].t_ns).map(str::to_owned),
    };
    // Keys that act only at start-up or on the process (`control.start_armed`, `timing.*`)
    // are listed apart: the decisions do not depend on them.
    let (mut differs, mut start_only) = (Vec::new(), Vec::new());
    if let Some(rc) = &recorded_config {
        (differs, start_only) = differing_keys(rc, &running_config(rig, &mut ctl)?)
            .into_iter()
            .partition(|k| shapes_decisions(k));
        if a.use_recorded_config && !differs.is_empty() {
            use_recorded(&mut ctl, rc, &differs, &file)?;
            let left: Vec<String> = differing_keys(rc, &running_config(rig, &mut ctl)?)
                .into_iter()
                .filter(|k| shapes_decisions(k))
                .collect();
            if !left.is_empty() {
                bail!("rigd's configuration still differs in {}", left.join(", "));
            }
        } else if !differs.is_empty() {
            rig_runtime::say!(
                "rigctl replay: rigd's configuration differs from the recorded one in {} \
                 (--use-recorded-config replays with the recorded one)",
                differs.join(", ")
            );
        }
    } else {
        rig_runtime::say!(
            "rigctl replay: the recording does not say how rigd was configured (recorded by \
             an older rigctl): mismatches may be a configuration's"
        );
    }
    let seeded = match &start.seed {
        Some((snap, bytes)) => {
            let msg = seed(rig, &mut ctl, bytes)?;
            rig_runtime::say!("rigctl replay: {msg}");
            Some(json!({
                "seq": snap.header.last_seq,
                "t_s": snap.header.last_t_ns as f64 * 1e-9,
                "stage": snap.header.stage.as_str(),
                "reason": snap.header.reason.as_str(),
            }))
        }
        None => {
            let before = ctl.op(ControlOp::GetStatus)?.status;
            if before.samples > 0 {
                rig_runtime::say!(
                    "rigctl replay: rigd on rig {rig} has already seen {} samples: a fresh \
                     rigd gives the recorded decisions (its offsets and estimates start \
                     from the recording's)",
                    before.samples
                );
            }
            None
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    let started = Instant::now();
    let replayed = answers(&drive(rig, samples, &stops, &skips, &stop)?);
    let elapsed = started.elapsed().as_secs_f64();
    let after: RigStatus = ctl.op(ControlOp::GetStatus)?.status;
    let recorded_status = recording.decoded::<RigStatus>().last().copied();
    let c = compare(&recorded, &replayed);
    if let Some(path) = &a.answers {
        write_answers(path, &recorded, &replayed)?;
    }
    let lost = samples
        .last()
        .map_or(0, |l| l.seq.saturating_sub(samples[0].seq) + 1)
        - samples.len() as u64;
    let report = json!({
        "file": file,
        "rig": rig.as_str(),
        "seeded": seeded,
        "config_differs": differs,
        "config_differs_start_only": start_only,
        "config": if a.use_recorded_config { "recorded" } else { "rigd's" },
        "samples": samples.len(),
        "recording_gaps": lost,
        "sample_stops": stops.len(),
        "skipped_samples": skipped,
        "compared": c.compared,
        "mismatches": c.mismatches,
        "unanswered": c.unanswered,
        "first_mismatch": c.first.map(|(seq, r, p)| json!({
            "seq": seq, "recorded": r.json(), "replayed": p.json()})),
        "switching": {"recorded": switching_json(&switching(&recorded)),
                      "replayed": switching_json(&switching(&replayed))},
        "zeta_eq_live": {"recorded": recorded_status.map(|s| s.zeta_eq_live),
                         "replayed": after.zeta_eq_live},
        "lost_samples": {"recorded": recorded_status.map(|s| s.lost_samples),
                         "replayed": after.lost_samples},
        "seconds": elapsed,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report_text(&report));
    }
    Ok(!a.check || (c.mismatches == 0 && c.unanswered == 0))
}

fn report_text(r: &Value) -> String {
    let sw = |w: &str| {
        let s = &r["switching"][w];
        format!(
            "{} switches, coils on {:.1} % of samples, {} shock(s)",
            s["switches"],
            s["on_fraction"].as_f64().unwrap_or(0.0) * 100.0,
            s["shocks"]
        )
    };
    let first = match &r["first_mismatch"] {
        Value::Null => String::new(),
        m => format!(
            "first mismatch at seq {}: recorded {} {} ({}), replayed {} {} ({})\n",
            m["seq"],
            m["recorded"]["state"].as_str().unwrap_or("?"),
            m["recorded"]["level"],
            m["recorded"]["reason"].as_str().unwrap_or("?"),
            m["replayed"]["state"].as_str().unwrap_or("?"),
            m["replayed"]["level"],
            m["replayed"]["reason"].as_str().unwrap_or("?"),
        ),
    };
    let seeded = match &r["seeded"] {
        Value::Null => "from a cold start (the recording began with its source session)\n".into(),
        s => format!(
            "seeded with the recorded snapshot at seq {} ({:.3} s, stage {}), replayed from \
             the sample after it\n",
            s["seq"],
            s["t_s"].as_f64().unwrap_or(0.0),
            s["stage"].as_str().unwrap_or("?")
        ),
    };
    let config = match r["config_differs"].as_array() {
        Some(k) if !k.is_empty() => format!(
            "configuration: {} differ(s) from the recorded one: {} ({} used)\n",
            k.len(),
            k.iter()
                .filter_map(Value::as_str)
                .collect::<Vec<_>>()
                .join(", "),
            r["config"].as_str().unwrap_or("?")
        ),
        _ => "configuration: the recorded one\n".into(),
    };
    let config = match r["config_differs_start_only"].as_array() {
        Some(k) if !k.is_empty() => format!(
            "{config}  (also differ, acting only at start-up: {})\n",
            k.iter()
                .filter_map(Value::as_str)
                .collect::<Vec<_>>()
                .join(", ")
        ),
        _ => config,
    };
    format!(
        "{seeded}{config}replayed {} samples of {} in {:.2} s ({} recorded gap(s), {} sample \
         stop(s) and {} skipped sample(s) reproduced)\n\
         compared {}: {} mismatch(es), {} answered in one run only\n{first}\
         recorded: {}\nreplayed: {}\nζ_eq live: recorded {}, replayed {}\n",
        r["samples"],
        r["file"].as_str().unwrap_or("?"),
        r["seconds"].as_f64().unwrap_or(0.0),
        r["recording_gaps"],
        r["sample_stops"],
        r["skipped_samples"],
        r["compared"],
        r["mismatches"],
        r["unanswered"],
        sw("recorded"),
        sw("replayed"),
        r["zeta_eq_live"]["recorded"],
        r["zeta_eq_live"]["replayed"],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(answers_seq: u64, state: CoilState, reason: CommandReason, stage: Stage) -> CoilCommand {
        CoilCommand {
            answers_seq,
            level: if state == CoilState::On { 1.0 } else { 0.0 },
            state: state as u32,
            reason: reason as u32,
            stage: stage as u32,
            ..Default::default()
        }
    }

    #[test]
    fn answers_are_the_first_per_sample_and_ignore_timeouts() {
        use CoilState::*;
        let cmds = [
            cmd(0, On, CommandReason::Hold, Stage::Armed),
            cmd(1, Off, CommandReason::ShockStage, Stage::Shock),
            cmd(1, On, CommandReason::SampleTimeout, Stage::Shock),
            // A resend's second answer does not replace the first.
            cmd(1, On, CommandReason::ShockStage, Stage::Shock),
            cmd(2, On, CommandReason::Law, Stage::Residual),
        ];
        let a = answers(&cmds);
        assert_eq!(a.len(), 3);
        assert_eq!(a[&1].state, Off as u32);
        let s = switching(&a);
        assert_eq!((s.switches, s.shocks), (2, 1));
        assert!((s.on_fraction - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn comparison_is_bit_for_bit_and_names_the_first_mismatch() {
        use CoilState::*;
        let rec = answers(&[
            cmd(5, On, CommandReason::Hold, Stage::Armed),
            cmd(6, Off, CommandReason::Law, Stage::Residual),
            cmd(7, On, CommandReason::Law, Stage::Residual),
        ]);
        let same = compare(&rec, &rec.clone());
        assert_eq!((same.compared, same.mismatches, same.unanswered), (3, 0, 0));
        let mut rep = rec.clone();
        rep.get_mut(&6).unwrap().level = f64::from_bits(0.0f64.to_bits() + 1);
        rep.get_mut(&7).unwrap().state = Off as u32;
        rep.remove(&5);
        rep.insert(8, rec[&7]);
        let c = compare(&rec, &rep);
        assert_eq!((c.compared, c.mismatches, c.unanswered), (2, 2, 2));
        assert_eq!(c.first.unwrap().0, 6);
    }

    #[test]
    fn recorded_sample_stops_come_from_the_events() {
        let e = |kind: EventKind, seq: u64, ms: f64| Event {
            kind: kind as u32,
            sample_seq: seq,
            value_a: ms,
            ..Default::default()
        };
        let stops = recorded_stops(&[
            e(EventKind::SamplesStopped, 900, 50.0),
            e(EventKind::Alarm, 950, 3.0),
            e(EventKind::SamplesStopped, 4000, 120.0),
        ]);
        assert_eq!(
            stops.into_iter().collect::<Vec<_>>(),
            [(900, 50.0), (4000, 120.0)]
        );
    }

    #[test]
    fn recorded_skips_come_from_the_events_and_cover_their_ranges() {
        let e = |kind: EventKind, a: f64, b: f64| Event {
            kind: kind as u32,
            value_a: a,
            value_b: b,
            ..Default::default()
        };
        let skips = recorded_skips(&[
            e(EventKind::SamplesSkipped, 5000.0, 5400.0),
            e(EventKind::SamplesStopped, 120.0, 0.0),
            e(EventKind::SamplesSkipped, 120.0, 120.0),
        ]);
        assert_eq!(skips, [(120, 120), (5000, 5400)]);
        for (seq, inside) in [
            (119, false),
            (120, true),
            (121, false),
            (4999, false),
            (5000, true),
            (5200, true),
            (5400, true),
            (5401, false),
        ] {
            assert_eq!(in_ranges(&skips, seq), inside, "seq {seq}");
        }
        assert!(!in_ranges(&[], 3));
    }
}
