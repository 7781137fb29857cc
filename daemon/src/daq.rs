//! rig-daq: the bridge between the DAQ board on a serial port and the rig's services.
//!
//! Board → host: the Hello is checked (wire protocol version), samples are converted from
//! counts to m/s² with the rig's calibration (the board's ADC bits and reference, the
//! sensors' sensitivity and the conditioner gain from the configuration) and published on
//! `<rig>/accel` with the board's sequence numbers and timestamps. Host → board: every coil
//! command of `<rig>/coil`, and a heartbeat for the board's watchdog only while rigd's
//! commands keep coming (rig-daq forwards rigd's liveness, not its own: when rigd stops, the
//! board gets the safe state once and its watchdog is starved). CRC and framing errors
//! and sequence gaps are counted, published on `<rig>/daq_status` and logged at a bounded
//! rate. When the board goes away the loss is logged once, the board's watchdog puts the
//! coils in the safe state, and the port is reopened as soon as it comes back.

mod config;

pub use config::{DaqConfig, DaqConfigError};

use crate::notify::Notifier as ServiceNotifier;
use std::convert::Infallible;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{FileDescriptorBased, ipc};
use rig_model::sensor::Calibration;
use rig_protocol::wire::{
    self, ChecksumPolicy, Decoder, Format, Hello, Message, SampleUnwrapper, StreamDecoder,
};
use rig_protocol::{
    AccelSample, CoilCommand, CoilState, DaqStatus, PROTOCOL_VERSION, RigName, sample_flags,
};
use rig_runtime::lifecycle::{
    self, Flow, OpenError, RunError, Task, listener, node, notifier, publisher, subscriber,
};
use rig_runtime::{RigNode, create_source_publisher, mono_ns, realtime};
use serde_json::{Value, json};

pub struct DaqOptions {
    pub rig: RigName,
    pub port: String,
    pub baud: u32,
    pub format: Format,
    pub checksum_required: bool,
    /// rigd is taken for gone when none of its commands came for this long: the safe state
    /// is sent once and the board's watchdog is no longer fed.
    pub controller_timeout: Duration,
}

/// Whether rigd is driving the coils, as rig-daq sees it from its commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Controller {
    /// No command yet: the board's watchdog is not fed, its coils stay in the safe state.
    Waiting,
    Alive,
    /// Commands stopped: the safe state was sent, the watchdog is no longer fed.
    Lost(Instant),
}

/// How an open failed, in words for the operator.
fn open_error(port: &str, e: &serialport::Error) -> OpenError {
    let hint = match e.kind() {
        serialport::ErrorKind::NoDevice => {
            " (no such device: is the board plugged in, is the path right?)"
        }
        serialport::ErrorKind::Io(std::io::ErrorKind::NotFound) => {
            " (no such device: is the board plugged in, is the path right?)"
        }
        serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => {
            " (permission denied: add your user to the dialout group, or check the device's mode)"
        }
        _ => "",
    };
    OpenError::Device {
        device: format!("serial port {port}"),
        reason: format!("{e}{hint}"),
    }
}

fn open_port(opt: &DaqOptions) -> Result<serialport::TTYPort, serialport::Error> {
    // The reads never wait: poll() does the waiting, on the port and on rigd's commands.
    let port = serialport::new(&opt.port, opt.baud)
        .timeout(Duration::from_millis(0))
        .open_native()?;
    // What the board sent while nobody listened is stale.
    let _ = serialport::SerialPort::clear(&port, serialport::ClearBuffer::Input);
    Ok(port)
}

#[derive(Debug, Default, Clone)]
struct Counts {
    connects: u64,
    samples: u64,
    samples_before_hello: u64,
    seq_gaps: u64,
    commands_written: u64,
    heartbeats: u64,
    bytes_read: u64,
    disconnects: u64,
    controller_losses: u64,
}

/// The board's ADC and the host's sensor chain, per channel.
fn calibration(hello: &Hello, cfg: &Calibration) -> Calibration {
    Calibration {
        adc_bits: hello.adc_bits as u32,
        adc_vref_v: hello.vref_volts as f64,
        ..*cfg
    }
}

/// The board command that holds the coil in the configured safe state.
fn safe_command(safe: CoilState) -> Message {
    Message::CoilCommand(wire::CoilCommand {
        seq: 0,
        answers: 0,
        on: safe == CoilState::On,
        level: if safe == CoilState::On { u16::MAX } else { 0 },
    })
}

/// Runs until `stop`. The port must open the first time (a wrong path is an error at once);
/// later losses are survived. Returns the counters (the `--json` summary).
pub fn run(
    opt: &DaqOptions,
    cfg: &DaqConfig,
    stop: &AtomicBool,
) -> Result<Value, RunError<Infallible>> {
    lifecycle::run(
        stop,
        || DaqTask::open(opt, cfg),
        |rt| {
            if rt.refused.is_empty() {
                tracing::info!("rig-daq: {}", rt.one_line());
            } else {
                tracing::warn!("rig-daq: {}", rt.one_line());
            }
            tracing::info!(
                "rig-daq: {} opened ({} baud, {} format)",
                opt.port,
                opt.baud,
                opt.format
            );
        },
    )
}

/// rig-daq's side of the rig's services.
struct Ports {
    accel_pub: Publisher<ipc::Service, AccelSample, ()>,
    accel_notifier: Notifier<ipc::Service>,
    coil_listener: Listener<ipc::Service>,
    /// The coil listener's descriptor, polled together with the serial port.
    coil_fd: i32,
    coil_sub: Subscriber<ipc::Service, CoilCommand, ()>,
    status_pub: Publisher<ipc::Service, DaqStatus, ()>,
    _node: RigNode,
}

impl Ports {
    fn open(rig: &RigName) -> Result<Self, OpenError> {
        let node = node(rig, "rig-daq")?;
        let accel_pub = create_source_publisher(&node)?;
        let accel_notifier = notifier::<AccelSample>(&node)?;
        let coil_listener = listener::<CoilCommand>(&node)?;
        // SAFETY: the descriptor is only polled, never closed, and lives as long as the
        // listener.
        let coil_fd = unsafe { coil_listener.file_descriptor().native_handle() };
        Ok(Self {
            accel_pub,
            accel_notifier,
            coil_listener,
            coil_fd,
            coil_sub: subscriber::<CoilCommand>(&node, 1024, None)?,
            status_pub: publisher::<DaqStatus>(&node)?,
            _node: node,
        })
    }

    /// Publishes the counters at 10 Hz.
    fn publish_status(&self, st: &mut StatusClock, c: &Counts, link: &Link, hello: Option<&Hello>) {
        if st.last.elapsed() < Duration::from_millis(100) {
            return;
        }
        st.last = Instant::now();
        st.seq += 1;
        let s = link.decoder.stats();
        let _ = self.status_pub.send_copy(DaqStatus {
            seq: st.seq,
            mono_ns: mono_ns(),
            frames_ok: s.frames_ok,
            crc_errors: s.crc_errors,
            framing_errors: s.framing_errors,
            seq_gaps: c.seq_gaps,
            bytes_read: c.bytes_read,
            connects: c.connects,
            commands_written: c.commands_written,
            board_rate_hz: hello.map_or(0.0, |h| h.rate_hz as f64),
            version: PROTOCOL_VERSION,
            connected: (link.port.is_some() && hello.is_some()) as u32,
            format: link.format.as_u32(),
            board_protocol: hello.map_or(0, |h| h.version as u32),
        });
    }
}

/// When `<rig>/daq_status` last went out, and its sequence number.
struct StatusClock {
    last: Instant,
    seq: u64,
}

/// The serial side: the port (none while the board is away), the decoder and the buffers.
struct Link {
    port: Option<serialport::TTYPort>,
    format: Format,
    decoder: Decoder,
    frame: [u8; wire::MAX_ENCODED_LEN],
    rx: [u8; 8192],
    lost_at: Option<Instant>,
    last_open_try: Instant,
    /// After a reconnect the board gets the safe state first, once its Hello came.
    send_safe_on_connect: bool,
}

impl Link {
    fn new(port: serialport::TTYPort, opt: &DaqOptions) -> Self {
        let mut decoder = Decoder::new(opt.format);
        if let Decoder::Ascii(a) = &mut decoder {
            a.set_policy(if opt.checksum_required {
                ChecksumPolicy::Required
            } else {
                ChecksumPolicy::Optional
            });
        }
        Self {
            port: Some(port),
            format: opt.format,
            decoder,
            frame: [0u8; wire::MAX_ENCODED_LEN],
            rx: [0u8; 8192],
            lost_at: None,
            last_open_try: Instant::now(),
            send_safe_on_connect: false,
        }
    }

    fn write(&mut self, msg: &Message) -> std::io::Result<()> {
        let Some(port) = self.port.as_mut() else {
            return Err(std::io::ErrorKind::NotConnected.into());
        };
        let n = self
            .format
            .encode(msg, &mut self.frame)
            .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
        port.write_all(&self.frame[..n])
    }

    /// Sleeps until the board sends or rigd commands (at most 2 ms), so a command is
    /// forwarded the moment it is published rather than after the next sample. Returns why
    /// the port is gone if it hung up.
    fn wait(&self, ports: &Ports) -> Option<String> {
        let port = self.port.as_ref()?;
        let mut fds = [
            libc::pollfd {
                fd: port.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: ports.coil_fd,
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        // SAFETY: poll on two valid descriptors with a correct length.
        unsafe { libc::poll(fds.as_mut_ptr(), 2, 2) };
        if fds[1].revents & libc::POLLIN != 0 {
            let _ = ports.coil_listener.try_wait(|_| {});
        }
        (fds[0].revents & (libc::POLLHUP | libc::POLLERR) != 0
            && fds[0].revents & libc::POLLIN == 0)
            .then(|| "the port hung up".into())
    }
}

/// The board's stream as rig-daq reads it: its Hello (and the calibration from it), the
/// unwrapped sequence numbers and timestamps, and where a session starts.
struct Stream {
    hello: Option<Hello>,
    cal: (Calibration, Calibration),
    unwrap: SampleUnwrapper,
    /// The next sample published starts a session (rigd re-zeroes and restarts estimation).
    mark_session: bool,
    last_hello_request: Instant,
    last_sample: Instant,
}

impl Stream {
    fn on_hello(&mut self, h: Hello, cfg: &DaqConfig) {
        if h.version != wire::WIRE_VERSION {
            tracing::error!(
                "rig-daq: the board speaks wire protocol v{}, rig-daq v{}; samples ignored",
                h.version,
                wire::WIRE_VERSION
            );
            return;
        }
        let fw = h.firmware.as_str().to_string();
        tracing::info!(
            "rig-daq: board {fw:?}: {} channels, {}-bit ADC ±{} V, {} Hz, watchdog {} ms",
            h.channels,
            h.adc_bits,
            h.vref_volts,
            h.rate_hz,
            h.watchdog_ms
        );
        let mass = &cfg.calibration_mass;
        if h.adc_bits as u32 != mass.adc_bits
            || (h.vref_volts as f64 - mass.adc_vref_v).abs() > 1e-3
        {
            tracing::warn!(
                "rig-daq: the board's ADC ({} bits, ±{} V) differs from the configuration ({} bits, ±{} V); using the board's",
                h.adc_bits,
                h.vref_volts,
                mass.adc_bits,
                mass.adc_vref_v
            );
        }
        self.cal = (
            calibration(&h, &cfg.calibration_base),
            calibration(&h, &cfg.calibration_mass),
        );
        if self.hello.is_some() && self.last_hello_request.elapsed() > Duration::from_secs(1) {
            // Unsolicited while streaming: the board restarted.
            tracing::warn!("rig-daq: the board restarted (unsolicited Hello); new session");
            self.unwrap.board_restarted();
            self.mark_session = true;
        }
        self.unwrap.set_period_us(h.period_us());
        self.hello = Some(h);
    }

    /// The sample to publish (none before the Hello: its calibration is not known yet).
    fn on_sample(&mut self, s: &wire::Sample, c: &mut Counts) -> Option<AccelSample> {
        if self.hello.is_none() {
            c.samples_before_hello += 1;
            return None;
        }
        let u = self.unwrap.extend(s);
        c.seq_gaps += u.missed;
        c.samples += 1;
        let mut flags = s.sample_flags();
        if u.missed > 0 {
            flags |= sample_flags::SOURCE_GAP;
        }
        if u.restarted && !self.mark_session {
            tracing::warn!(
                "rig-daq: the board's counters started again (board restarted); new session"
            );
            self.mark_session = true;
        }
        if self.mark_session {
            flags |= sample_flags::NEW_SESSION;
            self.mark_session = false;
        }
        Some(AccelSample {
            seq: u.seq,
            t_ns: u.t_ns,
            publish_mono_ns: mono_ns(),
            base_accel_mps2: self.cal.0.counts_to_mps2(s.base),
            mass_accel_mps2: self.cal.1.counts_to_mps2(s.mass),
            version: PROTOCOL_VERSION,
            flags,
        })
    }
}

/// The bridge as a [`Task`]: one turn waits for the board or rigd (at most 2 ms), forwards
/// samples one way and commands the other, and feeds the board's watchdog while rigd lives.
struct DaqTask<'a> {
    opt: &'a DaqOptions,
    cfg: &'a DaqConfig,
    safe: CoilState,
    realtime: realtime::Report,
    ports: Ports,
    link: Link,
    stream: Stream,
    c: Counts,
    controller: Controller,
    last_command: Instant,
    last_heartbeat: Instant,
    heartbeat_seq: u32,
    status: StatusClock,
    last_log: Instant,
    logged_errors: u64,
    logged_gaps: u64,
    /// systemd's notify protocol: READY=1 at the first turn, WATCHDOG=1 while the loop
    /// turns, STOPPING=1 in `safe`.
    notifier: ServiceNotifier,
    notified_ready: bool,
}

impl<'a> DaqTask<'a> {
    fn open(opt: &'a DaqOptions, cfg: &'a DaqConfig) -> Result<Self, OpenError> {
        let port = open_port(opt).map_err(|e| open_error(&opt.port, &e))?;
        let ports = Ports::open(&opt.rig)?;
        // The forwarding loop is on the sample path as much as rigd's control thread: the
        // same real-time options (a SCHED_FIFO rigd waiting on a normally scheduled rig-daq
        // got its samples in bursts on a loaded machine, and damped worse). It never spins:
        // poll() waits.
        let realtime = rig_runtime::realtime::apply_timing(&cfg.timing, false)
            .map_err(|reason| OpenError::RealtimeRefused { reason })?;
        let now = Instant::now();
        Ok(Self {
            opt,
            cfg,
            safe: cfg.safe_coil(),
            realtime,
            ports,
            link: Link::new(port, opt),
            stream: Stream {
                hello: None,
                cal: (cfg.calibration_base, cfg.calibration_mass),
                unwrap: SampleUnwrapper::new(100),
                mark_session: true,
                last_hello_request: now - Duration::from_secs(1),
                last_sample: now,
            },
            c: Counts {
                connects: 1,
                ..Default::default()
            },
            controller: Controller::Waiting,
            last_command: now,
            last_heartbeat: now - Duration::from_secs(1),
            heartbeat_seq: 0,
            status: StatusClock { last: now, seq: 0 },
            last_log: now,
            logged_errors: 0,
            logged_gaps: 0,
            notifier: ServiceNotifier::from_env(),
            notified_ready: false,
        })
    }

    /// Ready at the first turn (ports, port and real-time setup exist), then alive per turn,
    /// with the board's link and what came over it as the status line (built only when due).
    fn notify(&mut self) {
        // Outside systemd nothing to do: this runs every turn of the forwarding loop.
        if !self.notifier.enabled() {
            return;
        }
        let connected = self.link.port.is_some() && self.stream.hello.is_some();
        let frames = self.link.decoder.stats().frames_ok;
        let connects = self.c.connects;
        let status = move || {
            format!(
                "board {}, {frames} frames, {connects} connects",
                if connected { "connected" } else { "away" }
            )
        };
        if self.notified_ready {
            self.notifier.tick(true, status);
        } else {
            self.notified_ready = true;
            self.notifier.ready(&status());
        }
    }

    /// The board is away: tries to open its port again every 100 ms.
    fn reconnect(&mut self) {
        if self.link.last_open_try.elapsed() < Duration::from_millis(100) {
            return;
        }
        self.link.last_open_try = Instant::now();
        let Ok(p) = open_port(self.opt) else { return };
        let gap = self
            .link
            .lost_at
            .take()
            .map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
        tracing::info!(
            "rig-daq: board back on {} after {gap:.0} ms; resynchronising",
            self.opt.port
        );
        self.link.port = Some(p);
        self.stream.mark_session = true;
        self.c.connects += 1;
        self.link.decoder.resync();
        self.stream.hello = None;
        self.link.send_safe_on_connect = true;
        self.stream.last_hello_request = Instant::now() - Duration::from_secs(1);
    }

    /// Asks for the Hello until it comes (a board that was already streaming sent its own
    /// long ago).
    fn request_hello(&mut self) -> std::io::Result<()> {
        if self.stream.hello.is_some()
            || self.stream.last_hello_request.elapsed() < Duration::from_millis(200)
        {
            return Ok(());
        }
        self.stream.last_hello_request = Instant::now();
        self.link.write(&Message::HelloRequest)
    }

    /// Board → host: what the port has, decoded; samples published on `<rig>/accel`.
    fn read_board(&mut self) -> std::io::Result<()> {
        let Link { port, rx, .. } = &mut self.link;
        let Some(port) = port.as_mut() else {
            return Ok(());
        };
        let n = match port.read(rx) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => 0,
            Err(e) => return Err(e),
        };
        if n == 0 {
            return Ok(());
        }
        self.c.bytes_read += n as u64;
        let Self {
            cfg,
            ports,
            link,
            stream,
            c,
            ..
        } = self;
        let mut publish_err = None;
        link.decoder.push(&link.rx[..n], |m| match m {
            Message::Hello(h) => stream.on_hello(h, cfg),
            Message::Sample(s) => {
                let Some(sample) = stream.on_sample(&s, c) else {
                    return;
                };
                if let Err(e) = ports.accel_pub.send_copy(sample) {
                    publish_err = Some(format!("{e:?}"));
                }
                stream.last_sample = Instant::now();
                let _ = ports.accel_notifier.notify();
            }
            _ => {}
        });
        if let Some(e) = publish_err {
            tracing::warn!("rig-daq: cannot publish a sample: {e}");
        }
        Ok(())
    }

    /// Host → board: the safe state first after a reconnect, then rigd's commands, the
    /// controller watch and the heartbeat. Stops at the first write that fails.
    fn write_board(&mut self) -> std::io::Result<()> {
        if self.link.send_safe_on_connect && self.stream.hello.is_some() {
            self.link.send_safe_on_connect = false;
            self.link.write(&safe_command(self.safe))?;
        }
        self.forward_commands()?;
        self.watch_controller()?;
        self.heartbeat()
    }

    fn forward_commands(&mut self) -> std::io::Result<()> {
        while let Ok(Some(cmd)) = self.ports.coil_sub.receive() {
            let w = wire::CoilCommand {
                seq: cmd.seq as u32,
                answers: cmd.answers_seq as u32,
                on: cmd.state == CoilState::On as u32,
                level: wire::CoilCommand::level_from_fraction(cmd.level),
            };
            let written = self.link.write(&Message::CoilCommand(w));
            if written.is_ok() {
                self.c.commands_written += 1;
                self.last_heartbeat = Instant::now();
            }
            self.last_command = Instant::now();
            match self.controller {
                Controller::Waiting => {
                    tracing::info!("rig-daq: rigd commands the coils; feeding the board's watchdog")
                }
                Controller::Lost(at) => tracing::info!(
                    "rig-daq: rigd's commands are back after {:.0} ms; forwarding them and \
                     feeding the board's watchdog again",
                    at.elapsed().as_secs_f64() * 1e3
                ),
                Controller::Alive => {}
            }
            self.controller = Controller::Alive;
            written?;
        }
        Ok(())
    }

    /// rigd's liveness, not rig-daq's, keeps the coils where rigd put them: when its
    /// commands stop, the board gets the safe state once and its watchdog starves, so the
    /// board drops the coils by itself even if rig-daq hangs next.
    fn watch_controller(&mut self) -> std::io::Result<()> {
        if self.controller != Controller::Alive
            || self.last_command.elapsed() <= self.opt.controller_timeout
        {
            return Ok(());
        }
        self.controller = Controller::Lost(Instant::now());
        self.c.controller_losses += 1;
        let ms = self.opt.controller_timeout.as_secs_f64() * 1e3;
        if self.stream.last_sample.elapsed() > self.opt.controller_timeout {
            tracing::warn!(
                "rig-daq: no sample from the board and no command from rigd for {ms:.0} ms: \
                 safe coil state sent, the board's watchdog is no longer fed"
            );
        } else {
            tracing::error!(
                "rig-daq: no command from rigd for {ms:.0} ms while samples flow (rigd \
                 stopped, stalled or died): coils {} sent, the board's watchdog is no \
                 longer fed",
                self.safe
            );
        }
        self.link.write(&safe_command(self.safe))
    }

    /// Feeds the board's watchdog at a third of its time while rigd's commands come.
    fn heartbeat(&mut self) -> std::io::Result<()> {
        let interval = self
            .stream
            .hello
            .map(|h| (h.watchdog_ms as u64 / 3).clamp(1, wire::HEARTBEAT_INTERVAL_MS as u64))
            .unwrap_or(wire::HEARTBEAT_INTERVAL_MS as u64);
        if self.controller != Controller::Alive
            || self.last_heartbeat.elapsed() < Duration::from_millis(interval)
        {
            return Ok(());
        }
        self.heartbeat_seq = self.heartbeat_seq.wrapping_add(1);
        self.link.write(&Message::Heartbeat(wire::Heartbeat {
            seq: self.heartbeat_seq,
        }))?;
        self.c.heartbeats += 1;
        self.last_heartbeat = Instant::now();
        Ok(())
    }

    fn lose_board(&mut self, why: &str) {
        tracing::error!(
            "rig-daq: board lost on {} ({why}); its watchdog puts the coils in the safe state; reconnecting",
            self.opt.port
        );
        self.link.port = None;
        self.link.lost_at = Some(Instant::now());
        self.link.last_open_try = Instant::now();
        self.c.disconnects += 1;
    }

    /// Errors are logged at most once a second, as totals.
    fn log_errors(&mut self) {
        let s = self.link.decoder.stats();
        if self.last_log.elapsed() >= Duration::from_secs(1)
            && (s.errors() > self.logged_errors || self.c.seq_gaps > self.logged_gaps)
        {
            self.last_log = Instant::now();
            tracing::warn!(
                "rig-daq: {} frames ok, {} CRC errors, {} framing errors, {} samples missed (sequence gaps)",
                s.frames_ok,
                s.crc_errors,
                s.framing_errors,
                self.c.seq_gaps
            );
            self.logged_errors = s.errors();
            self.logged_gaps = self.c.seq_gaps;
        }
    }

    fn publish_status(&mut self) {
        self.ports.publish_status(
            &mut self.status,
            &self.c,
            &self.link,
            self.stream.hello.as_ref(),
        );
    }

    fn summary(&self) -> Value {
        let s = self.link.decoder.stats();
        let c = &self.c;
        json!({
            "port": self.opt.port,
            "format": self.opt.format.to_string(),
            "connects": c.connects,
            "disconnects": c.disconnects,
            "samples": c.samples,
            "samples_before_hello": c.samples_before_hello,
            "seq_gaps": c.seq_gaps,
            "frames_ok": s.frames_ok,
            "crc_errors": s.crc_errors,
            "framing_errors": s.framing_errors,
            "bytes_read": c.bytes_read,
            "commands_written": c.commands_written,
            "heartbeats": c.heartbeats,
            "controller_losses": c.controller_losses,
            "board": self.stream.hello.map(|h| json!({"firmware": h.firmware.as_str(), "rate_hz": h.rate_hz, "adc_bits": h.adc_bits, "vref_v": h.vref_volts, "watchdog_ms": h.watchdog_ms})),
        })
    }
}

impl Task for DaqTask<'_> {
    type Ready = realtime::Report;
    type Error = Infallible;
    /// The counters, for `--json`.
    type Output = Value;

    fn ready(&self) -> realtime::Report {
        self.realtime.clone()
    }

    fn process(&mut self) -> Result<Flow, Infallible> {
        self.notify();
        if self.link.port.is_none() {
            self.reconnect();
            std::thread::sleep(Duration::from_millis(2));
            self.publish_status();
            return Ok(Flow::Continue);
        }
        let mut lost = self.link.wait(&self.ports);
        if let Err(e) = self.request_hello() {
            lost = Some(e.to_string());
        }
        if let Err(e) = self.read_board() {
            lost = Some(e.to_string());
        }
        if lost.is_none()
            && let Err(e) = self.write_board()
        {
            lost = Some(e.to_string());
        }
        if let Some(e) = lost {
            self.lose_board(&e);
        }
        self.log_errors();
        self.publish_status();
        Ok(Flow::Continue)
    }

    /// Leaving: the board gets the safe state, if it is still there.
    fn safe(mut self) -> Value {
        self.notifier.stopping();
        if self.link.port.is_some() {
            let _ = self.link.write(&safe_command(self.safe));
            if let Some(p) = self.link.port.as_mut() {
                let _ = p.flush();
            }
        }
        self.summary()
    }
}
