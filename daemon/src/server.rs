//! The slow side of rigd: events and status out to iceoryx2 and the log, and the
//! `<rig>/control` request-response server. Nothing here can hold up the control thread: it
//! only exchanges messages with it through bounded queues.

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender};
use crossbeam::queue::ArrayQueue;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as TopicFactory;
use rig_control::config::Config;
use rig_control::{ConfigError, Operator, Refusal};
use rig_protocol::service::CONTROL_SUFFIX;
use rig_protocol::{
    AccelSample, ControlError, ControlOp, ControlRequest, ControlResponse, Event, EventKind, Mode,
    PROTOCOL_VERSION, RigName, RigStatus, SeedFrame, Stage, read_text, write_text,
};
use rig_runtime::freeze::Witness;
use rig_runtime::lifecycle::{Flow, OpenError, PortKind, Task, node, publisher, subscriber};
use rig_runtime::{RigNode, open_control, open_topic};

use crate::rt::{FromRt, RtShared, ToRt};

pub struct ServerChannels {
    pub events: Receiver<Event>,
    pub status: Arc<ArrayQueue<RigStatus>>,
    pub requests: Sender<ToRt>,
    pub responses: Receiver<FromRt>,
    /// rigd's freeze witness: a stall of the control thread is told apart from the machine's.
    pub witness: Option<Arc<Witness>>,
}

/// How long the server waits for the control thread to apply a request.
const RT_ANSWER: Duration = Duration::from_millis(500);

/// How long the server waits for the witness to have looked past a stall it is asked about
/// (it looks every few ms; a CPU still standing still is not waited for longer).
const WITNESS_CATCH_UP: Duration = Duration::from_millis(20);

/// A control-thread stall (a `samples-stopped` event of [`Pipeline::control_stalled`],
/// `value_a` its length in ms) is given `value_b`: the part of it during which the witness
/// saw a CPU of the machine stand still, ms. A stall the machine made is then told from one
/// of rigd's own in the log and in every recording of the event.
///
/// [`Pipeline::control_stalled`]: rig_control::Pipeline::control_stalled
fn attribute_stall(e: &mut Event, witness: &Witness) {
    if EventKind::from_u32(e.kind) != Some(EventKind::SamplesStopped)
        || !read_text(&e.text).starts_with(rig_control::STALL_TEXT)
    {
        return;
    }
    let gap_ns = (e.value_a.max(0.0) * 1e6) as u64;
    witness.catch_up(e.mono_ns, WITNESS_CATCH_UP);
    e.value_b = witness.frozen_ns(e.mono_ns.saturating_sub(gap_ns), e.mono_ns) as f64 * 1e-6;
}

fn log_event(e: &Event) {
    let text = read_text(&e.text);
    if EventKind::from_u32(e.kind) == Some(EventKind::SamplesStopped) && e.value_b > 0.0 {
        let (gap, frozen) = (e.value_a, e.value_b);
        if frozen >= 0.5 * gap {
            // The machine's pause, not rigd's: the safe state was still right (no command
            // went out meanwhile), but nothing is wrong with the controller.
            tracing::warn!(
                seq = e.sample_seq,
                "samples-stopped: the machine stood still for {frozen:.0} ms of the control \
                 thread's {gap:.0} ms pause (freeze witness): {text}"
            );
        } else {
            tracing::warn!(
                seq = e.sample_seq,
                "samples-stopped: {text} (the machine stood still for {frozen:.0} ms of it: \
                 rigd's own share {:.0} ms)",
                gap - frozen
            );
        }
        return;
    }
    let kind = EventKind::from_u32(e.kind).map_or("?", |k| k.as_str());
    match EventKind::from_u32(e.kind) {
        Some(EventKind::Fault) => tracing::error!(seq = e.sample_seq, "{kind}: {text}"),
        Some(EventKind::Alarm | EventKind::SamplesStopped) => {
            tracing::warn!(seq = e.sample_seq, "{kind}: {text}")
        }
        Some(EventKind::Switch) => tracing::debug!(seq = e.sample_seq, "{kind}: {text}"),
        _ => tracing::info!(seq = e.sample_seq, "{kind}: {text}"),
    }
}

fn response(
    id: u64,
    error: ControlError,
    status: RigStatus,
    value: f64,
    msg: &str,
) -> ControlResponse {
    let mut r = ControlResponse {
        request_id: id,
        value,
        status,
        version: PROTOCOL_VERSION,
        error: error as u32,
        ..Default::default()
    };
    write_text(&mut r.message, msg);
    r
}

/// The response code of the control thread's refusal.
pub fn refusal_code(r: &Refusal) -> ControlError {
    match r {
        Refusal::Busy(_) => ControlError::Busy,
        Refusal::Faulted(_) => ControlError::Faulted,
        Refusal::NotAllowed(_) | Refusal::Hot { .. } => ControlError::NotAllowed,
    }
}

/// What a control request asks of rigd once its fields are checked against the protocol
/// and the configuration in force: what the control thread must do is typed, anything
/// malformed is refused before it gets there.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// The latest status.
    Status,
    /// A run-time parameter's current value.
    Get { key: String, value: f64 },
    /// An operator command for the control thread.
    Operate(Operator),
    /// A parameter change: the whole new configuration, already validated.
    Set {
        key: String,
        value: f64,
        config: Box<Config>,
    },
    /// Publish a snapshot of the controller's state now.
    Snapshot,
    /// Adopt the snapshot offered on `<rig>/seed` (a replay's starting point).
    Seed,
}

/// A request refused by [`decode_request`]: the response's code, value and message.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub code: ControlError,
    pub value: f64,
    pub message: String,
}

fn reject(code: ControlError, value: f64, message: String) -> Rejection {
    Rejection {
        code,
        value,
        message,
    }
}

/// Checks a request's version, operation, mode and key, and a parameter change against
/// `mirror` (the configuration in force). Pure: the fuzz target `control_request` drives a
/// `Pipeline` with it the way the server and the control thread do.
pub fn decode_request(req: &ControlRequest, mirror: &Config) -> Result<Request, Rejection> {
    use ControlError as E;
    if req.version != PROTOCOL_VERSION {
        return Err(reject(
            E::Version,
            0.0,
            format!(
                "protocol version {} not supported (rigd speaks {PROTOCOL_VERSION})",
                req.version
            ),
        ));
    }
    let Some(op) = ControlOp::from_u32(req.op) else {
        return Err(reject(
            E::UnknownOp,
            0.0,
            format!("unknown operation {}", req.op),
        ));
    };
    Ok(match op {
        ControlOp::GetStatus => Request::Status,
        ControlOp::GetParam => {
            let key = read_text(&req.key);
            let value = mirror
                .get(&key)
                .map_err(|e| reject(E::UnknownKey, 0.0, e.to_string()))?;
            Request::Get { key, value }
        }
        ControlOp::Arm => Request::Operate(Operator::Arm),
        ControlOp::Disarm => Request::Operate(Operator::Disarm),
        ControlOp::ResetFault => Request::Operate(Operator::ResetFault),
        ControlOp::SetMode => match Mode::from_u32(req.mode) {
            Some(m) => Request::Operate(Operator::SetMode(m)),
            None => {
                let why = format!("unknown mode {}", req.mode);
                return Err(reject(E::BadMode, 0.0, why));
            }
        },
        ControlOp::Snapshot => Request::Snapshot,
        ControlOp::Seed => Request::Seed,
        ControlOp::SetParam => {
            let (key, value) = (read_text(&req.key), req.value);
            let config = mirror.with(&key, value).map_err(|e| {
                let code = match e {
                    ConfigError::UnknownKey(_) => E::UnknownKey,
                    _ => E::OutOfRange,
                };
                reject(code, value, e.to_string())
            })?;
            Request::Set {
                key,
                value,
                config: Box::new(config),
            }
        }
    })
}

/// Warns of the events a counter says were dropped since the last warning.
fn warn_dropped(count: &AtomicU64, reported: &mut u64, why: impl std::fmt::Display) {
    let now = count.load(Ordering::Relaxed);
    if now > *reported {
        tracing::warn!("{} events were dropped ({why})", now - *reported);
        *reported = now;
    }
}

/// The server as a [`Task`]: its ports, the configuration it mirrors (for `get` and `set`)
/// and the latest status. Runs until the stop request; its safe step goes on until the
/// control thread has finished, then publishes what is left.
pub struct ServerTask {
    events_pub: Publisher<ipc::Service, Event, ()>,
    status_pub: Publisher<ipc::Service, RigStatus, ()>,
    server: ControlServer,
    /// The replay's seeds (`<rig>/seed`) and the source's service, whose publishers say
    /// whether a source runs.
    seeds: Subscriber<ipc::Service, SeedFrame, ()>,
    source: TopicFactory<ipc::Service, AccelSample, ()>,
    _node: RigNode,
    ch: ServerChannels,
    shared: Arc<RtShared>,
    /// Set when the control thread is over (its safe step ran).
    rt_done: Arc<AtomicBool>,
    mirror: Config,
    latest: RigStatus,
    last_status_pub: Instant,
    next_id: u64,
    reported_drops: u64,
    reported_over_limit: u64,
}

type ControlServer =
    iceoryx2::port::server::Server<ipc::Service, ControlRequest, (), ControlResponse, ()>;

impl ServerTask {
    /// Creates the server's ports and waits for the control thread's first status.
    pub fn open(
        rig: RigName,
        cfg: Config,
        ch: ServerChannels,
        shared: Arc<RtShared>,
        rt_done: Arc<AtomicBool>,
    ) -> Result<Self, OpenError> {
        let node = node(&rig, "rigd-ctl")?;
        let events_pub = publisher::<Event>(&node)?;
        let status_pub = publisher::<RigStatus>(&node)?;
        let server = open_control(&node)?
            .server_builder()
            .create()
            .map_err(|e| OpenError::AlreadyRunning {
                kind: PortKind::Server,
                service: rig.service(CONTROL_SUFFIX),
                process: "rigd",
                rig: rig.to_string(),
                reason: format!("{e:?}"),
            })?;
        let seeds = subscriber::<SeedFrame>(&node, 2, None)?;
        let source = open_topic::<AccelSample>(&node).map_err(OpenError::from)?;
        let mut task = Self {
            events_pub,
            status_pub,
            server,
            seeds,
            source,
            _node: node,
            ch,
            shared,
            rt_done,
            mirror: cfg,
            latest: RigStatus::default(),
            last_status_pub: Instant::now(),
            next_id: 1,
            reported_drops: 0,
            reported_over_limit: 0,
        };
        // The control thread publishes its first status right away; answer nobody before it.
        let t0 = Instant::now();
        while task.latest.version == 0 && t0.elapsed() < Duration::from_secs(2) {
            match task.ch.status.pop() {
                Some(s) => task.latest = s,
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
        task.last_status_pub = Instant::now();
        Ok(task)
    }

    /// One turn: events and status out, then (unless `finishing`) the operators' requests.
    fn turn(&mut self, finishing: bool) {
        let mut busy = self.forward_events();
        while let Some(s) = self.ch.status.pop() {
            // A snapshot taken before the answer to an operator request is older than it.
            if s.uptime_s >= self.latest.uptime_s {
                self.latest = s;
            }
        }
        if self.last_status_pub.elapsed() >= Duration::from_millis(100) || finishing {
            self.last_status_pub = Instant::now();
            let _ = self.status_pub.send_copy(self.latest);
            // A subscriber that connects late gets the event history when the publisher
            // updates its connections, which otherwise only happens on the next event.
            let _ = self.events_pub.update_connections();
        }
        if finishing {
            return;
        }
        busy |= self.serve();
        if !busy {
            // Operators wait at most 5 ms more for an answer; an idle rigd costs ~0.2 % of a
            // core instead of 2 % (1000 wake-ups a second).
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The control thread's events to the log and `<rig>/events`; true if there were any.
    fn forward_events(&mut self) -> bool {
        let mut busy = false;
        while let Ok(mut e) = self.ch.events.try_recv() {
            busy = true;
            if let Some(w) = &self.ch.witness {
                attribute_stall(&mut e, w);
            }
            log_event(&e);
            let _ = self.events_pub.send_copy(e);
        }
        warn_dropped(
            &self.shared.events_dropped,
            &mut self.reported_drops,
            "the event queue was full",
        );
        warn_dropped(
            &self.shared.events_over_limit,
            &mut self.reported_over_limit,
            format_args!(
                "more than {} in one sample",
                rig_control::outcome::MAX_EVENTS
            ),
        );
        busy
    }

    /// Answers the waiting requests; true if there were any.
    fn serve(&mut self) -> bool {
        let mut busy = false;
        while let Ok(Some(active)) = self.server.receive() {
            busy = true;
            let resp = self.answer(&active);
            if let Err(e) = active.send_copy(resp) {
                tracing::warn!("could not answer a control request: {e:?}");
            }
        }
        busy
    }

    fn answer(&mut self, req: &ControlRequest) -> ControlResponse {
        let id = req.request_id;
        let latest = self.latest;
        match decode_request(req, &self.mirror) {
            Err(r) => response(id, r.code, latest, r.value, &r.message),
            Ok(Request::Status) => {
                let st = Stage::from_u32(latest.stage).map_or("?", |s| s.as_str());
                response(id, ControlError::Ok, latest, 0.0, &format!("stage {st}"))
            }
            Ok(Request::Get { key, value }) => response(
                id,
                ControlError::Ok,
                latest,
                value,
                &format!("{key} = {value}"),
            ),
            Ok(Request::Operate(op)) => self.operate(id, op),
            Ok(Request::Set { key, value, config }) => self.set_param(id, &key, value, config),
            Ok(Request::Snapshot) => match self.ask_rt(|rid| ToRt::Snapshot { id: rid }) {
                Some(FromRt::Snapshot {
                    taken: true,
                    status,
                    ..
                }) => response(
                    id,
                    ControlError::Ok,
                    status,
                    0.0,
                    &format!("snapshot at sample {} published", status.last_seq),
                ),
                Some(FromRt::Snapshot { status, .. }) => response(
                    id,
                    ControlError::Busy,
                    status,
                    0.0,
                    "no snapshot slot free (the state thread is behind); try again",
                ),
                _ => no_answer(id, self.latest, 0.0),
            },
            Ok(Request::Seed) => self.seed(id),
        }
    }

    /// A replay's seed from `<rig>/seed`: refused while a source runs, for another
    /// configuration, or when it does not decode; else carried on from by the control
    /// thread.
    fn seed(&mut self, id: u64) -> ControlResponse {
        let latest = self.latest;
        let refuse = |code, msg: &str| response(id, code, latest, 0.0, msg);
        match self.source.dynamic_config().number_of_publishers() {
            0 => {}
            _ => {
                return refuse(
                    ControlError::NotAllowed,
                    "a source is running on this rig (stop plant-sim or rig-daq first)",
                );
            }
        }
        let mut frame = None;
        while let Ok(Some(f)) = self.seeds.receive() {
            frame = Some(f.frame);
        }
        let Some(frame) = frame else {
            return refuse(
                ControlError::NotAllowed,
                "no snapshot offered on <rig>/seed",
            );
        };
        let snap = match rig_control::snapshot::decode(frame.payload()) {
            Ok(s) => Box::new(s),
            Err(e) => return refuse(ControlError::OutOfRange, &format!("seed refused: {e}")),
        };
        let differs = match crate::state::fits(&snap, &self.mirror.to_toml()) {
            Ok(d) => d,
            Err(why) => return refuse(ControlError::BadMode, &format!("seed refused: {why}")),
        };
        let reconfigure = !differs.is_empty();
        match self.ask_rt(|rid| ToRt::Seed {
            id: rid,
            snap,
            reconfigure,
        }) {
            Some(FromRt::Seeded {
                result,
                returned,
                status,
                ..
            }) => {
                self.latest = status;
                let (seq, t) = (returned.header.last_seq, returned.header.last_t_ns);
                drop(returned);
                match result {
                    Ok(()) => response(
                        id,
                        ControlError::Ok,
                        status,
                        seq as f64,
                        &format!(
                            "seeded at seq {seq} ({:.3} s){}",
                            t as f64 * 1e-9,
                            if reconfigure {
                                format!(", under this rigd's {}", differs.join(", "))
                            } else {
                                String::new()
                            }
                        ),
                    ),
                    Err(why) => response(
                        id,
                        ControlError::NotAllowed,
                        status,
                        0.0,
                        &format!("seed refused: {why}"),
                    ),
                }
            }
            _ => no_answer(id, self.latest, 0.0),
        }
    }

    /// An operator command, applied by the control thread.
    fn operate(&mut self, id: u64, op: Operator) -> ControlResponse {
        match self.ask_rt(|rid| ToRt::Op { id: rid, op }) {
            Some(FromRt::Done {
                result: Ok(()),
                status,
                ..
            }) => {
                self.latest = status;
                let what = match op {
                    Operator::Arm => "armed".to_string(),
                    Operator::Disarm => "disarmed".to_string(),
                    Operator::ResetFault => "fault reset".to_string(),
                    Operator::SetMode(m) => format!("mode {m}"),
                };
                response(id, ControlError::Ok, status, 0.0, &what)
            }
            Some(FromRt::Done {
                result: Err(r),
                status,
                ..
            }) => {
                self.latest = status;
                response(id, refusal_code(&r), status, 0.0, &r.to_string())
            }
            _ => no_answer(id, self.latest, 0.0),
        }
    }

    /// A parameter change (checked against the mirror by [`decode_request`]), swapped in by
    /// the control thread.
    fn set_param(&mut self, id: u64, key: &str, value: f64, new: Box<Config>) -> ControlResponse {
        let copy = (*new).clone();
        let toml: Arc<str> = copy.to_toml().into();
        match self.ask_rt(|rid| ToRt::Config {
            id: rid,
            cfg: new,
            toml,
        }) {
            Some(FromRt::Applied {
                old,
                old_toml,
                status,
                ..
            }) => {
                // The old configuration is dropped here, not on the control thread.
                drop((old, old_toml));
                self.mirror = copy;
                self.latest = status;
                tracing::info!(
                    "parameter {key} = {value} applied at sample {}",
                    status.last_seq
                );
                response(
                    id,
                    ControlError::Ok,
                    status,
                    value,
                    &format!("{key} = {value} applied at sample {}", status.last_seq),
                )
            }
            Some(FromRt::Refused {
                refusal, status, ..
            }) => {
                self.latest = status;
                response(
                    id,
                    refusal_code(&refusal),
                    status,
                    value,
                    &refusal.to_string(),
                )
            }
            _ => no_answer(id, self.latest, value),
        }
    }

    /// Sends a request (numbered by the server) to the control thread and waits for its
    /// answer, at most [`RT_ANSWER`].
    fn ask_rt(&mut self, req: impl FnOnce(u64) -> ToRt) -> Option<FromRt> {
        let id = self.next_id;
        self.next_id += 1;
        if self.ch.requests.try_send(req(id)).is_err() {
            return None;
        }
        let deadline = Instant::now() + RT_ANSWER;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.ch.responses.recv_timeout(left) {
                Ok(r) => {
                    let rid = match &r {
                        FromRt::Done { id, .. }
                        | FromRt::Applied { id, .. }
                        | FromRt::Refused { id, .. }
                        | FromRt::Snapshot { id, .. }
                        | FromRt::Seeded { id, .. } => *id,
                    };
                    if rid == id {
                        return Some(r);
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {
                    return None;
                }
            }
        }
    }
}

/// The answer when the control thread did not answer in time.
fn no_answer(id: u64, latest: RigStatus, value: f64) -> ControlResponse {
    response(
        id,
        ControlError::NotAllowed,
        latest,
        value,
        "the control thread did not answer within 500 ms",
    )
}

impl Task for ServerTask {
    type Ready = ();
    type Error = Infallible;
    type Output = ();

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, Infallible> {
        self.turn(false);
        Ok(Flow::Continue)
    }

    /// Goes on (events, status, requests) until the control thread has finished its own
    /// safe step, then publishes what is left: the last status and events reach the clients.
    fn safe(mut self) {
        loop {
            let finishing = self.rt_done.load(Ordering::Relaxed);
            self.turn(finishing);
            if finishing {
                break;
            }
        }
    }
}
