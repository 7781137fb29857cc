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

use std::io::{Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use iceoryx2::prelude::FileDescriptorBased;
use rig_control::config::Config;
use rig_model::sensor::Calibration;
use rig_protocol::wire::{
    self, ChecksumPolicy, Decoder, Format, Hello, Message, SampleUnwrapper, StreamDecoder,
};
use rig_protocol::{
    AccelSample, CoilCommand, CoilState, DaqStatus, NodeOptions, PROTOCOL_VERSION, RigName,
    create_node, create_source_publisher, mono_ns, open_topic, open_wakeup, sample_flags,
};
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
pub fn describe_open_error(port: &str, e: &serialport::Error) -> String {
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
    format!("cannot open serial port {port}: {e}{hint}")
}

fn open(opt: &DaqOptions) -> Result<serialport::TTYPort, serialport::Error> {
    // The reads never wait: poll() does the waiting, on the port and on rigd's commands.
    serialport::new(&opt.port, opt.baud)
        .timeout(Duration::from_millis(0))
        .open_native()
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

/// Runs until `stop`. The port must open the first time (a wrong path is an error at once);
/// later losses are survived.
/// The board command that holds the coil in the configured safe state.
fn safe_command(safe: CoilState) -> Message {
    Message::CoilCommand(wire::CoilCommand {
        seq: 0,
        answers: 0,
        on: safe == CoilState::On,
        level: if safe == CoilState::On { u16::MAX } else { 0 },
    })
}

pub fn run(opt: &DaqOptions, cfg: &Config, stop: Arc<AtomicBool>) -> Result<Value> {
    let first = open(opt).map_err(|e| anyhow!(describe_open_error(&opt.port, &e)))?;
    let _ = serialport::SerialPort::clear(&first, serialport::ClearBuffer::Input);
    let mut port = Some(first);
    let node = create_node(
        &opt.rig,
        &NodeOptions {
            node_name: "rig-daq".into(),
        },
    )?;
    let accel_pub = create_source_publisher(&node)?;
    // The forwarding loop is on the sample path as much as rigd's control thread: the same
    // real-time options (a SCHED_FIFO rigd waiting on a normally scheduled rig-daq got its
    // samples in bursts on a loaded machine, and damped worse). It never spins: poll() waits.
    let rt = cfg.timing.apply_realtime(false).map_err(|e| anyhow!(e))?;
    if rt.refused.is_empty() {
        tracing::info!("rig-daq: {}", rt.one_line());
    } else {
        tracing::warn!("rig-daq: {}", rt.one_line());
    }
    let accel_notifier = open_wakeup::<AccelSample>(&node)?
        .notifier_builder()
        .create()
        .map_err(|e| anyhow!("accel wake-up notifier: {e:?}"))?;
    let coil_listener = open_wakeup::<CoilCommand>(&node)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow!("coil wake-up listener: {e:?}"))?;
    // SAFETY: the descriptor is only polled, never closed, and lives as long as the listener.
    let coil_fd = unsafe { coil_listener.file_descriptor().native_handle() };
    let coil_sub = open_topic::<CoilCommand>(&node)?
        .subscriber_builder()
        .buffer_size(1024)
        .create()
        .map_err(|e| anyhow!("cannot subscribe {}/coil: {e:?}", opt.rig))?;
    let status_pub = open_topic::<DaqStatus>(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow!("cannot publish {}/daq_status: {e:?}", opt.rig))?;

    let mut decoder = Decoder::new(opt.format);
    if let Decoder::Ascii(a) = &mut decoder {
        a.set_policy(if opt.checksum_required {
            ChecksumPolicy::Required
        } else {
            ChecksumPolicy::Optional
        });
    }
    let mut unwrap = SampleUnwrapper::new(100);
    let mut hello: Option<Hello> = None;
    let mut cal = (cfg.calibration_base, cfg.calibration_mass);
    let mut c = Counts {
        connects: 1,
        ..Default::default()
    };
    let mut frame = [0u8; wire::MAX_ENCODED_LEN];
    let mut rx = [0u8; 8192];
    let mut heartbeat_seq = 0u32;
    let mut last_heartbeat = Instant::now() - Duration::from_secs(1);
    let mut last_hello_request = Instant::now() - Duration::from_secs(1);
    let mut last_status = Instant::now();
    let mut last_log = Instant::now();
    let mut logged_errors = 0u64;
    let mut logged_gaps = 0u64;
    let mut lost_at: Option<Instant> = None;
    let mut last_open_try = Instant::now();
    let mut status_seq = 0u64;
    let safe = cfg.safety.safe_coil;
    let mut send_safe_on_connect = false;
    let mut controller = Controller::Waiting;
    let mut last_command = Instant::now();
    let mut last_sample = Instant::now();
    // The next sample published starts a session (rigd re-zeroes and restarts estimation).
    let mut mark_session = true;
    tracing::info!(
        "rig-daq: {} opened ({} baud, {} format)",
        opt.port,
        opt.baud,
        opt.format
    );

    let write_msg =
        |port: &mut serialport::TTYPort, msg: &Message, frame: &mut [u8]| -> std::io::Result<()> {
            let n = opt
                .format
                .encode(msg, frame)
                .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
            port.write_all(&frame[..n])
        };

    while !stop.load(Ordering::Relaxed) {
        // Reconnect.
        if port.is_none() {
            if last_open_try.elapsed() >= Duration::from_millis(100) {
                last_open_try = Instant::now();
                if let Ok(p) = open(opt) {
                    // What the board sent while nobody listened is stale.
                    let _ = serialport::SerialPort::clear(&p, serialport::ClearBuffer::Input);
                    let gap = lost_at
                        .take()
                        .map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
                    tracing::info!(
                        "rig-daq: board back on {} after {gap:.0} ms; resynchronising",
                        opt.port
                    );
                    port = Some(p);
                    mark_session = true;
                    c.connects += 1;
                    decoder.resync();
                    hello = None;
                    send_safe_on_connect = true;
                    last_hello_request = Instant::now() - Duration::from_secs(1);
                }
            }
            std::thread::sleep(Duration::from_millis(2));
            publish_status(
                &status_pub,
                &mut status_seq,
                &mut last_status,
                &c,
                &decoder,
                false,
                hello.as_ref(),
                opt.format,
            );
            continue;
        }
        let p = port.as_mut().expect("connected");
        let mut lost: Option<String> = None;
        // Sleep until the board sends or rigd commands, so a command is forwarded the moment
        // it is published rather than after the next sample.
        {
            use std::os::fd::AsRawFd;
            let mut fds = [
                libc::pollfd {
                    fd: p.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                },
                libc::pollfd {
                    fd: coil_fd,
                    events: libc::POLLIN,
                    revents: 0,
                },
            ];
            // SAFETY: poll on two valid descriptors with a correct length.
            unsafe { libc::poll(fds.as_mut_ptr(), 2, 2) };
            if fds[1].revents & libc::POLLIN != 0 {
                let _ = coil_listener.try_wait(|_| {});
            }
            if fds[0].revents & (libc::POLLHUP | libc::POLLERR) != 0
                && fds[0].revents & libc::POLLIN == 0
            {
                lost = Some("the port hung up".into());
            }
        }
        // Ask for the Hello until it comes (a board that was already streaming sent its own
        // long ago).
        if hello.is_none() && last_hello_request.elapsed() >= Duration::from_millis(200) {
            last_hello_request = Instant::now();
            if let Err(e) = write_msg(p, &Message::HelloRequest, &mut frame) {
                lost = Some(e.to_string());
            }
        }
        match p.read(&mut rx) {
            Ok(0) => {}
            Ok(n) => {
                c.bytes_read += n as u64;
                let mut publish_err = None;
                decoder.push(&rx[..n], |m| match m {
                    Message::Hello(h) => {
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
                        if h.adc_bits as u32 != cfg.calibration_mass.adc_bits
                            || (h.vref_volts as f64 - cfg.calibration_mass.adc_vref_v).abs() > 1e-3
                        {
                            tracing::warn!(
                                "rig-daq: the board's ADC ({} bits, ±{} V) differs from the configuration ({} bits, ±{} V); using the board's",
                                h.adc_bits,
                                h.vref_volts,
                                cfg.calibration_mass.adc_bits,
                                cfg.calibration_mass.adc_vref_v
                            );
                        }
                        cal = (calibration(&h, &cfg.calibration_base), calibration(&h, &cfg.calibration_mass));
                        if hello.is_some() && last_hello_request.elapsed() > Duration::from_secs(1) {
                            // Unsolicited while streaming: the board restarted.
                            tracing::warn!("rig-daq: the board restarted (unsolicited Hello); new session");
                            unwrap.board_restarted();
                            mark_session = true;
                        }
                        unwrap.set_period_us(h.period_us());
                        hello = Some(h);
                    }
                    Message::Sample(s) => {
                        if hello.is_none() {
                            c.samples_before_hello += 1;
                            return;
                        }
                        let u = unwrap.extend(&s);
                        c.seq_gaps += u.missed;
                        c.samples += 1;
                        let mut flags = s.sample_flags();
                        if u.missed > 0 {
                            flags |= sample_flags::SOURCE_GAP;
                        }
                        if u.restarted && !mark_session {
                            tracing::warn!("rig-daq: the board's counters started again (board restarted); new session");
                            mark_session = true;
                        }
                        if mark_session {
                            flags |= sample_flags::NEW_SESSION;
                            mark_session = false;
                        }
                        let sample = AccelSample {
                            seq: u.seq,
                            t_ns: u.t_ns,
                            publish_mono_ns: mono_ns(),
                            base_accel_mps2: cal.0.counts_to_mps2(s.base),
                            mass_accel_mps2: cal.1.counts_to_mps2(s.mass),
                            version: PROTOCOL_VERSION,
                            flags,
                        };
                        if let Err(e) = accel_pub.send_copy(sample) {
                            publish_err = Some(format!("{e:?}"));
                        }
                        last_sample = Instant::now();
                        let _ = accel_notifier.notify();
                    }
                    _ => {}
                });
                if let Some(e) = publish_err {
                    tracing::warn!("rig-daq: cannot publish a sample: {e}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => lost = Some(e.to_string()),
        }
        // Host → board: the safe state first after a reconnect, then rigd's commands.
        if lost.is_none() && send_safe_on_connect && hello.is_some() {
            send_safe_on_connect = false;
            if let Err(e) = write_msg(p, &safe_command(safe), &mut frame) {
                lost = Some(e.to_string());
            }
        }
        while lost.is_none() {
            let Ok(Some(cmd)) = coil_sub.receive() else {
                break;
            };
            let w = wire::CoilCommand {
                seq: cmd.seq as u32,
                answers: cmd.answers_seq as u32,
                on: cmd.state == CoilState::On as u32,
                level: wire::CoilCommand::level_from_fraction(cmd.level),
            };
            match write_msg(p, &Message::CoilCommand(w), &mut frame) {
                Ok(()) => {
                    c.commands_written += 1;
                    last_heartbeat = Instant::now();
                }
                Err(e) => lost = Some(e.to_string()),
            }
            last_command = Instant::now();
            match controller {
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
            controller = Controller::Alive;
        }
        // rigd's liveness, not rig-daq's, keeps the coils where rigd put them: when its
        // commands stop, the board gets the safe state once and its watchdog starves, so the
        // board drops the coils by itself even if rig-daq hangs next.
        if lost.is_none()
            && controller == Controller::Alive
            && last_command.elapsed() > opt.controller_timeout
        {
            controller = Controller::Lost(Instant::now());
            c.controller_losses += 1;
            let ms = opt.controller_timeout.as_secs_f64() * 1e3;
            if last_sample.elapsed() > opt.controller_timeout {
                tracing::warn!(
                    "rig-daq: no sample from the board and no command from rigd for {ms:.0} ms: \
                     safe coil state sent, the board's watchdog is no longer fed"
                );
            } else {
                tracing::error!(
                    "rig-daq: no command from rigd for {ms:.0} ms while samples flow (rigd \
                     stopped, stalled or died): coils {safe} sent, the board's watchdog is no \
                     longer fed"
                );
            }
            if let Err(e) = write_msg(p, &safe_command(safe), &mut frame) {
                lost = Some(e.to_string());
            }
        }
        let interval = hello
            .map(|h| (h.watchdog_ms as u64 / 3).clamp(1, wire::HEARTBEAT_INTERVAL_MS as u64))
            .unwrap_or(wire::HEARTBEAT_INTERVAL_MS as u64);
        if lost.is_none()
            && controller == Controller::Alive
            && last_heartbeat.elapsed() >= Duration::from_millis(interval)
        {
            heartbeat_seq = heartbeat_seq.wrapping_add(1);
            match write_msg(
                p,
                &Message::Heartbeat(wire::Heartbeat { seq: heartbeat_seq }),
                &mut frame,
            ) {
                Ok(()) => {
                    c.heartbeats += 1;
                    last_heartbeat = Instant::now();
                }
                Err(e) => lost = Some(e.to_string()),
            }
        }
        if let Some(e) = lost {
            tracing::error!(
                "rig-daq: board lost on {} ({e}); its watchdog puts the coils in the safe state; reconnecting",
                opt.port
            );
            port = None;
            lost_at = Some(Instant::now());
            last_open_try = Instant::now();
            c.disconnects += 1;
        }
        // Errors are logged at most once a second, as totals.
        let s = decoder.stats();
        if last_log.elapsed() >= Duration::from_secs(1)
            && (s.errors() > logged_errors || c.seq_gaps > logged_gaps)
        {
            last_log = Instant::now();
            tracing::warn!(
                "rig-daq: {} frames ok, {} CRC errors, {} framing errors, {} samples missed (sequence gaps)",
                s.frames_ok,
                s.crc_errors,
                s.framing_errors,
                c.seq_gaps
            );
            logged_errors = s.errors();
            logged_gaps = c.seq_gaps;
        }
        let connected = port.is_some() && hello.is_some();
        publish_status(
            &status_pub,
            &mut status_seq,
            &mut last_status,
            &c,
            &decoder,
            connected,
            hello.as_ref(),
            opt.format,
        );
    }
    // Leaving: the board gets the safe state, if it is still there.
    if let Some(p) = port.as_mut() {
        let _ = write_msg(p, &safe_command(safe), &mut frame);
        let _ = p.flush();
    }
    let s = decoder.stats();
    Ok(json!({
        "port": opt.port,
        "format": opt.format.to_string(),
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
        "board": hello.map(|h| json!({"firmware": h.firmware.as_str(), "rate_hz": h.rate_hz, "adc_bits": h.adc_bits, "vref_v": h.vref_volts, "watchdog_ms": h.watchdog_ms})),
    }))
}

#[allow(clippy::too_many_arguments)]
fn publish_status(
    pub_: &iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, DaqStatus, ()>,
    seq: &mut u64,
    last: &mut Instant,
    c: &Counts,
    d: &Decoder,
    connected: bool,
    hello: Option<&Hello>,
    format: Format,
) {
    if last.elapsed() < Duration::from_millis(100) {
        return;
    }
    *last = Instant::now();
    *seq += 1;
    let s = d.stats();
    let _ = pub_.send_copy(DaqStatus {
        seq: *seq,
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
        connected: connected as u32,
        format: format.as_u32(),
        board_protocol: hello.map_or(0, |h| h.version as u32),
    });
}

/// Checks that a configuration's calibration makes sense before any port is opened.
pub fn check_config(cfg: &Config) -> Result<()> {
    for (name, c) in [
        ("calibration_base", &cfg.calibration_base),
        ("calibration_mass", &cfg.calibration_mass),
    ] {
        c.validate(name).map_err(|e| anyhow!(e))?;
    }
    if cfg.calibration_mass.adc_bits != cfg.calibration_base.adc_bits {
        bail!(
            "calibration_mass.adc_bits and calibration_base.adc_bits differ: one ADC serves both channels"
        );
    }
    Ok(())
}
