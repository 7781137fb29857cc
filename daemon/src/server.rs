//! The slow side of rigd: events and status out to iceoryx2 and the log, and the
//! `<rig>/control` request-response server. Nothing here can hold up the control thread: it
//! only exchanges messages with it through bounded queues.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender};
use crossbeam::queue::ArrayQueue;
use iceoryx2::port::update_connections::UpdateConnections;
use rig_control::config::Config;
use rig_control::{ConfigError, Operator, Refusal};
use rig_protocol::{
    ControlError, ControlOp, ControlResponse, Event, EventKind, Mode, NodeOptions,
    PROTOCOL_VERSION, RigName, RigStatus, Stage, create_node, open_control, open_topic, read_text,
    write_text,
};

use crate::rt::{FromRt, RtShared, ToRt};

pub struct ServerChannels {
    pub events: Receiver<Event>,
    pub status: Arc<ArrayQueue<RigStatus>>,
    pub requests: Sender<ToRt>,
    pub responses: Receiver<FromRt>,
}

/// How long the server waits for the control thread to apply a request.
const RT_ANSWER: Duration = Duration::from_millis(500);

fn log_event(e: &Event) {
    let text = read_text(&e.text);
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

fn refusal_code(r: &Refusal) -> ControlError {
    match r {
        Refusal::Busy(_) => ControlError::Busy,
        Refusal::Faulted(_) => ControlError::Faulted,
        Refusal::NotAllowed(_) => ControlError::NotAllowed,
    }
}

/// Runs until `stop` and `rt_done` are both set; then publishes what is left.
#[allow(clippy::too_many_arguments)]
pub fn run(
    rig: RigName,
    cfg: Config,
    ch: ServerChannels,
    shared: Arc<RtShared>,
    stop: Arc<AtomicBool>,
    rt_done: Arc<AtomicBool>,
    ready: Sender<Result<(), String>>,
) {
    let setup = || -> Result<_, String> {
        let node = create_node(
            &rig,
            &NodeOptions {
                node_name: "rigd-ctl".into(),
            },
        )
        .map_err(|e| e.to_string())?;
        let events = open_topic::<Event>(&node)
            .map_err(|e| e.to_string())?
            .publisher_builder()
            .create()
            .map_err(|e| format!("cannot publish {rig}/events: {e:?}"))?;
        let status = open_topic::<RigStatus>(&node)
            .map_err(|e| e.to_string())?
            .publisher_builder()
            .create()
            .map_err(|e| format!("cannot publish {rig}/status: {e:?}"))?;
        let server = open_control(&node)
            .map_err(|e| e.to_string())?
            .server_builder()
            .create()
            .map_err(|e| format!("cannot serve {rig}/control: {e:?} (is another rigd running?)"))?;
        Ok((node, events, status, server))
    };
    let (_node, events_pub, status_pub, server) = match setup() {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(()));

    let mut mirror = cfg;
    let mut latest = RigStatus::default();
    // The control thread publishes its first status right away; answer nobody before it.
    let t0 = Instant::now();
    while latest.version == 0 && t0.elapsed() < Duration::from_secs(2) {
        match ch.status.pop() {
            Some(s) => latest = s,
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    let mut last_status_pub = Instant::now();
    let mut next_id = 1u64;
    let mut reported_drops = 0u64;

    let ask_rt = |req: ToRt, id: u64| -> Option<FromRt> {
        if ch.requests.try_send(req).is_err() {
            return None;
        }
        let deadline = Instant::now() + RT_ANSWER;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match ch.responses.recv_timeout(left) {
                Ok(r) => {
                    let rid = match &r {
                        FromRt::Done { id, .. }
                        | FromRt::Applied { id, .. }
                        | FromRt::Refused { id, .. } => *id,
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
    };

    loop {
        let finishing = stop.load(Ordering::Relaxed) && rt_done.load(Ordering::Relaxed);
        let mut busy = false;
        while let Ok(e) = ch.events.try_recv() {
            busy = true;
            log_event(&e);
            let _ = events_pub.send_copy(e);
        }
        let drops = shared.events_dropped.load(Ordering::Relaxed);
        if drops > reported_drops {
            tracing::warn!(
                "{} events were dropped (the event queue was full)",
                drops - reported_drops
            );
            reported_drops = drops;
        }
        while let Some(s) = ch.status.pop() {
            // A snapshot taken before the answer to an operator request is older than it.
            if s.uptime_s >= latest.uptime_s {
                latest = s;
            }
        }
        if last_status_pub.elapsed() >= Duration::from_millis(100) || finishing {
            last_status_pub = Instant::now();
            let _ = status_pub.send_copy(latest);
            // A subscriber that connects late gets the event history when the publisher
            // updates its connections, which otherwise only happens on the next event.
            let _ = events_pub.update_connections();
        }
        if finishing {
            break;
        }

        while let Ok(Some(active)) = server.receive() {
            busy = true;
            let req = *active;
            let id = req.request_id;
            let resp = if req.version != PROTOCOL_VERSION {
                response(
                    id,
                    ControlError::Version,
                    latest,
                    0.0,
                    &format!(
                        "protocol version {} not supported (rigd speaks {PROTOCOL_VERSION})",
                        req.version
                    ),
                )
            } else {
                match ControlOp::from_u32(req.op) {
                    None => response(
                        id,
                        ControlError::UnknownOp,
                        latest,
                        0.0,
                        &format!("unknown operation {}", req.op),
                    ),
                    Some(ControlOp::GetStatus) => {
                        let st = Stage::from_u32(latest.stage).map_or("?", |s| s.as_str());
                        response(id, ControlError::Ok, latest, 0.0, &format!("stage {st}"))
                    }
                    Some(ControlOp::GetParam) => {
                        let key = read_text(&req.key);
                        match mirror.get(&key) {
                            Ok(v) => {
                                response(id, ControlError::Ok, latest, v, &format!("{key} = {v}"))
                            }
                            Err(e) => {
                                response(id, ControlError::UnknownKey, latest, 0.0, &e.to_string())
                            }
                        }
                    }
                    Some(
                        op @ (ControlOp::Arm
                        | ControlOp::Disarm
                        | ControlOp::SetMode
                        | ControlOp::ResetFault),
                    ) => {
                        let op = match op {
                            ControlOp::Arm => Some(Operator::Arm),
                            ControlOp::Disarm => Some(Operator::Disarm),
                            ControlOp::ResetFault => Some(Operator::ResetFault),
                            _ => Mode::from_u32(req.mode).map(Operator::SetMode),
                        };
                        match op {
                            None => response(
                                id,
                                ControlError::BadMode,
                                latest,
                                0.0,
                                &format!("unknown mode {}", req.mode),
                            ),
                            Some(op) => {
                                let rid = next_id;
                                next_id += 1;
                                match ask_rt(ToRt::Op { id: rid, op }, rid) {
                                    Some(FromRt::Done {
                                        result: Ok(()),
                                        status,
                                        ..
                                    }) => {
                                        latest = status;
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
                                        latest = status;
                                        response(id, refusal_code(&r), status, 0.0, &r.to_string())
                                    }
                                    _ => response(
                                        id,
                                        ControlError::NotAllowed,
                                        latest,
                                        0.0,
                                        "the control thread did not answer within 500 ms",
                                    ),
                                }
                            }
                        }
                    }
                    Some(ControlOp::SetParam) => {
                        let key = read_text(&req.key);
                        match mirror.with(&key, req.value) {
                            Err(e) => {
                                let code = match e {
                                    ConfigError::UnknownKey(_) => ControlError::UnknownKey,
                                    _ => ControlError::OutOfRange,
                                };
                                response(id, code, latest, req.value, &e.to_string())
                            }
                            Ok(new) => {
                                let rid = next_id;
                                next_id += 1;
                                let copy = new.clone();
                                match ask_rt(
                                    ToRt::Config {
                                        id: rid,
                                        cfg: Box::new(new),
                                    },
                                    rid,
                                ) {
                                    Some(FromRt::Applied { old, status, .. }) => {
                                        // The old configuration is dropped here, not on the
                                        // control thread.
                                        drop(old);
                                        mirror = copy;
                                        latest = status;
                                        tracing::info!(
                                            "parameter {key} = {} applied at sample {}",
                                            req.value,
                                            status.last_seq
                                        );
                                        response(
                                            id,
                                            ControlError::Ok,
                                            status,
                                            req.value,
                                            &format!(
                                                "{key} = {} applied at sample {}",
                                                req.value, status.last_seq
                                            ),
                                        )
                                    }
                                    Some(FromRt::Refused {
                                        refusal, status, ..
                                    }) => {
                                        latest = status;
                                        response(
                                            id,
                                            refusal_code(&refusal),
                                            status,
                                            req.value,
                                            &refusal.to_string(),
                                        )
                                    }
                                    _ => response(
                                        id,
                                        ControlError::NotAllowed,
                                        latest,
                                        req.value,
                                        "the control thread did not answer within 500 ms",
                                    ),
                                }
                            }
                        }
                    }
                }
            };
            if let Err(e) = active.send_copy(resp) {
                tracing::warn!("could not answer a control request: {e:?}");
            }
        }
        if !busy {
            // Operators wait at most 5 ms more for an answer; an idle rigd costs ~0.2 % of a
            // core instead of 2 % (1000 wake-ups a second).
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}
