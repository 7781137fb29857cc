//! One lifecycle for every process and thread of the rig: open the ports, report ready (or
//! why not, as a typed [`OpenError`]), turn the loop until asked to stop, and end in the safe
//! state however the loop ends (stop request, error or panic).
//!
//! Modelled on copper-rs's tasks (new / start / process / stop) and on iceoryx2's one error
//! enum per operation. A shell writes its loop as a [`Task`]; [`spawn`] runs one on its own
//! thread (rigd's control thread and server, rigctl's recorder), [`run`] on the calling
//! thread (rig-daq, plant-sim). Either way `Task::safe` runs exactly once after the last turn,
//! also when a turn panicked: the coils must reach the safe state on every path, and the
//! panic is resumed afterwards so that it is still reported as one.

use core::fmt;
use std::marker::PhantomData;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{RecvTimeoutError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;

use rig_protocol::{RigName, Topic};

use crate::node::{NodeOptions, ProtocolError, RigNode, create_node, open_topic, open_wakeup};

/// Which kind of port could not be created (for the message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortKind {
    Publisher,
    Subscriber,
    /// The wake-up event's notifier that accompanies a publisher.
    Notifier,
    /// The wake-up event's listener a reader sleeps on.
    Listener,
    /// The server of a request-response service.
    Server,
}

impl PortKind {
    fn action(self) -> &'static str {
        match self {
            Self::Publisher => "publish",
            Self::Subscriber => "subscribe",
            Self::Notifier => "create the wake-up notifier of",
            Self::Listener => "create the wake-up listener of",
            Self::Server => "serve",
        }
    }
}

/// Why a task could not start: every variant names what failed and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The rig name, the iceoryx2 node or a service (also: a second sample source).
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// A port of a named service.
    #[error("cannot {} {service}: {reason}", kind.action())]
    Port {
        kind: PortKind,
        service: String,
        reason: String,
    },
    /// A port that admits one process per rig is held by another one.
    #[error(
        "cannot {} {service} ({reason}): another {process} already runs on rig {rig:?}; only \
         one {process} may run per rig (stop it, or use another --rig)",
        kind.action()
    )]
    AlreadyRunning {
        kind: PortKind,
        service: String,
        process: &'static str,
        rig: String,
        reason: String,
    },
    /// A device: the board's serial port, a pseudo-terminal.
    #[error("cannot open {device}: {reason}")]
    Device { device: String, reason: String },
    /// A file the process keeps up to date (a link to the current port).
    #[error("{what}: {reason}")]
    Io { what: String, reason: String },
    /// A peer the task needs before its first turn did not appear.
    #[error("no {peer} appeared on {service} within {waited:?}: {hint}")]
    NoPeer {
        peer: &'static str,
        service: String,
        waited: Duration,
        hint: String,
    },
    /// `timing.realtime = "require"` and the system refused part of the real-time options
    /// (the reason says what and how to grant it).
    #[error("{reason}")]
    RealtimeRefused { reason: String },
}

impl OpenError {
    fn port<T: Topic>(kind: PortKind, node: &RigNode, e: impl fmt::Debug) -> Self {
        Self::Port {
            kind,
            service: node.rig.service(T::SUFFIX),
            reason: format!("{e:?}"),
        }
    }
}

/// The node of one process (or thread) of `rig`, named `name` (`rigd`, `plant-sim`...).
pub fn node(rig: &RigName, name: &str) -> Result<RigNode, OpenError> {
    Ok(create_node(
        rig,
        &NodeOptions {
            node_name: name.into(),
        },
    )?)
}

/// A publisher of topic `T`.
pub fn publisher<T: Topic>(node: &RigNode) -> Result<Publisher<ipc::Service, T, ()>, OpenError> {
    open_topic::<T>(node)?
        .publisher_builder()
        .create()
        .map_err(|e| OpenError::port::<T>(PortKind::Publisher, node, e))
}

/// The publisher of a topic that admits one publisher (`max_publishers` 1): failing to
/// create it means another `process` holds it ([`OpenError::AlreadyRunning`]).
pub fn exclusive_publisher<T: Topic>(
    node: &RigNode,
    process: &'static str,
) -> Result<Publisher<ipc::Service, T, ()>, OpenError> {
    open_topic::<T>(node)?
        .publisher_builder()
        .create()
        .map_err(|e| OpenError::AlreadyRunning {
            kind: PortKind::Publisher,
            service: node.rig.service(T::SUFFIX),
            process,
            rig: node.rig.to_string(),
            reason: format!("{e:?}"),
        })
}

/// A subscriber of topic `T` buffering `buffer` samples; `history`: samples asked for from
/// the publisher's history (`None`: as many as the service keeps and the buffer holds).
pub fn subscriber<T: Topic>(
    node: &RigNode,
    buffer: usize,
    history: Option<usize>,
) -> Result<Subscriber<ipc::Service, T, ()>, OpenError> {
    let service = open_topic::<T>(node)?;
    let builder = service.subscriber_builder().buffer_size(buffer);
    let builder = match history {
        Some(h) => builder.history_request(h),
        None => builder,
    };
    builder
        .create()
        .map_err(|e| OpenError::port::<T>(PortKind::Subscriber, node, e))
}

/// The notifier of topic `T`'s wake-up event (notified after every send).
pub fn notifier<T: Topic>(node: &RigNode) -> Result<Notifier<ipc::Service>, OpenError> {
    open_wakeup::<T>(node)?
        .notifier_builder()
        .create()
        .map_err(|e| OpenError::port::<T>(PortKind::Notifier, node, e))
}

/// A listener on topic `T`'s wake-up event.
pub fn listener<T: Topic>(node: &RigNode) -> Result<Listener<ipc::Service>, OpenError> {
    open_wakeup::<T>(node)?
        .listener_builder()
        .create()
        .map_err(|e| OpenError::port::<T>(PortKind::Listener, node, e))
}

/// What a turn asks of the runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Turn again (unless a stop was requested).
    Continue,
    /// The task's work is over (the scenario ended): no more turns.
    Done,
}

/// A process's or thread's loop, after its ports were opened (by a constructor that returns
/// [`OpenError`]; it runs on the thread that uses the ports, iceoryx2's ports are not `Send`).
pub trait Task {
    /// What the task reports once, when it is ready (the real-time report, or nothing).
    type Ready;
    /// What a turn can fail with; the loop ends, `safe` still runs.
    type Error;
    /// What the task leaves when it is over (counters, a summary).
    type Output;

    /// The ready report, asked for once, after the open and before the first turn.
    fn ready(&self) -> Self::Ready;

    /// One turn of the loop: wait for work (bounded), do it.
    fn process(&mut self) -> Result<Flow, Self::Error>;

    /// Ends in the safe state (the coils safe, the last status out, what is left drained).
    /// Runs exactly once, however the loop ended: stop request, `Done`, error or panic.
    fn safe(self) -> Self::Output;
}

/// Turns `task` until `stop` or [`Flow::Done`], then runs [`Task::safe`]; a panic of a turn
/// is resumed after it.
fn drive<T: Task>(mut task: T, stop: &AtomicBool) -> Result<T::Output, T::Error> {
    let turns = catch_unwind(AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            if task.process()? == Flow::Done {
                break;
            }
        }
        Ok(())
    }));
    let output = task.safe();
    match turns {
        Ok(Ok(())) => Ok(output),
        Ok(Err(e)) => Err(e),
        Err(panic) => resume_unwind(panic),
    }
}

/// How a task run on the calling thread ended in error.
#[derive(Debug, thiserror::Error)]
pub enum RunError<E> {
    #[error(transparent)]
    Open(#[from] OpenError),
    /// A turn failed (the safe step ran).
    #[error(transparent)]
    Turn(E),
}

/// Runs a task on the calling thread (a process's main loop): opens it, hands its ready
/// report to `ready`, turns it until `stop` or [`Flow::Done`], ends it in the safe state and
/// returns its output.
pub fn run<T: Task>(
    stop: &AtomicBool,
    open: impl FnOnce() -> Result<T, OpenError>,
    ready: impl FnOnce(T::Ready),
) -> Result<T::Output, RunError<T::Error>> {
    let task = open()?;
    ready(task.ready());
    drive(task, stop).map_err(RunError::Turn)
}

/// How long [`spawn`] waits for a thread's ready report.
pub const START_TIMEOUT: Duration = Duration::from_secs(10);

/// Why [`spawn`] returned no running thread.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The task's open failed (the thread has ended).
    #[error(transparent)]
    Open(#[from] OpenError),
    #[error("cannot start the {thread} thread: {reason}")]
    Spawn { thread: String, reason: String },
    #[error("the {thread} thread did not start within {} s", within.as_secs_f64())]
    Timeout { thread: String, within: Duration },
    #[error("the {thread} thread ended before it was ready (it panicked)")]
    Panicked { thread: String },
}

/// A task running on its own thread.
pub struct Running<T: Task> {
    handle: JoinHandle<Option<Result<T::Output, T::Error>>>,
    finished: Arc<AtomicBool>,
    _task: PhantomData<fn() -> T>,
}

impl<T: Task> Running<T> {
    /// Set once the thread is over: its safe step ran (or it unwound).
    pub fn finished(&self) -> Arc<AtomicBool> {
        self.finished.clone()
    }

    pub fn is_finished(&self) -> bool {
        self.finished.load(Ordering::Relaxed)
    }

    /// Waits for the thread: its output, the error that ended its loop, or its panic (after
    /// its safe step ran).
    pub fn join(self) -> std::thread::Result<Result<T::Output, T::Error>> {
        self.handle
            .join()
            .map(|r| r.expect("a thread that reported ready ran its task"))
    }
}

/// Sets the flag when dropped: also when the thread unwinds.
struct SetOnDrop(Arc<AtomicBool>);

impl Drop for SetOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Starts a thread `name` that opens a task with `open`, reports ready or the open error
/// through one channel, and runs it until `stop` (then [`Task::safe`]). Returns once the task
/// is ready (at most [`START_TIMEOUT`]), with its ready report.
pub fn spawn<T, F>(
    name: &str,
    stop: Arc<AtomicBool>,
    open: F,
) -> Result<(Running<T>, T::Ready), StartError>
where
    T: Task<Ready: Send + 'static, Output: Send + 'static, Error: Send + 'static>,
    F: FnOnce() -> Result<T, OpenError> + Send + 'static,
{
    spawn_within(name, stop, START_TIMEOUT, open)
}

fn spawn_within<T, F>(
    name: &str,
    stop: Arc<AtomicBool>,
    within: Duration,
    open: F,
) -> Result<(Running<T>, T::Ready), StartError>
where
    T: Task<Ready: Send + 'static, Output: Send + 'static, Error: Send + 'static>,
    F: FnOnce() -> Result<T, OpenError> + Send + 'static,
{
    let (ready_tx, ready_rx) = sync_channel::<Result<T::Ready, OpenError>>(1);
    let finished = Arc::new(AtomicBool::new(false));
    let flag = SetOnDrop(finished.clone());
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let _finished = flag;
            let task = match open() {
                Ok(task) => task,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return None;
                }
            };
            let _ = ready_tx.send(Ok(task.ready()));
            drop(ready_tx);
            Some(drive(task, &stop))
        })
        .map_err(|e| StartError::Spawn {
            thread: name.into(),
            reason: e.to_string(),
        })?;
    match ready_rx.recv_timeout(within) {
        Ok(Ok(ready)) => Ok((
            Running {
                handle,
                finished,
                _task: PhantomData,
            },
            ready,
        )),
        Ok(Err(e)) => {
            let _ = handle.join();
            Err(StartError::Open(e))
        }
        Err(RecvTimeoutError::Timeout) => Err(StartError::Timeout {
            thread: name.into(),
            within,
        }),
        Err(RecvTimeoutError::Disconnected) => {
            let _ = handle.join();
            Err(StartError::Panicked {
                thread: name.into(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// What a probe task did, shared with the test.
    #[derive(Default)]
    struct Log {
        readies: u32,
        turns: u32,
        safes: u32,
    }

    /// How the probe's turn `n` ends.
    #[derive(Clone, Copy)]
    enum At {
        /// Sets the stop flag at this turn.
        Stop(u32),
        Done(u32),
        Fail(u32),
        Panic(u32),
        /// Never by itself (stopped from outside).
        Never,
    }

    struct Probe {
        log: Arc<Mutex<Log>>,
        stop: Arc<AtomicBool>,
        at: At,
    }

    impl Task for Probe {
        type Ready = &'static str;
        type Error = String;
        type Output = u32;

        fn ready(&self) -> &'static str {
            self.log.lock().unwrap().readies += 1;
            "ready"
        }

        fn process(&mut self) -> Result<Flow, String> {
            let n = {
                let mut log = self.log.lock().unwrap();
                log.turns += 1;
                log.turns
            };
            match self.at {
                At::Stop(k) if n == k => self.stop.store(true, Ordering::Relaxed),
                At::Done(k) if n == k => return Ok(Flow::Done),
                At::Fail(k) if n == k => return Err(format!("turn {n} failed")),
                At::Panic(k) if n == k => panic!("turn {n} panicked"),
                At::Never => std::thread::sleep(Duration::from_millis(1)),
                _ => {}
            }
            Ok(Flow::Continue)
        }

        fn safe(self) -> u32 {
            let mut log = self.log.lock().unwrap();
            log.safes += 1;
            log.turns
        }
    }

    fn probe(at: At) -> (Probe, Arc<Mutex<Log>>, Arc<AtomicBool>) {
        let log = Arc::new(Mutex::new(Log::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let p = Probe {
            log: log.clone(),
            stop: stop.clone(),
            at,
        };
        (p, log, stop)
    }

    fn counts(log: &Mutex<Log>) -> (u32, u32, u32) {
        let l = log.lock().unwrap();
        (l.readies, l.turns, l.safes)
    }

    #[test]
    fn run_goes_safe_after_a_stop_request() {
        let (p, log, stop) = probe(At::Stop(3));
        let mut readies = Vec::new();
        let out = run(&stop, || Ok(p), |r| readies.push(r)).unwrap();
        assert_eq!(out, 3);
        assert_eq!(readies, ["ready"]);
        assert_eq!(counts(&log), (1, 3, 1));
    }

    #[test]
    fn run_goes_safe_when_the_work_is_done() {
        let (p, log, stop) = probe(At::Done(2));
        assert_eq!(run(&stop, || Ok(p), |_| {}).unwrap(), 2);
        assert_eq!(counts(&log), (1, 2, 1));
        assert!(!stop.load(Ordering::Relaxed));
    }

    #[test]
    fn run_goes_safe_after_an_error_and_returns_it() {
        let (p, log, stop) = probe(At::Fail(2));
        match run(&stop, || Ok(p), |_| {}) {
            Err(RunError::Turn(e)) => assert_eq!(e, "turn 2 failed"),
            other => panic!("{other:?}"),
        }
        assert_eq!(counts(&log), (1, 2, 1));
    }

    #[test]
    fn run_goes_safe_after_a_panic_and_resumes_it() {
        let (p, log, stop) = probe(At::Panic(4));
        let r = catch_unwind(AssertUnwindSafe(|| run(&stop, || Ok(p), |_| {})));
        let panic = r.expect_err("the panic is resumed");
        assert_eq!(panic.downcast_ref::<String>().unwrap(), "turn 4 panicked");
        assert_eq!(counts(&log), (1, 4, 1));
    }

    #[test]
    fn run_reports_an_open_error_and_never_turns() {
        let stop = AtomicBool::new(false);
        let mut ready_called = false;
        let r = run::<Probe>(
            &stop,
            || {
                Err(OpenError::RealtimeRefused {
                    reason: "no".into(),
                })
            },
            |_| ready_called = true,
        );
        assert!(matches!(
            r,
            Err(RunError::Open(OpenError::RealtimeRefused { .. }))
        ));
        assert!(!ready_called);
    }

    #[test]
    fn spawn_reports_ready_once_and_goes_safe_after_stop() {
        let (p, log, _) = probe(At::Never);
        let stop = Arc::new(AtomicBool::new(false));
        let (running, ready) = spawn("probe", stop.clone(), move || Ok(p)).unwrap();
        assert_eq!(ready, "ready");
        std::thread::sleep(Duration::from_millis(20));
        assert!(!running.is_finished());
        let finished = running.finished();
        stop.store(true, Ordering::Relaxed);
        let turns = running.join().unwrap().unwrap();
        assert!(finished.load(Ordering::Relaxed));
        assert!(turns >= 1);
        assert_eq!(counts(&log), (1, turns, 1));
    }

    #[test]
    fn spawn_goes_safe_after_an_error_and_a_panic() {
        let (p, log, stop) = probe(At::Fail(2));
        let (running, _) = spawn("probe-fail", stop, move || Ok(p)).unwrap();
        assert_eq!(running.join().unwrap().unwrap_err(), "turn 2 failed");
        assert_eq!(counts(&log), (1, 2, 1));

        let (p, log, stop) = probe(At::Panic(3));
        let (running, _) = spawn("probe-panic", stop, move || Ok(p)).unwrap();
        let finished = running.finished();
        assert!(running.join().is_err(), "the panic reaches join");
        assert!(finished.load(Ordering::Relaxed));
        assert_eq!(counts(&log), (1, 3, 1));
    }

    #[test]
    fn spawn_reports_the_open_error() {
        let stop = Arc::new(AtomicBool::new(false));
        let r = spawn::<Probe, _>("probe-open", stop, || {
            Err(OpenError::AlreadyRunning {
                kind: PortKind::Publisher,
                service: "r/coil".into(),
                process: "rigd",
                rig: "r".into(),
                reason: "ExceedsMaxSupportedPublishers".into(),
            })
        });
        let e = r.err().expect("an open error").to_string();
        assert!(e.contains("cannot publish r/coil"), "{e}");
        assert!(e.contains("only one rigd may run per rig"), "{e}");
    }

    #[test]
    fn spawn_reports_a_thread_that_died_before_ready_and_one_that_is_late() {
        let stop = Arc::new(AtomicBool::new(false));
        let r = spawn::<Probe, _>("probe-dies", stop.clone(), || panic!("open panicked"));
        assert!(
            matches!(r, Err(StartError::Panicked { .. })),
            "{:?}",
            r.err()
        );

        let (p, _, _) = probe(At::Never);
        let late = spawn_within(
            "probe-late",
            stop.clone(),
            Duration::from_millis(10),
            || {
                std::thread::sleep(Duration::from_millis(100));
                Ok(p)
            },
        );
        let e = late.err().expect("a timeout");
        assert!(matches!(e, StartError::Timeout { .. }), "{e}");
        stop.store(true, Ordering::Relaxed);
    }

    #[test]
    fn open_errors_say_what_to_do() {
        let e = OpenError::NoPeer {
            peer: "controller",
            service: "r/coil".into(),
            waited: Duration::from_secs(10),
            hint: "start rigd --rig r".into(),
        };
        assert_eq!(
            e.to_string(),
            "no controller appeared on r/coil within 10s: start rigd --rig r"
        );
        let e = OpenError::Port {
            kind: PortKind::Listener,
            service: "r/accel".into(),
            reason: "X".into(),
        };
        assert_eq!(
            e.to_string(),
            "cannot create the wake-up listener of r/accel: X"
        );
    }
}
