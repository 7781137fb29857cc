//! plant-sim as the DAQ board: the board's side of the serial protocol on a pseudo-terminal.
//!
//! The simulated rig streams Hello and Sample frames at the sample rate (raw ADC counts from
//! the sensor model), applies CoilCommand frames to the coils, answers HelloRequest, and runs
//! the board's watchdog: when neither commands nor heartbeats arrive for its watchdog time,
//! the coils go to the safe state. Faults: corrupted bytes, dropped frames, stalls, and the
//! port closing and reopening (a cable pulled and plugged back).

use std::ffi::CStr;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use std::io::Write;

use rig_model::sensor::Rng;
use rig_protocol::wire::{
    self, Decoder, FirmwareName, Format, Hello, Message, StreamDecoder, status,
};
use rig_runtime::lifecycle::{self, Flow, OpenError, RunError, Task};
use serde_json::{Value, json};

use crate::sim::{Produced, SimCore};

/// A pseudo-terminal: the master is the board's end; the slave path is the port the host
/// opens. The board keeps a slave descriptor of its own, set to raw mode, so that the line
/// discipline never echoes or translates the binary stream, whoever opens the port.
pub struct Pty {
    master: OwnedFd,
    _slave: OwnedFd,
    pub path: String,
}

/// The last OS error, with the call that failed.
fn errno(what: &str) -> std::io::Error {
    let e = std::io::Error::last_os_error();
    std::io::Error::new(e.kind(), format!("{what}: {e}"))
}

impl Pty {
    pub fn open() -> std::io::Result<Self> {
        // SAFETY: plain libc calls on descriptors this function owns; ptsname_r writes into
        // a buffer of the size given.
        unsafe {
            let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK);
            if m < 0 {
                return Err(errno("posix_openpt"));
            }
            let master = OwnedFd::from_raw_fd(m);
            if libc::grantpt(m) != 0 || libc::unlockpt(m) != 0 {
                return Err(errno("grantpt/unlockpt"));
            }
            let mut buf = [0 as libc::c_char; 128];
            if libc::ptsname_r(m, buf.as_mut_ptr(), buf.len()) != 0 {
                return Err(errno("ptsname_r"));
            }
            let path = CStr::from_ptr(buf.as_ptr()).to_string_lossy().into_owned();
            let cpath = std::ffi::CString::new(path.clone()).map_err(std::io::Error::other)?;
            let s = libc::open(
                cpath.as_ptr(),
                libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK,
            );
            if s < 0 {
                return Err(errno("open the pty slave"));
            }
            let slave = OwnedFd::from_raw_fd(s);
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(s, &mut t) != 0 {
                return Err(errno("tcgetattr"));
            }
            libc::cfmakeraw(&mut t);
            if libc::tcsetattr(s, libc::TCSANOW, &t) != 0 {
                return Err(errno("tcsetattr"));
            }
            Ok(Self {
                master,
                _slave: slave,
                path,
            })
        }
    }

    /// Writes what fits; returns the bytes written (0 when the host is not draining).
    fn write(&self, bytes: &[u8]) -> usize {
        // SAFETY: write from a valid buffer to our descriptor.
        let n = unsafe { libc::write(self.master.as_raw_fd(), bytes.as_ptr().cast(), bytes.len()) };
        n.max(0) as usize
    }

    /// Reads what is there (non-blocking).
    fn read(&self, buf: &mut [u8]) -> usize {
        // SAFETY: read into a valid buffer from our descriptor.
        let n = unsafe { libc::read(self.master.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
        n.max(0) as usize
    }
}

/// A fault window on the serial side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub at_s: f64,
    pub duration_s: f64,
}

impl std::str::FromStr for Window {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (a, d) = s
            .split_once('+')
            .ok_or_else(|| format!("{s:?}: write T+DURATION (s), e.g. 1.0+0.5"))?;
        let num = |t: &str| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(|| format!("{s:?}: {t:?} is not a time >= 0"))
        };
        Ok(Window {
            at_s: num(a)?,
            duration_s: num(d)?,
        })
    }
}

pub struct BoardOptions {
    pub format: Format,
    /// A symlink kept pointing at the current pty (it changes when the port is reopened).
    pub link: Option<PathBuf>,
    pub watchdog_ms: u16,
    pub safe_level: f64,
    /// Probability that a byte sent is corrupted (one random bit flipped).
    pub corrupt: f64,
    /// Probability that a frame is not sent.
    pub drop: f64,
    /// The board sends nothing during these windows (simulation time).
    pub stalls: Vec<Window>,
    /// The port closes at `at_s` (simulation time) and reopens after `duration_s` (wall).
    pub reopens: Vec<Window>,
    pub seed: u64,
    pub speed: f64,
}

#[derive(Debug, Default)]
struct Counters {
    frames_sent: u64,
    bytes_sent: u64,
    overruns: u64,
    corrupted_bytes: u64,
    dropped_frames: u64,
    stalled_frames: u64,
    hellos_sent: u64,
    heartbeats: u64,
    watchdog_trips: u64,
    watchdog_after_last_command_ms: Vec<f64>,
    /// CLOCK_MONOTONIC of each trip timed above: a test charges the interval with the
    /// machine's freezes inside it.
    watchdog_trip_mono_ns: Vec<u64>,
    reopen_to_first_command_ms: Vec<f64>,
    reopens: u64,
}

fn update_link(link: &Option<PathBuf>, path: &str) -> Result<(), OpenError> {
    let io = |what: String| {
        move |e: std::io::Error| OpenError::Io {
            what,
            reason: e.to_string(),
        }
    };
    if let Some(l) = link {
        let tmp = l.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(path, &tmp)
            .map_err(io(format!("cannot create the link {}", tmp.display())))?;
        std::fs::rename(&tmp, l).map_err(io(format!("cannot update the link {}", l.display())))?;
    }
    Ok(())
}

fn pty_error(e: std::io::Error) -> OpenError {
    OpenError::Device {
        device: "a pseudo-terminal".into(),
        reason: e.to_string(),
    }
}

const RING: usize = 1 << 16;

/// Runs the board until the scenario ends or `stop` is set. Prints the port path on the
/// first line of stdout (and again after every reopen). Returns the serial summary.
pub fn run(
    core: &mut SimCore,
    opt: &BoardOptions,
    stop: Arc<AtomicBool>,
    rate_hz: f64,
) -> Result<Value, RunError<OpenError>> {
    lifecycle::run(
        &stop,
        || BoardTask::open(core, opt, &stop, rate_hz),
        |()| {},
    )
}

/// The simulated board as a [`Task`]: one turn produces a sample, sends its frame, then
/// takes the host's messages and runs the watchdog until the next sample is due.
struct BoardTask<'a> {
    core: &'a mut SimCore,
    opt: &'a BoardOptions,
    stop: &'a AtomicBool,
    pty: Pty,
    hello: Hello,
    decoder: Decoder,
    rng: Rng,
    c: Counters,
    buf: [u8; wire::MAX_ENCODED_LEN],
    rx: [u8; 4096],
    /// When each sample's frame went out (by seq modulo [`RING`]), for the loop latency.
    publish_mono: Vec<u64>,
    pace: crate::sim::Pace,
    period_ns: f64,
    /// The watchdog: last fed by a command or a heartbeat.
    fed_at: Instant,
    last_command_at: Option<Instant>,
    tripped: bool,
    awaiting_first_after_reopen: Option<Instant>,
    reopened: Vec<bool>,
}

impl<'a> BoardTask<'a> {
    /// Opens the pseudo-terminal, offers its path and sends the Hello.
    fn open(
        core: &'a mut SimCore,
        opt: &'a BoardOptions,
        stop: &'a AtomicBool,
        rate_hz: f64,
    ) -> Result<Self, OpenError> {
        let pty = Pty::open().map_err(pty_error)?;
        let cal = core.mass_calibration();
        let mut hello = Hello::new(
            FirmwareName::truncated("plant-sim board 1"),
            cal.adc_bits as u8,
            cal.adc_vref_v as f32,
            rate_hz.round() as u32,
        );
        hello.watchdog_ms = opt.watchdog_ms;
        let dt = core.dt();
        let mut task = Self {
            core,
            opt,
            stop,
            pty,
            hello,
            decoder: Decoder::new(opt.format),
            rng: Rng::new(opt.seed ^ 0xB0A2D),
            c: Counters::default(),
            buf: [0u8; wire::MAX_ENCODED_LEN],
            rx: [0u8; 4096],
            publish_mono: vec![0u64; RING],
            pace: crate::sim::Pace::new(dt / opt.speed),
            period_ns: dt / opt.speed * 1e9,
            fed_at: Instant::now(),
            last_command_at: None,
            tripped: false,
            awaiting_first_after_reopen: None,
            reopened: vec![false; opt.reopens.len()],
        };
        task.offer_port()?;
        task.send_hello();
        Ok(task)
    }

    /// The port's path on stdout and in the link: where the host finds the board.
    fn offer_port(&self) -> Result<(), OpenError> {
        println!("{}", self.pty.path);
        update_link(&self.opt.link, &self.pty.path)?;
        let _ = std::io::stdout().flush();
        Ok(())
    }

    /// Sends a frame; `allow_faults`: it may be dropped or corrupted as configured.
    fn send(&mut self, msg: &Message, allow_faults: bool) {
        let Ok(n) = self.opt.format.encode(msg, &mut self.buf) else {
            return;
        };
        let (opt, c, rng) = (self.opt, &mut self.c, &mut self.rng);
        if allow_faults && opt.drop > 0.0 && rng.uniform() < opt.drop {
            c.dropped_frames += 1;
            return;
        }
        let mut frame = self.buf;
        if allow_faults && opt.corrupt > 0.0 {
            for b in frame[..n].iter_mut() {
                if rng.uniform() < opt.corrupt {
                    *b ^= 1 << (rng.next_u64() % 8);
                    c.corrupted_bytes += 1;
                }
            }
        }
        let w = self.pty.write(&frame[..n]);
        if w < n {
            // The host is not reading fast enough (or not there): the rest is lost, as on a
            // UART with nobody listening.
            c.overruns += 1;
        }
        c.bytes_sent += w as u64;
        c.frames_sent += 1;
    }

    fn send_hello(&mut self) {
        self.send(&Message::Hello(self.hello), false);
        self.c.hellos_sent += 1;
    }

    /// Port closed and reopened later: the cable pulled and plugged back in.
    fn reopen_if_due(&mut self, t_s: f64) -> Result<(), OpenError> {
        for (i, w) in self.opt.reopens.iter().enumerate() {
            if self.reopened[i] || t_s < w.at_s {
                continue;
            }
            self.reopened[i] = true;
            // Closing the old pty hangs the host's end up; the new one is offered (path
            // printed, link moved) only after the outage.
            let old = std::mem::replace(&mut self.pty, Pty::open().map_err(pty_error)?);
            drop(old);
            let t0 = Instant::now();
            std::thread::sleep(Duration::from_secs_f64(w.duration_s));
            self.pace.shift(t0.elapsed());
            self.offer_port()?;
            self.decoder = Decoder::new(self.opt.format);
            self.c.reopens += 1;
            self.awaiting_first_after_reopen = Some(Instant::now());
            self.send_hello();
        }
        Ok(())
    }

    /// The sample's frame (raw counts and status bits), unless the board stalls.
    fn send_sample(&mut self, p: &Produced) {
        let stalled = self
            .opt
            .stalls
            .iter()
            .any(|w| p.t_s >= w.at_s && p.t_s < w.at_s + w.duration_s);
        if stalled || !p.send {
            self.c.stalled_frames += 1;
            return;
        }
        let mut st = status::SIMULATED;
        for (bit, on) in [
            (status::BASE_SATURATED, p.base.saturated),
            (status::MASS_SATURATED, p.mass.saturated),
            (status::COIL_ON, p.truth.coil_on()),
            (status::WATCHDOG, self.tripped),
        ] {
            if on {
                st |= bit;
            }
        }
        let sample = wire::Sample {
            seq: p.seq as u32,
            t_us: (p.t_s * 1e6).round() as u64 as u32,
            base: p.base.counts,
            mass: p.mass.counts,
            status: st,
        };
        self.publish_mono[(p.seq as usize) % RING] = rig_runtime::mono_ns();
        self.send(&Message::Sample(sample), true);
    }

    /// The host's messages: coil commands (applied, the watchdog fed), heartbeats (the
    /// watchdog fed) and Hello requests (answered).
    fn take_host_messages(&mut self, p: &Produced, produced_at: Instant) {
        let n = self.pty.read(&mut self.rx);
        if n == 0 {
            return;
        }
        let mut hello_wanted = false;
        let arrival = p.t_s + produced_at.elapsed().as_secs_f64() * self.opt.speed;
        let Self {
            core,
            decoder,
            rx,
            publish_mono,
            c,
            period_ns,
            fed_at,
            last_command_at,
            tripped,
            awaiting_first_after_reopen,
            ..
        } = self;
        decoder.push(&rx[..n], |m| match m {
            Message::CoilCommand(cmd) => {
                let now = rig_runtime::mono_ns();
                let pub_ns = publish_mono[(cmd.answers as usize) % RING];
                if pub_ns > 0 && now >= pub_ns {
                    let ns = now - pub_ns;
                    core.summary.latency(p.t_s, ns, ns as f64 > *period_ns);
                }
                core.summary.commands_received += 1;
                core.command(cmd.effective_level() as f64 / u16::MAX as f64, arrival);
                *fed_at = Instant::now();
                *last_command_at = Some(*fed_at);
                *tripped = false;
                if let Some(t) = awaiting_first_after_reopen.take() {
                    c.reopen_to_first_command_ms
                        .push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            Message::Heartbeat(_) => {
                *fed_at = Instant::now();
                c.heartbeats += 1;
            }
            Message::HelloRequest => hello_wanted = true,
            _ => {}
        });
        if hello_wanted {
            self.send_hello();
        }
    }

    /// The board's watchdog: starved for its time, it puts the coils in the safe state.
    fn watchdog(&mut self) {
        if self.opt.watchdog_ms > 0
            && !self.tripped
            && self.fed_at.elapsed() > Duration::from_millis(self.opt.watchdog_ms as u64)
            && self.core.produced() > 1
        {
            self.tripped = true;
            self.c.watchdog_trips += 1;
            self.core.safe_state(self.opt.safe_level);
            self.core.summary.watchdog_trips += 1;
            if let Some(t) = self.last_command_at {
                self.c
                    .watchdog_after_last_command_ms
                    .push(t.elapsed().as_secs_f64() * 1e3);
                self.c.watchdog_trip_mono_ns.push(rig_runtime::mono_ns());
            }
        }
    }

    fn summary(&self) -> Value {
        let s = self.decoder.stats();
        let c = &self.c;
        json!({
            "port": self.pty.path,
            "format": self.opt.format.to_string(),
            "frames_sent": c.frames_sent,
            "bytes_sent": c.bytes_sent,
            "overruns": c.overruns,
            "corrupted_bytes": c.corrupted_bytes,
            "dropped_frames": c.dropped_frames,
            "stalled_frames": c.stalled_frames,
            "hellos_sent": c.hellos_sent,
            "heartbeats_received": c.heartbeats,
            "host_frames_ok": s.frames_ok,
            "host_crc_errors": s.crc_errors,
            "host_framing_errors": s.framing_errors,
            "reopens": c.reopens,
            "reopen_to_first_command_ms": c.reopen_to_first_command_ms,
            "watchdog_trips": c.watchdog_trips,
            "watchdog_after_last_command_ms": c.watchdog_after_last_command_ms,
            "watchdog_trip_mono_ns": c.watchdog_trip_mono_ns,
        })
    }
}

impl Task for BoardTask<'_> {
    type Ready = ();
    /// A reopen of the port failed.
    type Error = OpenError;
    /// The serial summary.
    type Output = Value;

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, OpenError> {
        let Some(p) = self.core.next_sample() else {
            return Ok(Flow::Done);
        };
        self.reopen_if_due(p.t_s)?;
        self.send_sample(&p);
        // Until the next sample is due: take the host's messages, run the watchdog.
        let produced_at = Instant::now();
        let due = self.pace.catch_up(p.seq + 1);
        loop {
            self.take_host_messages(&p, produced_at);
            self.watchdog();
            // A board's samples come with USB-like jitter anyway: sleeping instead of
            // spinning leaves the cores to rig-daq and rigd.
            if !crate::sim::pace_towards(due, Duration::ZERO) {
                break;
            }
        }
        Ok(Flow::Continue)
    }

    /// A run cut short is marked so; the summary of the serial side.
    fn safe(self) -> Value {
        if self.stop.load(Ordering::Relaxed) && self.core.produced() < self.core.total() {
            self.core.summary.interrupted = true;
        }
        self.summary()
    }
}
