//! `rigctl monitor`: a live dashboard of one rig, or one line per interval with `--plain`.
//!
//! It keeps up with 10 kHz telemetry by reducing it on its side to min/max envelopes per
//! screen column (peaks are never lost, samples are not drawn one by one) and only ever
//! subscribes: a slow terminal loses its own oldest telemetry, never rigd's time.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use iceoryx2::prelude::PortFactory;
use rig_protocol::{
    CoilState, Event, EventKind, FaultCode, Mode, RigName, RigStatus, Stage, Telemetry, Topic,
    read_text,
};
use rig_runtime::{NodeOptions, create_node, open_topic};

use crate::trigger::{Row, Shot, Trigger};

#[derive(Debug, clap::Args, Clone)]
pub struct MonitorArgs {
    /// One text line per interval instead of the dashboard (automatic when stdout is not a
    /// terminal).
    #[arg(long)]
    pub plain: bool,
    /// Interval of the plain lines, s.
    #[arg(long, default_value_t = 1.0)]
    pub interval: f64,
    /// Stop after this many seconds (default: until q or Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Width of the charts' time window, s.
    #[arg(long, default_value_t = 2.0)]
    pub window: f64,
}

/// Min/max envelope of one channel over equal time buckets.
#[derive(Debug, Clone)]
pub struct Envelope {
    bucket_ns: u64,
    buckets: VecDeque<(u64, f64, f64)>,
    capacity: usize,
}

impl Envelope {
    pub fn new(window_s: f64, columns: usize) -> Self {
        Self {
            bucket_ns: ((window_s / columns as f64) * 1e9).max(1.0) as u64,
            buckets: VecDeque::with_capacity(columns + 1),
            capacity: columns,
        }
    }

    pub fn push(&mut self, t_ns: u64, v: f64) {
        if !v.is_finite() {
            return;
        }
        let b = t_ns / self.bucket_ns;
        match self.buckets.back_mut() {
            Some(last) if last.0 == b => {
                last.1 = last.1.min(v);
                last.2 = last.2.max(v);
            }
            _ => {
                self.buckets.push_back((b, v, v));
                while self.buckets.len() > self.capacity {
                    self.buckets.pop_front();
                }
            }
        }
    }

    /// Points to draw: each bucket's min and max, at its time (s).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut p = Vec::with_capacity(self.buckets.len() * 2);
        for &(b, lo, hi) in &self.buckets {
            let t = (b * self.bucket_ns) as f64 * 1e-9;
            p.push((t, lo));
            p.push((t, hi));
        }
        p
    }

    pub fn bounds(&self) -> (f64, f64) {
        let lo = self
            .buckets
            .iter()
            .map(|b| b.1)
            .fold(f64::INFINITY, f64::min);
        let hi = self
            .buckets
            .iter()
            .map(|b| b.2)
            .fold(f64::NEG_INFINITY, f64::max);
        if lo.is_finite() {
            (lo, hi)
        } else {
            (-1.0, 1.0)
        }
    }

    pub fn time_bounds(&self) -> (f64, f64) {
        match (self.buckets.front(), self.buckets.back()) {
            (Some(a), Some(b)) => (
                (a.0 * self.bucket_ns) as f64 * 1e-9,
                ((b.0 + 1) * self.bucket_ns) as f64 * 1e-9,
            ),
            _ => (0.0, 1.0),
        }
    }
}

/// The last triggered window as drawn: its summary, when it happened, its envelopes.
struct ShotView {
    shot: Shot,
    /// Wall clock of the onset, UTC.
    wall: String,
    base: Envelope,
    mass: Envelope,
    disp: Envelope,
}

impl ShotView {
    /// Built once per completed window (not per frame).
    fn new(shot: Shot, rows: &[Row], wall: String, columns: usize) -> Self {
        // A little wider than the window: its first bucket never falls out.
        let span = (shot.end_t_ns.saturating_sub(shot.start_t_ns) as f64 * 1e-9).max(1e-3) * 1.01;
        let mut v = Self {
            shot,
            wall,
            base: Envelope::new(span, columns),
            mass: Envelope::new(span, columns),
            disp: Envelope::new(span, columns),
        };
        for r in rows {
            v.base.push(r.t_ns, r.base_accel_mps2);
            v.mass.push(r.t_ns, r.mass_accel_mps2);
            v.disp.push(r.t_ns, r.rel_disp_m * 1e3);
        }
        v
    }
}

/// `HH:MM:SS UTC` of `now` minus `ago_s`.
fn utc_hms(now: std::time::SystemTime, ago_s: f64) -> String {
    let t = now
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
        - ago_s;
    let s = t.max(0.0) as u64 % 86_400;
    format!("{:02}:{:02}:{:02} UTC", s / 3600, s / 60 % 60, s % 60)
}

/// The plain line of a completed window.
pub fn shot_line(s: &Shot, wall: &str) -> String {
    format!(
        "shock window: onset t={:.4}s ({wall}) duration={:.3}s end={} peak_base_mps2={:.3} \
         peak_mass_mps2={:.3} peak_disp_mm={:.4} rows={}",
        s.onset_t_ns as f64 * 1e-9,
        s.duration_s(),
        s.end.as_str(),
        s.peak_base_mps2,
        s.peak_mass_mps2,
        s.peak_disp_m * 1e3,
        s.rows
    )
}

/// What the monitor knows.
struct State {
    base: Envelope,
    mass: Envelope,
    disp: Envelope,
    energy: Envelope,
    last: Option<Telemetry>,
    status: Option<RigStatus>,
    events: VecDeque<String>,
    received: u64,
    window_received: u64,
    skipped: u64,
    last_seq: Option<u64>,
    last_lost: u64,
    ages: Vec<u64>,
    rate: f64,
    age_p99_us: f64,
    /// When telemetry last arrived.
    last_seen: Option<Instant>,
    trigger: Trigger,
    shot: Option<ShotView>,
    /// A window completed since the plain loop last printed one (its line).
    completed: Option<String>,
    columns: usize,
}

impl State {
    fn new(window: f64, columns: usize) -> Self {
        Self {
            base: Envelope::new(window, columns),
            mass: Envelope::new(window, columns),
            disp: Envelope::new(window, columns),
            energy: Envelope::new(window, columns),
            last: None,
            status: None,
            events: VecDeque::new(),
            received: 0,
            window_received: 0,
            skipped: 0,
            last_seq: None,
            last_lost: 0,
            ages: Vec::with_capacity(20_000),
            rate: 0.0,
            age_p99_us: 0.0,
            last_seen: None,
            trigger: Trigger::monitor(),
            shot: None,
            completed: None,
            columns,
        }
    }

    fn telemetry(&mut self, t: &Telemetry) {
        if let Some(last) = self.last_seq
            && t.seq > last + 1
        {
            // Gaps rigd counted as lost samples are upstream; the rest is this monitor's.
            let upstream = t.lost_samples.saturating_sub(self.last_lost);
            self.skipped += (t.seq - last - 1).saturating_sub(upstream);
        }
        self.last_seq = Some(t.seq);
        self.last_lost = t.lost_samples;
        self.telemetry_sample(t);
    }

    /// A telemetry sample into the charts, the counters and the trigger (its gaps counted by
    /// the caller).
    fn telemetry_sample(&mut self, t: &Telemetry) {
        self.last_seen = Some(Instant::now());
        self.received += 1;
        self.window_received += 1;
        self.base.push(t.t_ns, t.base_accel_mps2);
        self.mass.push(t.t_ns, t.mass_accel_mps2);
        // Relative to the base: drift-free (the absolute estimate carries the base integral).
        self.disp.push(t.t_ns, t.rel_disp_m * 1e3);
        self.energy.push(t.t_ns, t.energy_j * 1e3);
        if self.ages.len() < self.ages.capacity() {
            self.ages.push(t.sample_age_ns);
        }
        self.last = Some(*t);
        if let Some(shot) = self.trigger.push(Row::of(t))
            && let Some((_, rows)) = self.trigger.last()
        {
            // The telemetry is about real time: the onset was the window's length ago.
            let wall = utc_hms(
                std::time::SystemTime::now(),
                shot.end_t_ns.saturating_sub(shot.onset_t_ns) as f64 * 1e-9,
            );
            self.completed = Some(shot_line(&shot, &wall));
            self.shot = Some(ShotView::new(shot, rows, wall, self.columns));
        }
    }

    fn roll(&mut self, elapsed: f64) {
        self.rate = self.window_received as f64 / elapsed.max(1e-9);
        self.window_received = 0;
        self.ages.sort_unstable();
        self.age_p99_us = self
            .ages
            .get((self.ages.len() as f64 * 0.99) as usize)
            .or(self.ages.last())
            .map_or(0.0, |v| *v as f64 / 1e3);
        self.ages.clear();
    }

    fn event(&mut self, e: &Event) {
        let kind = EventKind::from_u32(e.kind);
        if matches!(kind, Some(EventKind::Switch)) {
            return;
        }
        self.events.push_front(format!(
            "{:>9.3} s  {:<15} {}",
            e.t_ns as f64 * 1e-9,
            kind.map_or("?", |k| k.as_str()),
            read_text(&e.text)
        ));
        self.events.truncate(50);
    }

    fn plain_line(&self) -> String {
        let (stage, mode, coil, fault, switches, zeta, lost, p99) = match (&self.status, &self.last)
        {
            (Some(s), _) => (
                Stage::from_u32(s.stage).map_or("?", |v| v.as_str()),
                Mode::from_u32(s.mode).map_or("?", |v| v.as_str()),
                CoilState::from_u32(s.coil_state).map_or("?", |v| v.as_str()),
                FaultCode::from_u32(s.fault).map_or("?", |v| v.as_str()),
                s.switch_count,
                s.zeta_eq_live,
                s.lost_samples,
                s.compute_p99_ns,
            ),
            _ => ("?", "?", "?", "?", 0, 0.0, 0, 0),
        };
        let (disp, energy) = self
            .last
            .map_or((0.0, 0.0), |t| (t.mass_disp_m, t.energy_j));
        format!(
            "t={:.3}s stage={stage} mode={mode} coil={coil} coil_c={:.1} fault={fault} rate={:.0}Hz \
             lost={lost} skipped={} switches={switches} zeta_eq={zeta:.3} disp_mm={:.4} \
             energy_mJ={:.4} compute_p99_us={:.2} age_p99_us={:.1}",
            self.last.map_or(0.0, |t| t.t_ns as f64 * 1e-9),
            self.last.map_or(0.0, |t| t.coil_temperature_c),
            self.rate,
            self.skipped,
            disp * 1e3,
            energy * 1e3,
            p99 as f64 / 1e3,
            self.age_p99_us
        )
    }
}

pub fn run(rig: &RigName, a: &MonitorArgs) -> Result<()> {
    let stop = stop_on_signals();
    run_with_stop(rig, a, stop.clone(), stop)
}

/// SIGINT, SIGTERM and SIGHUP (the terminal closed) end the monitor; a second one ends it
/// at once, whatever it is doing.
fn stop_on_signals() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if s.swap(true, std::sync::atomic::Ordering::Relaxed) {
            std::process::exit(130);
        }
    });
    stop
}

fn check(a: &MonitorArgs) -> Result<()> {
    if !(a.interval > 0.0 && a.window > 0.0) {
        return Err(anyhow!("--interval and --window must be > 0"));
    }
    Ok(())
}

/// Waits up to `timeout` for input on the terminal; false on a timeout or a hang-up.
fn key_waiting(timeout: Duration) -> bool {
    use std::os::fd::AsRawFd;
    let fd = std::io::stdin().as_raw_fd();
    // SAFETY: isatty and poll on stdin, which lives as long as the process.
    if unsafe { libc::isatty(fd) } == 0 {
        std::thread::sleep(timeout);
        return true;
    }
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let n = unsafe { libc::poll(&mut p, 1, timeout.as_millis() as i32) };
    n > 0 && p.revents & libc::POLLIN != 0 && p.revents & libc::POLLHUP == 0
}

/// Whether the controlling terminal is still there. A pty whose other end closed (tmux
/// killed, ssh dropped) polls as hung up; crossterm's reader would spin on its EOF.
fn terminal_alive() -> bool {
    use std::os::fd::AsRawFd;
    let stdin = std::io::stdin();
    let fd = stdin.as_raw_fd();
    // SAFETY: isatty and poll on a descriptor we own for the process's lifetime.
    if unsafe { libc::isatty(fd) } == 0 {
        return true;
    }
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let n = unsafe { libc::poll(&mut p, 1, 0) };
    !(n > 0 && p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0)
}

/// The monitor until `done` or `stop` is set (or its duration passes, or q is pressed).
pub fn run_with_stop(
    rig: &RigName,
    a: &MonitorArgs,
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<()> {
    check(a)?;
    let node = create_node(
        rig,
        &NodeOptions {
            node_name: "rigctl-monitor".into(),
        },
    )?;
    let tele_svc = open_topic::<Telemetry>(&node)?;
    let tele = tele_svc
        .subscriber_builder()
        .buffer_size(<Telemetry as Topic>::SETTINGS.subscriber_max_buffer_size)
        .create()
        .map_err(|e| anyhow!("cannot subscribe {rig}/telemetry: {e:?}"))?;
    let status = open_topic::<RigStatus>(&node)?
        .subscriber_builder()
        .history_request(1)
        .create()
        .map_err(|e| anyhow!("cannot subscribe {rig}/status: {e:?}"))?;
    let events = open_topic::<Event>(&node)?
        .subscriber_builder()
        .history_request(<Event as Topic>::SETTINGS.history_size)
        .buffer_size(1024)
        .create()
        .map_err(|e| anyhow!("cannot subscribe {rig}/events: {e:?}"))?;
    let poll = |st: &mut State| -> Result<()> {
        while let Some(t) = tele.receive().map_err(|e| anyhow!("{e:?}"))? {
            st.telemetry(&t);
        }
        while let Some(s) = status.receive().map_err(|e| anyhow!("{e:?}"))? {
            st.status = Some(*s);
        }
        while let Some(e) = events.receive().map_err(|e| anyhow!("{e:?}"))? {
            st.event(&e);
        }
        Ok(())
    };
    let waiting = (tele_svc.dynamic_config().number_of_publishers() == 0).then(|| {
        format!("rigctl: nobody publishes {rig}/telemetry yet (is rigd running?); waiting")
    });
    drive(rig, a, poll, waiting, done, stop)
}

/// The monitor's loop over a source (`poll` takes what arrived into the state): the plain
/// lines or the dashboard, until `done` or `stop`. `waiting`: said first when nothing
/// publishes yet.
fn drive(
    rig: &RigName,
    a: &MonitorArgs,
    mut poll: impl FnMut(&mut State) -> Result<()>,
    waiting: Option<String>,
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Result<()> {
    let plain = a.plain || !std::io::stdout().is_terminal();
    let mut st = State::new(a.window, 240);
    let started = Instant::now();
    let mut window = Instant::now();
    let finished = done;
    let done = |started: &Instant| {
        stop.load(std::sync::atomic::Ordering::Relaxed)
            || finished.load(std::sync::atomic::Ordering::Relaxed)
            || a.duration
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
    };
    if plain {
        if let Some(w) = waiting {
            rig_runtime::say!("{w}");
        }
        while !done(&started) {
            poll(&mut st)?;
            if let Some(line) = st.completed.take() {
                use std::io::Write;
                let mut out = std::io::stdout().lock();
                if writeln!(out, "{line}").and_then(|_| out.flush()).is_err() {
                    return Ok(());
                }
            }
            if window.elapsed().as_secs_f64() >= a.interval {
                st.roll(window.elapsed().as_secs_f64());
                window = Instant::now();
                use std::io::Write;
                let mut out = std::io::stdout().lock();
                // A closed pipe or terminal ends the monitor (no panic, no spinning).
                if writeln!(out, "{}", st.plain_line())
                    .and_then(|_| out.flush())
                    .is_err()
                {
                    return Ok(());
                }
            }
            // 5 ms while telemetry flows; 25 ms once rigd has been quiet for a second.
            let quiet = st
                .last_seen
                .is_none_or(|t| t.elapsed() > Duration::from_secs(1));
            std::thread::sleep(Duration::from_millis(if quiet { 25 } else { 5 }));
        }
        return Ok(());
    }
    tui(rig, a, &mut st, &mut poll, &done, &started)
}

/// `rigctl monitor --zenoh`: the same monitor over the lab's Zenoh (a decimated bridge is
/// fine: the envelopes and the trigger take what comes, and only the bridge's numbers count
/// as missed, not the samples the decimation left out).
pub fn run_zenoh(session: &zenoh::Session, rig: &RigName, a: &MonitorArgs) -> Result<()> {
    use crate::lab::{self, Header};
    use zenoh::Wait;
    check(a)?;
    let stop = stop_on_signals();
    let name = rig.as_str();
    let subscribe = |suffix: &str| {
        session
            .declare_subscriber(lab::key(name, suffix))
            .with(zenoh::handlers::FifoChannel::new(1 << 15))
            .wait()
            .map_err(|e| anyhow!("cannot subscribe {}: {e}", lab::key(name, suffix)))
    };
    let (tele, status, events) = (
        subscribe("telemetry")?,
        subscribe("status")?,
        subscribe("events")?,
    );
    let history = lab::remote::event_history(session, name, Some(50)).unwrap_or_default();
    let mut numbers = lab::remote::NetStream::default();
    let mut history = Some(history);
    let poll = move |st: &mut State| -> Result<()> {
        if let Some(h) = history.take() {
            for (bytes, _) in h {
                if let Some(e) = crate::mcapfmt::decode::<Event>(&bytes) {
                    st.event(&e);
                }
            }
        }
        while let Ok(Some(s)) = tele.try_recv() {
            let bytes = s.payload().to_bytes();
            if let (Some(t), Some(h)) = (
                crate::mcapfmt::decode::<Telemetry>(&bytes),
                Header::of(s.attachment()),
            ) {
                let missed = numbers.missed();
                numbers.arrived(h.session, h.seq);
                st.skipped += numbers.missed() - missed;
                st.telemetry_sample(&t);
            }
        }
        while let Ok(Some(s)) = status.try_recv() {
            if let Some(v) = crate::mcapfmt::decode::<RigStatus>(&s.payload().to_bytes()) {
                st.status = Some(v);
            }
        }
        while let Ok(Some(s)) = events.try_recv() {
            if let Some(e) = crate::mcapfmt::decode::<Event>(&s.payload().to_bytes()) {
                st.event(&e);
            }
        }
        Ok(())
    };
    let waiting = lab::live_rigs(session, name, Duration::from_secs(1))
        .ok()
        .filter(|r| r.is_empty())
        .map(|_| {
            format!("rigctl: no bridge of rig {name} on the lab's Zenoh yet (is rig-bridge running?); waiting")
        });
    drive(rig, a, poll, waiting, stop.clone(), stop)
}

fn tui(
    rig: &RigName,
    a: &MonitorArgs,
    st: &mut State,
    poll: &mut dyn FnMut(&mut State) -> Result<()>,
    done: &dyn Fn(&Instant) -> bool,
    started: &Instant,
) -> Result<()> {
    use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode};
    // Last line of defence: whatever the UI is doing, a terminal that went away ends the
    // process within a second (no half-core spinning on a dead pty).
    std::thread::spawn(|| {
        loop {
            std::thread::sleep(Duration::from_millis(250));
            if !terminal_alive() {
                std::thread::sleep(Duration::from_millis(750));
                std::process::exit(1);
            }
        }
    });
    let mut terminal = ratatui::init();
    let mut window = Instant::now();
    let mut note =
        String::from("q quit · a arm · d disarm · r reset fault · c combined · o passive-on");
    let result = (|| -> Result<()> {
        while !done(started) {
            if !terminal_alive() {
                return Err(anyhow!("the terminal went away"));
            }
            poll(st)?;
            if window.elapsed() >= Duration::from_secs(1) {
                st.roll(window.elapsed().as_secs_f64());
                window = Instant::now();
            }
            terminal.draw(|f| draw(f, rig, a, st, &note))?;
            // Our own wait for a key: crossterm's spins on the EOF of a hung-up terminal.
            if !key_waiting(Duration::from_millis(40)) {
                continue;
            }
            if event::poll(Duration::ZERO)?
                && let TermEvent::Key(k) = event::read()?
            {
                let op = match k.code {
                    KeyCode::Char('q') | KeyCode::Esc => break,
                    KeyCode::Char('a') => Some(("arm", rig_protocol::ControlOp::Arm, None)),
                    KeyCode::Char('d') => Some(("disarm", rig_protocol::ControlOp::Disarm, None)),
                    KeyCode::Char('r') => {
                        Some(("reset", rig_protocol::ControlOp::ResetFault, None))
                    }
                    KeyCode::Char('c') => Some((
                        "mode combined",
                        rig_protocol::ControlOp::SetMode,
                        Some(Mode::Combined),
                    )),
                    KeyCode::Char('o') => Some((
                        "mode passive-on",
                        rig_protocol::ControlOp::SetMode,
                        Some(Mode::PassiveOn),
                    )),
                    _ => None,
                };
                if let Some((what, op, mode)) = op {
                    note = match crate::ctl::Ctl::connect(rig).and_then(|mut c| match mode {
                        Some(m) => c.set_mode(m),
                        None => c.op(op),
                    }) {
                        Ok(r) => format!("{what}: {}", read_text(&r.message)),
                        Err(e) => format!("{what}: {e:#}"),
                    };
                }
            }
        }
        Ok(())
    })();
    // Not ratatui::restore(), nor the Terminal's drop: both report a failure with
    // eprintln!, which panics (and aborts) when the terminal stderr is on has gone away.
    if terminal.show_cursor().is_err() {
        std::mem::forget(terminal);
    }
    let _ = ratatui::try_restore();
    result
}

fn draw(f: &mut ratatui::Frame, rig: &RigName, a: &MonitorArgs, st: &State, note: &str) {
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::Color;
    use ratatui::widgets::{Block, List, Paragraph};

    let rows = Layout::vertical([
        Constraint::Length(4),
        Constraint::Percentage(24),
        Constraint::Percentage(24),
        Constraint::Percentage(24),
        Constraint::Min(6),
    ])
    .split(f.area());
    f.render_widget(
        Paragraph::new(header_lines(st, note))
            .block(Block::bordered().title(format!(" rig {} ", rig.as_str()))),
        rows[0],
    );
    let w = a.window;
    let channels = [
        ("base acceleration", "m/s²", Color::Cyan),
        ("mass acceleration", "m/s²", Color::Yellow),
        ("estimated displacement v − ξ", "mm", Color::Green),
    ];
    let live = [&st.base, &st.mass, &st.disp];
    let shot = st.shot.as_ref().map(|v| [&v.base, &v.mass, &v.disp]);
    let titles = shot_titles(st.shot.as_ref().map(|v| (&v.shot, v.wall.as_str())));
    for (i, (name, unit, color)) in channels.into_iter().enumerate() {
        // The live window on the left, the last shock beside it (a scope's single shot).
        let cols = Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)])
            .split(rows[i + 1]);
        let title = format!(" {name} [{unit}], last {w} s ");
        draw_chart(f, live[i], &title, color, cols[0]);
        match shot {
            Some(envs) => draw_chart(f, envs[i], &titles[i], color, cols[1]),
            None => f.render_widget(
                Paragraph::new(titles[i].as_str())
                    .wrap(ratatui::widgets::Wrap { trim: true })
                    .block(Block::bordered()),
                cols[1],
            ),
        }
    }
    let bottom =
        Layout::horizontal([Constraint::Percentage(35), Constraint::Percentage(65)]).split(rows[4]);
    let energy = format!(" energy V [mJ], last {w} s ");
    draw_chart(f, &st.energy, &energy, Color::Magenta, bottom[0]);
    let items: Vec<String> = st
        .events
        .iter()
        .take(bottom[1].height as usize)
        .cloned()
        .collect();
    f.render_widget(
        List::new(items).block(Block::bordered().title(" events, alarms, faults ")),
        bottom[1],
    );
}

/// The dashboard's three header lines: stage and law, rates and timing, fault.
fn header_lines(st: &State, note: &str) -> Vec<ratatui::text::Line<'static>> {
    use ratatui::style::{Color, Style};
    use ratatui::text::Line;

    let s = st.status.unwrap_or_default();
    let stage = Stage::from_u32(s.stage).map_or("?", |v| v.as_str());
    let coil = CoilState::from_u32(s.coil_state).map_or("?", |v| v.as_str());
    let fault = FaultCode::from_u32(s.fault).unwrap_or(FaultCode::None);
    let fault_style = if fault == FaultCode::None {
        Style::default()
    } else {
        Style::default().fg(Color::Red)
    };
    vec![
        Line::from(format!(
            "stage {stage:<9} mode {:<11} armed {:<3} coils {coil:<3} {:>5.1} °C  switches {:<6} ζ_eq live {:.3} (theory {:.3})  decay/cycle {:.3}",
            Mode::from_u32(s.mode).map_or("?", |v| v.as_str()),
            if s.armed != 0 { "yes" } else { "no" },
            st.last
                .map_or(s.coil_temperature_c, |t| t.coil_temperature_c),
            s.switch_count,
            s.zeta_eq_live,
            s.zeta_eq_theory,
            st.last.map_or(0.0, |t| t.decay_ratio),
        )),
        Line::from(format!(
            "rate {:>7.0} Hz  lost {}  rejected {}  monitor skipped {}  compute p99 {:.2} µs max {:.2} µs  sample age p99 {:.1} µs  delay {:.2}/{:.2} ms",
            st.rate,
            s.lost_samples,
            s.rejected_samples,
            st.skipped,
            s.compute_p99_ns as f64 / 1e3,
            s.compute_max_ns as f64 / 1e3,
            st.age_p99_us,
            s.actuation_delay_s * 1e3,
            s.delay_limit_s * 1e3,
        )),
        Line::styled(
            format!("fault {}   {}{note}", fault.as_str(), thermal_note(&s)),
            fault_style,
        ),
    ]
}

/// The thermal guard's word for the fault line once the coils are above the warning.
fn thermal_note(s: &RigStatus) -> String {
    if s.thermal_state == 0 {
        String::new()
    } else {
        format!(
            "coils {}   ",
            crate::thermal_text(s.coil_temperature_c, s.thermal_state)
        )
    }
}

/// The titles of the last shock's three charts (base, mass, displacement), or what the
/// trigger waits for.
fn shot_titles(shot: Option<(&Shot, &str)>) -> [String; 3] {
    match shot {
        Some((s, wall)) => [
            format!(
                " last shock t={:.3} s ({wall}), peak {:.2} m/s² ",
                s.onset_t_ns as f64 * 1e-9,
                s.peak_base_mps2
            ),
            format!(
                " {:.2} s to {}, peak {:.2} m/s² ",
                s.duration_s(),
                s.end.as_str(),
                s.peak_mass_mps2
            ),
            format!(" last shock, peak {:.3} mm ", s.peak_disp_m * 1e3),
        ],
        None => [
            " last shock: none yet ".into(),
            format!(
                " triggers on the shock stage: {} s before its onset to its settle (≤ {} s) ",
                crate::trigger::PRE_S,
                crate::trigger::MAX_S
            ),
            String::new(),
        ],
    }
}

/// One strip chart of `env` under `title`.
fn draw_chart(
    f: &mut ratatui::Frame,
    env: &Envelope,
    title: &str,
    color: ratatui::style::Color,
    area: ratatui::layout::Rect,
) {
    use ratatui::style::Style;
    use ratatui::symbols::Marker;
    use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType};

    let pts = env.points();
    let (t0, t1) = env.time_bounds();
    let (lo, hi) = env.bounds();
    let pad = ((hi - lo) * 0.1).max(1e-9);
    let ds = Dataset::default()
        .marker(Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(color))
        .data(&pts);
    let c = Chart::new(vec![ds])
        .block(Block::bordered().title(title.to_owned()))
        .x_axis(
            Axis::default()
                .bounds([t0, t1])
                .labels([format!("{t0:.1}"), format!("{t1:.1}")]),
        )
        .y_axis(
            Axis::default()
                .bounds([lo - pad, hi + pad])
                .labels([format!("{lo:.3}"), format!("{hi:.3}")]),
        );
    f.render_widget(c, area);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_keeps_extremes_of_every_bucket() {
        let mut e = Envelope::new(1.0, 10); // 100 ms buckets
        for i in 0..10_000u64 {
            let t = i * 100_000; // 10 kHz, 1 s
            let v = if i == 1234 {
                99.0
            } else {
                (i as f64 * 0.01).sin()
            };
            e.push(t, v);
        }
        let pts = e.points();
        assert_eq!(pts.len(), 20);
        assert!(
            pts.iter().any(|p| p.1 == 99.0),
            "the spike survives decimation"
        );
        // Older buckets fall out of the window.
        e.push(5_000_000_000, 0.0);
        assert_eq!(e.points().len() / 2, 10);
    }

    #[test]
    fn a_completed_shock_has_its_line_and_its_charts() {
        let mut st = State::new(2.0, 240);
        let mut t = Telemetry::default();
        for (i, stage) in (0..20_000u64).map(|i| {
            let s = match i {
                0..5_000 => Stage::Armed,
                5_000..5_300 => Stage::Shock,
                5_300..12_000 => Stage::Residual,
                _ => Stage::Settled,
            };
            (i, s)
        }) {
            t.seq = i;
            t.t_ns = i * 100_000;
            t.stage = stage as u32;
            t.base_accel_mps2 = if stage == Stage::Shock { 12.5 } else { 0.1 };
            t.rel_disp_m = if stage == Stage::Residual { -3e-4 } else { 0.0 };
            st.telemetry(&t);
        }
        let line = st.completed.take().expect("one window completed");
        assert!(
            line.starts_with("shock window: onset t=0.5000s ("),
            "{line}"
        );
        assert!(line.contains("duration=0.700s end=settled"), "{line}");
        assert!(line.contains("peak_base_mps2=12.500"), "{line}");
        assert!(line.contains("peak_disp_mm=0.3000"), "{line}");
        let v = st.shot.as_ref().unwrap();
        // The envelope spans the window, margin included, and keeps the peak.
        let (t0, t1) = v.base.time_bounds();
        assert!(t0 <= 0.4 && t1 >= 1.2, "{t0} {t1}");
        assert_eq!(v.base.bounds().1, 12.5);
        assert!(shot_titles(Some((&v.shot, &v.wall)))[1].contains("0.70 s to settled"));
    }

    /// The dashboard drawn on a 150×40 terminal: the last shock's charts beside the live ones.
    #[test]
    fn the_dashboard_shows_the_last_shock_beside_the_live_charts() {
        use ratatui::{Terminal, backend::TestBackend};
        let a = MonitorArgs {
            plain: false,
            interval: 1.0,
            duration: None,
            window: 2.0,
        };
        let rig = RigName::new("bench").unwrap();
        let screen = |st: &State| {
            let mut term = Terminal::new(TestBackend::new(150, 40)).unwrap();
            term.draw(|f| draw(f, &rig, &a, st, "q quit")).unwrap();
            let buf = term.backend().buffer().clone();
            (0..buf.area.height)
                .map(|y| {
                    (0..buf.area.width)
                        .map(|x| buf[(x, y)].symbol().to_string())
                        .collect::<String>()
                })
                .collect::<Vec<_>>()
                .join("\n")
        };
        let mut st = State::new(2.0, 240);
        assert!(screen(&st).contains("last shock: none yet"));
        let mut t = Telemetry::default();
        for i in 0..20_000u64 {
            t.t_ns = i * 100_000;
            let shock = (5_000..5_300).contains(&i);
            t.stage = if shock {
                Stage::Shock
            } else if i < 5_000 {
                Stage::Armed
            } else {
                Stage::Settled
            } as u32;
            t.base_accel_mps2 = if shock { 16.1 } else { 0.0 };
            st.telemetry(&t);
        }
        let text = screen(&st);
        if std::env::var_os("MONITOR_SCREEN").is_some() {
            println!("{text}");
        }
        assert!(text.contains("last shock t=0.500 s"), "{text}");
        assert!(text.contains(" UTC), peak 16.10 "), "{text}");
        assert!(text.contains(" 0.03 s to settled, peak 0.00 "), "{text}");
        assert!(
            text.contains("base acceleration [m/s²], last 2 s"),
            "{text}"
        );
    }

    #[test]
    fn the_header_shows_the_coil_temperature_and_the_guard_above_the_warning() {
        let mut st = State::new(2.0, 240);
        let text = |st: &State| {
            header_lines(st, "")
                .iter()
                .map(|l| l.to_string())
                .collect::<Vec<_>>()
        };
        st.telemetry(&Telemetry {
            coil_temperature_c: 71.04,
            ..Telemetry::default()
        });
        st.status = Some(RigStatus {
            coil_temperature_c: 70.9,
            ..RigStatus::default()
        });
        let lines = text(&st);
        assert!(lines[0].contains(" 71.0 °C"), "{lines:?}");
        assert!(!lines[2].contains("°C"), "{lines:?}");
        st.status = Some(RigStatus {
            coil_temperature_c: 97.25,
            thermal_state: 1,
            ..RigStatus::default()
        });
        let lines = text(&st);
        assert!(
            lines[2].contains("coils 97.2 °C (above the warning)"),
            "{lines:?}"
        );
    }

    #[test]
    fn the_wall_clock_is_utc_of_the_onset() {
        let t = std::time::UNIX_EPOCH + Duration::from_secs(86_400 * 3 + 3_723);
        assert_eq!(utc_hms(t, 3.0), "01:02:00 UTC");
    }
}
