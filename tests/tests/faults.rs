//! The fault matrix: every process of a running rig, killed (SIGKILL), terminated
//! (SIGTERM) or stopped for 0.5 s (SIGSTOP, SIGCONT), and whole rigs killed and started
//! again in both orders, over iceoryx2 (plant-sim as the source) and over the serial path
//! (plant-sim as the board, rig-daq, rigd). Checked from the simulator's truth and the
//! processes' own reports:
//!
//! - the coils at the plant reach the safe state (off) within the watchdog time of the
//!   case: plant-sim's 100 ms, the board's 100 ms, or rig-daq's 50 ms when it forwards
//!   rigd's silence (plus 40 ms for a loaded two-core machine);
//! - commands reach the plant again within 1 s of the restart, and every tap that comes
//!   1 s or more after it is damped (ζ 0.09-0.165, twice the passive rig's; 0.142 undisturbed,
//!   0.045 passive); the serial cases that restart rigd run beside two busy loops and must
//!   damp as an undisturbed rig does (ζ 0.13-0.165), and a rigd started fresh beside them
//!   must adopt the true actuation delay;
//! - the recorder that survives records the silence it saw and loses nothing itself;
//! - processes whose peer is gone do not spin: less than 15 % of a core (`IDLE_CPU`);
//! - each fault is in the logs with its cause.
//!
//! Every timing bound is charged to the processes only for the time the machine ran: the
//! harness's freeze witness (`rig_tests::Pause`) sees this VM's CPUs stand still for
//! ~100 ms at times under load, and that part of a pause is the host's. A stall of rigd
//! itself is never hidden by it (`an_injected_rigd_stall_is_charged_to_rigd`).
//!
//! Real time (5 kHz; ζ is 0.142 there as at 10 kHz, 0.117 at 2 kHz), taps every 2 s; every
//! case prints one row of the table in docs/measurements.md.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use rig_tests::{BusyLoops, Pause, Rig, coil_on_at, json_after_ports, time_to_safe_ms, witness};
use serde_json::Value;

/// One rig at a time: each is four to five real-time processes, and a second one on a
/// two-core machine delays a restarted rigd's first command by up to 2 s.
static SLOTS: Mutex<u32> = Mutex::new(0);
const MAX_PARALLEL: u32 = 1;

const RATE: &str = "5000";
const REPEAT_S: &str = "2.0";
/// The fault comes 0.9 s after the first tap: the rig has settled, the coils are held on
/// (stiff) and must drop.
const FAULT_AT_S: f64 = 1.4;
/// Taps at 0.5, 2.5 and 4.5 s: the last one comes over 1 s after every restart.
const DURATION: &str = "5.5";
/// A restarted source's own taps at 0.5 and 2.5 s.
const RESTARTED_DURATION: &str = "3.5";
const OUTAGE: Duration = Duration::from_millis(1000);
const STOP_FOR: Duration = Duration::from_millis(500);
const PLANT_WATCHDOG_MS: f64 = 100.0;
const DAQ_TIMEOUT_MS: f64 = 50.0;
const SLACK_MS: f64 = 40.0;
/// 0.142 undisturbed at 5 kHz; passive, the rig gives 0.045, so twice that still proves the
/// law acts. The lower bound allows for what the default, non-real-time scheduling does on a
/// loaded two-core machine to the cases that run without load of their own: ~1 ms of
/// latency jitter on the serial loop (0.115 seen).
const ZETA_BAND: (f64, f64) = (0.09, 0.165);
/// The serial cases that restart rigd run beside [`BUSY_LOOPS`] busy loops: the rigd that
/// starts (or restarts) there measures its actuation delay from spiked read-backs. The
/// median of recent switches adopted those spikes (0.8-3 ms for 0.4 ms) and the
/// over-prediction damped taps to 0.09-0.119; the floor of them rejects the spikes
/// (`rig_control::delay`, docs/measurements.md *The delay read-back under load*), and these
/// cases must damp as the undisturbed rig does, less the loop's own jitter.
const LOADED_ZETA_BAND: (f64, f64) = (0.13, 0.165);
/// Busy loops beside the loaded cases: one per core of the two-core machine.
const BUSY_LOOPS: usize = 2;
/// A bound on the busy loops of one case (they stop with it, this is the backstop).
const BUSY_AT_MOST: Duration = Duration::from_secs(90);

/// The busy loops of a loaded case, started once the binaries are built (the harness builds
/// them at their first use, which would otherwise run beside the loops and outlast them).
fn busy_loops() -> BusyLoops {
    rig_tests::bin("rigd");
    BusyLoops::start(BUSY_LOOPS, BUSY_AT_MOST)
}

fn mono_ns() -> u64 {
    rig_runtime::mono_ns()
}

struct Slot;
impl Slot {
    fn take() -> Self {
        loop {
            {
                let mut n = SLOTS.lock().unwrap_or_else(|e| e.into_inner());
                if *n < MAX_PARALLEL {
                    *n += 1;
                    return Slot;
                }
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
impl Drop for Slot {
    fn drop(&mut self) {
        *SLOTS.lock().unwrap_or_else(|e| e.into_inner()) -= 1;
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Transport {
    Ipc,
    Serial,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    /// plant-sim over iceoryx2, or plant-sim as the serial board.
    Source,
    Rigd,
    Daq,
    Monitor,
    Recorder,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    Kill,
    Term,
    Stop,
}

/// One running rig and the indices of its processes.
struct Setup {
    rig: Rig,
    transport: Transport,
    plant: usize,
    rigd: usize,
    daq: Option<usize>,
    rec: usize,
    mon: usize,
    recordings: u32,
    /// The rig runs as deployed on a loaded PC ([`Rt::Deployed`]).
    rt: Rt,
}

/// How the rig's loop processes are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rt {
    /// The harness's default: real time off (parallel tests must not starve each other).
    Off,
    /// As on the rig's control PC beside other work: rigd and rig-daq with their real-time
    /// options (`--realtime auto`: SCHED_FIFO, memory locked), the board (plant-sim
    /// `--serial`, hardware of its own in a lab) SCHED_FIFO below them. Without them two
    /// busy loops starve the loop itself: samples stopped for 50 ms again and again
    /// (`samples-stopped`) and the taps went undamped (ζ 0.03-0.06).
    Deployed,
}

fn link(rig: &Rig) -> PathBuf {
    rig.path("board.tty")
}

fn start_plant(rig: &mut Rig, transport: Transport, duration: &str, rt: Rt) -> usize {
    let l = link(rig);
    let mut args = vec![
        "--rate",
        RATE,
        "--pulse",
        "impulse",
        "--onset",
        "0.5",
        "--repeat",
        REPEAT_S,
        "--duration",
        duration,
        "--json",
    ];
    if transport == Transport::Serial {
        args.extend_from_slice(&["--serial", "--link", l.to_str().unwrap()]);
    }
    if rt == Rt::Deployed {
        args.extend_from_slice(&["--fifo-priority", "40", "--mlockall"]);
    }
    let _ = std::fs::remove_file(&l);
    let i = rig.plant(&args);
    if transport == Transport::Serial {
        rig.wait_for_link(&l);
    }
    i
}

fn start_daq(rig: &mut Rig, rt: Rt) -> usize {
    let name = rig.name.clone();
    let l = link(rig);
    let mut args = vec!["--rig", &name, "--port", l.to_str().unwrap(), "--json"];
    if rt == Rt::Deployed {
        args.extend_from_slice(&["--realtime", "auto"]);
    }
    rig.spawn("rig-daq", "rig-daq", &args, &[])
}

fn start_rigd(rig: &mut Rig, env: &[(&str, &str)], rt: Rt) -> usize {
    let mut args = vec!["--arm", "--mode", "residual"];
    if rt == Rt::Deployed {
        args.extend_from_slice(&["--realtime", "auto"]);
    }
    rig.rigd_env(&args, env)
}

fn start_monitor(rig: &mut Rig) -> usize {
    let name = rig.name.clone();
    rig.spawn(
        "monitor",
        "rigctl",
        &["monitor", "--rig", &name, "--plain", "--interval", "0.5"],
        &[],
    )
}

impl Setup {
    fn start(test: &str, transport: Transport, rt: Rt) -> Self {
        Self::start_env(test, transport, &[], rt)
    }

    /// With environment variables for the first rigd (its test hooks).
    fn start_env(test: &str, transport: Transport, rigd_env: &[(&str, &str)], rt: Rt) -> Self {
        let mut rig = Rig::new(test);
        let rigd = start_rigd(&mut rig, rigd_env, rt);
        let rec = rig.start_recorder("rec0.mcap", &[]);
        let mon = start_monitor(&mut rig);
        let plant = start_plant(&mut rig, transport, DURATION, rt);
        let daq = (transport == Transport::Serial).then(|| start_daq(&mut rig, rt));
        Self {
            rig,
            transport,
            plant,
            rigd,
            daq,
            rec,
            mon,
            recordings: 1,
            rt,
        }
    }

    fn index(&self, t: Target) -> usize {
        match t {
            Target::Source => self.plant,
            Target::Rigd => self.rigd,
            Target::Daq => self.daq.expect("serial rig"),
            Target::Monitor => self.mon,
            Target::Recorder => self.rec,
        }
    }

    fn restart(&mut self, t: Target) {
        match t {
            Target::Source => {
                self.plant = start_plant(&mut self.rig, self.transport, RESTARTED_DURATION, self.rt)
            }
            Target::Rigd => self.rigd = start_rigd(&mut self.rig, &[], self.rt),
            Target::Daq => self.daq = Some(start_daq(&mut self.rig, self.rt)),
            Target::Monitor => self.mon = start_monitor(&mut self.rig),
            Target::Recorder => {
                let f = format!("rec{}.mcap", self.recordings);
                self.recordings += 1;
                self.rec = self.rig.start_recorder(&f, &[]);
            }
        }
    }

    fn signal(&mut self, t: Target, sig: i32) {
        let i = self.index(t);
        self.rig.proc(i).signal(sig);
    }

    fn pid(&mut self, t: Target) -> i32 {
        let i = self.index(t);
        self.rig.proc(i).pid()
    }

    /// The plant's summary (after the serial board's port lines).
    fn plant_json(&mut self) -> Value {
        let i = self.plant;
        let st = self.rig.wait(i, Duration::from_secs(60));
        assert!(st.success(), "plant failed: {}", self.rig.logs());
        json_after_ports(&self.rig.proc(i).stdout_text())
    }

    /// Stops the recorder (SIGINT: it finishes its file) and returns its summary.
    fn recorder_json(&mut self) -> Value {
        let i = self.rec;
        self.rig.proc(i).signal(libc::SIGINT);
        let st = self.rig.wait(i, Duration::from_secs(20));
        assert!(st.success(), "recorder failed: {}", self.rig.logs());
        self.rig.proc(i).json()
    }

    fn stderr(&mut self, i: usize) -> String {
        self.rig.proc(i).stderr_text()
    }
}

/// CPU time of each thread of a process, s, by "name/tid" ([`rig_tests::thread_cpu`]).
fn thread_cpu_s(pid: i32) -> Vec<(String, f64)> {
    rig_tests::thread_cpu(pid)
        .into_iter()
        .map(|t| (format!("{}/{}", t.comm, t.tid), t.ns as f64 / 1e9))
        .collect()
}

/// One process's share of a core over a window, with its busiest threads (for the
/// failure message: which part of the process it was).
struct CpuShare {
    name: &'static str,
    share: f64,
    threads: String,
}

/// Shares of a core the processes used over `d`.
fn cpu_over(pids: &[(&'static str, i32)], d: Duration) -> Vec<CpuShare> {
    let before: Vec<_> = pids.iter().map(|p| thread_cpu_s(p.1)).collect();
    std::thread::sleep(d);
    pids.iter()
        .zip(before)
        .map(|(p, b)| {
            let mut used: Vec<(String, f64)> = thread_cpu_s(p.1)
                .into_iter()
                .map(|(t, after)| {
                    let was = b.iter().find(|(u, _)| *u == t).map_or(0.0, |x| x.1);
                    (t, (after - was) / d.as_secs_f64())
                })
                .collect();
            used.sort_by(|x, y| y.1.total_cmp(&x.1));
            let threads = used
                .iter()
                .take(4)
                .map(|(t, c)| format!("{t} {:.1} %", c * 100.0))
                .collect::<Vec<_>>()
                .join(", ");
            CpuShare {
                name: p.0,
                share: used.iter().map(|x| x.1).sum(),
                threads,
            }
        })
        .collect()
}

/// The first command at the plant at or after `t`, ms after `t`.
fn commands_again_ms(plant: &Value, after: u64) -> Option<f64> {
    if let Some(first) = plant["first_command_mono_ns"].as_u64()
        && first >= after
    {
        return Some((first - after) as f64 / 1e6);
    }
    plant["command_gaps_mono_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g[1].as_u64().unwrap())
        .find(|&b| b >= after)
        .map(|b| (b - after) as f64 / 1e6)
}

/// How long a tap's decay takes to fall below the 5 % the decrement uses: ln 20 / (ζ ω) at
/// ζ 0.09 and the nylon rig's 12.75 Hz is 0.42 s; a freeze inside it leaves the coils as the
/// watchdog put them (off, the soft rig) for its length, and the ζ measured is then the
/// machine's as much as the law's.
const DECAY_WINDOW_NS: u64 = 450_000_000;
/// A freeze this long inside a decay excuses its tap (a few ms change ζ by less than the band
/// allows).
const EXCUSING_FREEZE_MS: f64 = 10.0;

/// The taps that began at least 1 s after `t`: ζ of each, and the taps not judged because the
/// machine stood still during their decay (onset s, frozen ms).
struct Taps {
    zetas: Vec<f64>,
    excused: Vec<(f64, f64)>,
}

impl Taps {
    /// "0.141 0.139", with the excused taps after it.
    fn describe(&self) -> String {
        let mut s: Vec<String> = self.zetas.iter().map(|z| format!("{z:.3}")).collect();
        s.extend(
            self.excused
                .iter()
                .map(|(t, ms)| format!("(tap at {t:.1} s: machine froze {ms:.0} ms)")),
        );
        s.join(" ")
    }
}

fn zetas_after(plant: &Value, t: u64) -> Taps {
    let mut taps = Taps {
        zetas: Vec::new(),
        excused: Vec::new(),
    };
    for p in plant["pulses"].as_array().unwrap() {
        let Some(onset) = p["onset_mono_ns"]
            .as_u64()
            .filter(|&o| o >= t + 1_000_000_000)
        else {
            continue;
        };
        let decay = Pause::between(onset, onset + DECAY_WINDOW_NS);
        if decay.frozen_ms >= EXCUSING_FREEZE_MS {
            taps.excused
                .push((p["onset_s"].as_f64().unwrap_or(0.0), decay.frozen_ms));
        } else {
            taps.zetas.push(p["zeta_eq"].as_f64().unwrap_or(0.0));
        }
    }
    taps
}

fn check_zetas(label: &str, taps: &Taps, rig: &Rig, band: (f64, f64)) {
    let z = &taps.zetas;
    if z.is_empty() && !taps.excused.is_empty() {
        // Every tap after the restart met a freeze of the machine: nothing to judge the law
        // by, and nothing to charge it with.
        eprintln!(
            "{label}: ζ not judged: the machine stood still during every tap's decay {:?}",
            taps.excused
        );
        return;
    }
    assert!(
        !z.is_empty(),
        "{label}: no tap after the restart\n{}",
        rig.logs()
    );
    for &v in z {
        assert!(
            (band.0..=band.1).contains(&v),
            "{label}: ζ {v:.3} outside {band:?} after the restart: {z:?}\n{}",
            rig.logs()
        );
    }
}

/// What a process whose peer is gone may use of a core. It guards against spinning (a busy
/// wait is ~100 %, a 1 kHz poll ~10-30 %), not a speed figure: alone on an idle machine
/// rigd uses ~2 % (control and server threads ~0.8 % each), the recorder ~0.2 % (its
/// reader backs off to 5 ms); in this matrix on a loaded 2-vCPU VM, with the other
/// processes of the rig running and a recorder still taking plant-sim's 5 kHz truth, 5-9 %
/// were measured, and the limit was 5 % before that was seen.
const IDLE_CPU: f64 = 0.15;

fn check_cpu(label: &str, cpu: &[CpuShare], rig: &Rig) {
    for c in cpu {
        assert!(
            c.share < IDLE_CPU,
            "{label}: {} used {:.1} % of a core while its peer was gone ({})\n{}",
            c.name,
            c.share * 100.0,
            c.threads,
            rig.logs()
        );
    }
}

/// The pauses of the commands at the plant (it lists those over 20 ms) charged to the
/// processes beyond `limit_ms`, after the machine's freezes inside each are subtracted.
fn charged_command_pauses(plant: &Value, limit_ms: f64) -> Vec<Pause> {
    plant["command_gaps_mono_ns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| Pause::between(g[0].as_u64().unwrap(), g[1].as_u64().unwrap()))
        .filter(|p| p.share_ms() >= limit_ms)
        .collect()
}

/// Sleeps until `at` after `t0`.
fn sleep_until(t0: Instant, at: Duration) {
    if let Some(d) = at.checked_sub(t0.elapsed()) {
        std::thread::sleep(d);
    }
}

/// One process × one action. Prints its row of docs/measurements.md's table.
fn case(transport: Transport, target: Target, action: Action) {
    let _slot = Slot::take();
    // A rigd that starts again on the serial path does so beside CPU hogs.
    let loaded = transport == Transport::Serial && target == Target::Rigd;
    let _load = loaded.then(busy_loops);
    let label = format!(
        "{transport:?} {target:?} {action:?}{}",
        if loaded { " (2 busy loops)" } else { "" }
    );
    let rt = if loaded { Rt::Deployed } else { Rt::Off };
    let mut s = Setup::start(
        &format!("f{transport:?}{target:?}{action:?}"),
        transport,
        rt,
    );
    let t0 = Instant::now();
    sleep_until(t0, Duration::from_secs_f64(FAULT_AT_S));

    // Processes whose peer is about to disappear, and whose CPU is watched meanwhile
    // (plant-sim keeps simulating and the recorder keeps recording it while only rigd is
    // gone: that is their work, not a spin on a dead peer).
    let mut watched: Vec<(&'static str, i32)> = Vec::new();
    match target {
        Target::Source | Target::Daq => {
            watched.push(("rigd", s.pid(Target::Rigd)));
            watched.push(("recorder", s.pid(Target::Recorder)));
            watched.push(("monitor", s.pid(Target::Monitor)));
            if transport == Transport::Serial && target == Target::Source {
                watched.push(("rig-daq", s.pid(Target::Daq)));
            }
        }
        Target::Rigd => watched.push(("monitor", s.pid(Target::Monitor))),
        Target::Monitor | Target::Recorder => {}
    }

    let t_fault = mono_ns();
    let sig = match action {
        Action::Kill => libc::SIGKILL,
        Action::Term => libc::SIGTERM,
        Action::Stop => libc::SIGSTOP,
    };
    s.signal(target, sig);
    let cpu;
    let t_back;
    if action == Action::Stop {
        std::thread::sleep(Duration::from_millis(50));
        cpu = cpu_over(&watched, STOP_FOR - Duration::from_millis(100));
        sleep_until(t0, Duration::from_secs_f64(FAULT_AT_S) + STOP_FOR);
        t_back = mono_ns();
        s.signal(target, libc::SIGCONT);
    } else {
        let i = s.index(target);
        let st = s.rig.wait(i, Duration::from_secs(10));
        if action == Action::Term {
            assert!(
                st.success() || st.code().is_some(),
                "{label}: SIGTERM did not end it cleanly: {st:?}\n{}",
                s.rig.logs()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
        cpu = cpu_over(&watched, OUTAGE - Duration::from_millis(200));
        sleep_until(t0, Duration::from_secs_f64(FAULT_AT_S) + OUTAGE);
        t_back = mono_ns();
        s.restart(target);
    }
    check_cpu(&label, &cpu, &s.rig);

    let plant = s.plant_json();
    let rec = Some(s.recorder_json());
    if target == Target::Recorder && action == Action::Kill {
        // What the killed recorder wrote is still there: all but its last chunk (1 MiB,
        // ~0.2 s at 5 kHz); the fault came 1.4 s after the plant started (7000 samples).
        let file = s.rig.path("rec0.mcap");
        let dir = s.rig.path("rec0-csv");
        let out = rig_tests::run_bin(
            "rigctl",
            &[
                "export",
                file.to_str().unwrap(),
                "--csv",
                dir.to_str().unwrap(),
            ],
        );
        assert!(out.status.success(), "{label}: {:?}", rig_tests::text(&out));
        let rows = std::fs::read_to_string(dir.join("accel.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        assert!(
            rows > 5000,
            "{label}: only {rows} samples in the killed recorder's file"
        );
    }
    if target == Target::Monitor && action != Action::Stop {
        let i = s.mon;
        assert!(
            s.rig.proc(i).stdout_text().contains("Hz"),
            "{label}: the restarted monitor shows nothing"
        );
    }
    let plant_survived = target != Target::Source || action == Action::Stop;

    // Safe state at the plant.
    let observers = matches!(target, Target::Monitor | Target::Recorder);
    let (safe_ms, bound_ms) = if plant_survived && target != Target::Source && !observers {
        assert!(
            coil_on_at(&plant, t_fault),
            "{label}: the coils were already off at the fault (the case measures nothing)"
        );
        let bound = match (transport, target) {
            (Transport::Ipc, _) => PLANT_WATCHDOG_MS,
            (Transport::Serial, Target::Rigd) => DAQ_TIMEOUT_MS,
            (Transport::Serial, _) => PLANT_WATCHDOG_MS,
        };
        (time_to_safe_ms(&plant, t_fault), bound)
    } else {
        (None, f64::INFINITY)
    };
    if bound_ms.is_finite() {
        let ms = safe_ms
            .unwrap_or_else(|| panic!("{label}: the coils never went safe\n{}", s.rig.logs()));
        let took = Pause::between(t_fault, t_fault + (ms * 1e6) as u64);
        assert!(
            took.share_ms() <= bound_ms + SLACK_MS,
            "{label}: safe state after {took}; watchdog {bound_ms} ms\n{}",
            s.rig.logs()
        );
    }

    // Control again.
    let again_ms = if observers {
        // Observers must not disturb the loop: no pause of the commands that would come
        // near the plant's watchdog.
        let charged = charged_command_pauses(&plant, PLANT_WATCHDOG_MS / 2.0);
        assert!(
            charged.is_empty(),
            "{label}: the commands paused for {}\n{}",
            charged[0],
            s.rig.logs()
        );
        None
    } else {
        let ms = commands_again_ms(&plant, t_back)
            .unwrap_or_else(|| panic!("{label}: no command after the restart\n{}", s.rig.logs()));
        let took = Pause::between(t_back, t_back + (ms * 1e6) as u64);
        assert!(
            took.share_ms() <= 1000.0,
            "{label}: commands again only after {took}\n{}",
            s.rig.logs()
        );
        Some(ms)
    };
    // (For the observers too: a process starting on two cores delays the real-time loop of
    // a default, non-real-time rigd for a moment — one tap at 0.107 — which is the control
    // thread's real-time scheduling (`timing.realtime`), not a fault of the loop.)
    let zetas = zetas_after(&plant, t_back);
    let band = if loaded { LOADED_ZETA_BAND } else { ZETA_BAND };
    check_zetas(&label, &zetas, &s.rig, band);
    let delays = delays_in_use(&s.rig);

    // The surviving recorder saw the silence and lost nothing itself.
    let mut silence = String::from("-");
    if let Some(r) = &rec {
        assert_eq!(
            r["recorder_gaps"].as_u64(),
            Some(0),
            "{label}: the recorder lost messages: {r}"
        );
        if !observers {
            let sil: Vec<&Value> = r["silences"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|x| x["stream"] == "telemetry")
                .filter(|x| {
                    let (a, b) = (
                        x["from_mono_ns"].as_u64().unwrap(),
                        x["to_mono_ns"].as_u64().unwrap(),
                    );
                    a <= t_fault + 100_000_000 && b >= t_back
                })
                .collect();
            assert!(
                !sil.is_empty(),
                "{label}: the recorder did not record the telemetry silence: {}",
                r["silences"]
            );
            silence = format!("{:.0} ms", sil[0]["ms"].as_f64().unwrap());
        }
    }

    // Each fault in the logs with its cause.
    let rigd_log = s.stderr(s.rigd);
    let expect: &[&str] = match (transport, target, action) {
        (_, Target::Source, Action::Kill | Action::Term) => &["source restarted"],
        (Transport::Ipc, Target::Source, Action::Stop) => &["samples-stopped: no sample for"],
        (_, Target::Rigd, Action::Stop) => &["control thread stalled for"],
        (_, Target::Daq, _) => &["samples-stopped: no sample for"],
        _ => &[],
    };
    for e in expect {
        assert!(
            rigd_log.contains(e),
            "{label}: rigd did not log {e:?}:\n{rigd_log}"
        );
    }
    if transport == Transport::Serial && target == Target::Rigd {
        let d = s.daq.unwrap();
        let daq_log = s.stderr(d);
        for e in ["no command from rigd", "rigd's commands are back"] {
            assert!(
                daq_log.contains(e),
                "{label}: rig-daq did not log {e:?}:\n{daq_log}"
            );
        }
    }

    let cpu_text: Vec<String> = cpu
        .iter()
        .map(|c| format!("{} {:.1} %", c.name, c.share * 100.0))
        .collect();
    eprintln!(
        "FAULT-ROW | {transport:?}{} | {target:?} | {action:?} | {} | {} | {} | {silence} | {} | {delays}",
        if loaded { " + 2 busy loops" } else { "" },
        safe_ms.map_or("-".into(), |v| format!("{v:.0} ms")),
        again_ms.map_or("-".into(), |v| format!("{v:.0} ms")),
        zetas.describe(),
        if cpu_text.is_empty() {
            "-".into()
        } else {
            cpu_text.join(", ")
        },
    );
}

/// Every process of the rig killed at once, then started again in `controller_first` order
/// (rigd, then the source) or the other: no manual cleanup in between.
fn restart_order(transport: Transport, controller_first: bool) {
    let _slot = Slot::take();
    let loaded = transport == Transport::Serial;
    let _load = loaded.then(busy_loops);
    let label = format!(
        "{transport:?}{} kill all, restart {}",
        if loaded { " (2 busy loops)" } else { "" },
        if controller_first {
            "rigd first"
        } else {
            "source first"
        }
    );
    let rt = if loaded { Rt::Deployed } else { Rt::Off };
    let mut s = Setup::start(&format!("o{transport:?}{controller_first}"), transport, rt);
    let t0 = Instant::now();
    sleep_until(t0, Duration::from_secs_f64(FAULT_AT_S));
    for t in [
        Target::Rigd,
        Target::Source,
        Target::Recorder,
        Target::Monitor,
    ] {
        s.signal(t, libc::SIGKILL);
    }
    if transport == Transport::Serial {
        s.signal(Target::Daq, libc::SIGKILL);
    }
    for i in [s.plant, s.rigd, s.rec, s.mon].into_iter().chain(s.daq) {
        s.rig.wait(i, Duration::from_secs(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    let t_back = mono_ns();
    if controller_first {
        s.restart(Target::Rigd);
        s.restart(Target::Recorder);
        s.restart(Target::Source);
        if transport == Transport::Serial {
            s.restart(Target::Daq);
        }
    } else {
        s.restart(Target::Source);
        if transport == Transport::Serial {
            s.restart(Target::Daq);
        }
        s.restart(Target::Recorder);
        std::thread::sleep(Duration::from_millis(300));
        s.restart(Target::Rigd);
    }
    let plant = s.plant_json();
    let rec = s.recorder_json();
    let again = commands_again_ms(&plant, t_back)
        .unwrap_or_else(|| panic!("{label}: no command after the restart\n{}", s.rig.logs()));
    let took = Pause::between(t_back, t_back + (again * 1e6) as u64);
    assert!(
        took.share_ms() <= 1000.0,
        "{label}: commands again only after {took}\n{}",
        s.rig.logs()
    );
    let zetas = zetas_after(&plant, t_back);
    let band = if loaded { LOADED_ZETA_BAND } else { ZETA_BAND };
    check_zetas(&label, &zetas, &s.rig, band);
    let delays = delays_in_use(&s.rig);
    assert_eq!(rec["recorder_gaps"].as_u64(), Some(0), "{label}: {rec}");
    assert!(
        rec["streams"]["telemetry"]["messages"]
            .as_u64()
            .unwrap_or(0)
            > 1000,
        "{label}: the restarted recorder got no telemetry: {rec}"
    );
    eprintln!(
        "FAULT-ROW | {transport:?}{} | all | kill, restart {} | - | {again:.0} ms | {} | - | - | {delays}",
        if loaded { " + 2 busy loops" } else { "" },
        if controller_first {
            "rigd first"
        } else {
            "source first"
        },
        zetas.describe()
    );
}

/// Freezes of at least this long inside a failed case make it inconclusive: the case's own
/// bounds are charged after the freezes, but a freeze can also change what the case sees
/// (coils already made safe by the watchdog at the moment of the fault, a recorder stopped
/// between a jump of the telemetry and the event that explains it).
const INCONCLUSIVE_FREEZE_MS: f64 = 30.0;

/// A case, repeated (at most twice) when it failed while the machine froze. A failure
/// without a freeze is a failure at once, and so is the third.
fn case_repeated(transport: Transport, target: Target, action: Action) {
    repeated(&format!("{transport:?} {target:?} {action:?}"), || {
        case(transport, target, action)
    });
}

/// `run` under the rule of [`case_repeated`].
fn repeated(label: &str, run: impl Fn() + std::panic::RefUnwindSafe) {
    for attempt in 0..3 {
        let from = rig_runtime::mono_ns();
        let result = std::panic::catch_unwind(&run);
        let Err(panic) = result else {
            return;
        };
        let to = rig_runtime::mono_ns();
        witness().catch_up(to, Duration::from_secs(2));
        let frozen = witness().summary(from, to);
        if attempt == 2 || frozen.max_ms < INCONCLUSIVE_FREEZE_MS {
            std::panic::resume_unwind(panic);
        }
        eprintln!(
            "{label}: failed while the machine stood still ({}): repeating",
            frozen.describe()
        );
    }
}

macro_rules! cases {
    ($($name:ident: $tr:ident $tg:ident $ac:ident;)*) => {$(
        #[test]
        fn $name() {
            case_repeated(Transport::$tr, Target::$tg, Action::$ac);
        }
    )*};
}

cases! {
    ipc_source_kill: Ipc Source Kill;
    ipc_source_term: Ipc Source Term;
    ipc_source_stop: Ipc Source Stop;
    ipc_rigd_kill: Ipc Rigd Kill;
    ipc_rigd_term: Ipc Rigd Term;
    ipc_rigd_stop: Ipc Rigd Stop;
    ipc_monitor_kill: Ipc Monitor Kill;
    ipc_monitor_term: Ipc Monitor Term;
    ipc_monitor_stop: Ipc Monitor Stop;
    ipc_recorder_kill: Ipc Recorder Kill;
    ipc_recorder_stop: Ipc Recorder Stop;
    serial_board_kill: Serial Source Kill;
    serial_board_stop: Serial Source Stop;
    serial_rigd_kill: Serial Rigd Kill;
    serial_rigd_term: Serial Rigd Term;
    serial_rigd_stop: Serial Rigd Stop;
    serial_daq_kill: Serial Daq Kill;
    serial_daq_term: Serial Daq Term;
    serial_daq_stop: Serial Daq Stop;
}

#[test]
fn ipc_kill_all_restart_rigd_first() {
    restart_order(Transport::Ipc, true);
}

#[test]
fn ipc_kill_all_restart_source_first() {
    restart_order(Transport::Ipc, false);
}

#[test]
fn serial_kill_all_restart_rigd_first() {
    repeated("serial kill all, restart rigd first", || {
        restart_order(Transport::Serial, true)
    });
}

#[test]
fn serial_kill_all_restart_source_first() {
    repeated("serial kill all, restart source first", || {
        restart_order(Transport::Serial, false)
    });
}

/// rigd's actuation delay in use and measured, for a case's row ("in use 0.40 ms, measured
/// 0.40 ms").
fn delays_in_use(rig: &Rig) -> String {
    let st = rig.status_json();
    format!(
        "delay in use {:.2} ms, measured {:.2} ms",
        st["actuation_delay_s"].as_f64().unwrap_or(f64::NAN) * 1e3,
        st["measured_delay_s"].as_f64().unwrap_or(f64::NAN) * 1e3
    )
}

/// The actuation delay of this serial rig as rigd measures it undisturbed (0.40 ms, every
/// look of an unloaded run): plant-sim's own delay is 0 and its coil reaches half current
/// 0.09 ms after a command, which the lock-step path measures as one sample (0.2 ms at
/// 5 kHz); the board adds one: a command that answers sample n arrives after the board
/// sent it and is applied from sample n+1, so the read-back shows it from n+2.
const SERIAL_TRUE_DELAY_S: f64 = 0.4e-3;
/// The error of the delay in use this test allows: a sixth of the nylon rig's App. D limit.
const DELAY_ERROR_S: f64 = 0.3e-3;
/// Taps at 0.5, 2.5, 4.5 and 6.5 s.
const LOADED_START_DURATION: &str = "7.5";

/// A rigd started fresh (no snapshot: the rig's state directory is new) beside two busy
/// loops on the serial path measures its actuation delay from read-backs that the load
/// spikes, and from the fifth switch on the delay in use is the true one within 0.3 ms.
#[test]
fn serial_rigd_started_under_load_adopts_the_true_delay() {
    repeated("serial rigd started under load", started_under_load);
}

fn started_under_load() {
    let _slot = Slot::take();
    let _load = busy_loops();
    let mut rig = Rig::new("fstartloaded");
    assert!(!rig.path("state").exists(), "a fresh state directory");
    start_rigd(&mut rig, &[], Rt::Deployed);
    let plant = start_plant(
        &mut rig,
        Transport::Serial,
        LOADED_START_DURATION,
        Rt::Deployed,
    );
    start_daq(&mut rig, Rt::Deployed);
    // rigd's status while the taps come: the switches so far, the delay in use, measured.
    let mut seen: Vec<(u64, f64, f64)> = Vec::new();
    while rig.proc(plant).is_running() {
        let st = rig.status_json();
        if let (Some(n), Some(u), Some(m)) = (
            st["switch_count"].as_u64(),
            st["actuation_delay_s"].as_f64(),
            st["measured_delay_s"].as_f64(),
        ) {
            seen.push((n, u, m));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let st = rig.wait(plant, Duration::from_secs(60));
    assert!(st.success(), "plant failed: {}", rig.logs());
    let j = json_after_ports(&rig.proc(plant).stdout_text());
    let taps = zetas_after(&j, 0);
    let after_5: Vec<_> = seen.iter().filter(|s| s.0 >= 5).collect();
    let in_use: Vec<f64> = after_5.iter().map(|s| s.1 * 1e3).collect();
    let lo = in_use.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = in_use.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let last = seen.last().copied().unwrap_or_default();
    eprintln!(
        "serial rigd started beside {BUSY_LOOPS} busy loops: {} switches; delay in use from \
         the 5th switch on {lo:.2}-{hi:.2} ms over {} looks (true {:.2} ms), at the end {:.2} \
         ms, measured {:.2} ms; ζ of the taps {}",
        last.0,
        after_5.len(),
        SERIAL_TRUE_DELAY_S * 1e3,
        last.1 * 1e3,
        last.2 * 1e3,
        taps.describe()
    );
    assert!(
        after_5.len() >= 10,
        "too few looks after the 5th switch: {seen:?}\n{}",
        rig.logs()
    );
    for &&(n, u, m) in &after_5 {
        assert!(
            (u - SERIAL_TRUE_DELAY_S).abs() <= DELAY_ERROR_S,
            "after {n} switches the delay in use is {:.2} ms (measured {:.2} ms), true {:.2} \
             ms\n{}",
            u * 1e3,
            m * 1e3,
            SERIAL_TRUE_DELAY_S * 1e3,
            rig.logs()
        );
    }
}

/// The witness hides no stall of rigd's own: its control thread held 300 ms at one sample
/// (`RIGD_TEST_STALL_AT_SEQ`) with the witness running is charged to the processes, and the
/// observers' bound of the matrix fails on it, whatever the machine did meanwhile (a freeze
/// of ~100 ms inside it leaves 200 ms charged). rigd's log blames its control thread.
#[test]
fn an_injected_rigd_stall_is_charged_to_rigd() {
    let _slot = Slot::take();
    const STALL_MS: f64 = 300.0;
    // 1.2 s into the plant's run at 5 kHz: after the first tap has been damped.
    let hook = format!("6000:{STALL_MS}");
    let mut s = Setup::start_env(
        "fstall",
        Transport::Ipc,
        &[("RIGD_TEST_STALL_AT_SEQ", &hook)],
        Rt::Off,
    );
    let plant = s.plant_json();
    let charged = charged_command_pauses(&plant, PLANT_WATCHDOG_MS / 2.0);
    assert_eq!(
        charged.len(),
        1,
        "the stall is one charged pause: {charged:?}\n{}",
        s.rig.logs()
    );
    let p = charged[0];
    assert!(
        p.ms >= STALL_MS && p.share_ms() >= STALL_MS - 120.0,
        "the stall of {STALL_MS} ms charged as {p}"
    );
    let log = s.stderr(s.rigd);
    assert!(log.contains("control thread stalled for"), "{log}");
    eprintln!(
        "injected stall: commands paused {p}; witness: {}",
        witness().how()
    );
}
