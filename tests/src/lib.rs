//! Harness of the end-to-end tests: builds and finds the real binaries, gives every test its
//! own rig name (hence its own iceoryx2 prefix), stops every process it started (also when
//! the test fails) and removes the rig's shared memory afterwards.

pub mod ros2;

use rig_runtime::freeze::{Witness, WitnessOptions};

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The directory holding the binaries of the profile these tests were built with.
fn bin_dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        if let Ok(d) = std::env::var("RIG_BIN_DIR") {
            return PathBuf::from(d);
        }
        // target/<profile>/deps/<test-binary> (tests) or target/<profile>/<binary> → target/<profile>
        let exe = std::env::current_exe().expect("test executable path");
        let mut profile_dir = exe.parent().expect("executable directory").to_path_buf();
        if profile_dir.file_name().is_some_and(|n| n == "deps") {
            profile_dir.pop();
        }
        let profile = profile_dir
            .file_name()
            .and_then(|p| p.to_str())
            .unwrap_or("debug")
            .to_owned();
        let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
        // Make sure the binaries exist and are current: cargo only builds a package's own
        // binaries for its integration tests, and these come from five other packages.
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "--bins",
            "-p",
            "rig-daemon",
            "-p",
            "plant-sim",
            "-p",
            "rig-client",
            "-p",
            "rig-demo",
            "-p",
            "rig-bridge",
            // rigd's injected faults (`RIGD_TEST_*`), which a user's build does not read.
            "--features",
            "rig-daemon/test-hooks",
        ])
        .arg("--target-dir")
        .arg(&target_dir)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
        if profile == "release" {
            cmd.arg("--release");
        } else if profile != "debug" {
            cmd.args(["--profile", &profile]);
        }
        let out = cmd.output().expect("run cargo build for the binaries");
        assert!(
            out.status.success(),
            "building the binaries failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        profile_dir
    })
}

/// The test binary's freeze witness (`rig_runtime::freeze`), started with the first rig:
/// every timing bound of the end-to-end tests subtracts the time the machine stood still.
pub fn witness() -> &'static Witness {
    static W: OnceLock<Witness> = OnceLock::new();
    W.get_or_init(|| {
        let w = Witness::start(WitnessOptions::default()).expect("start the freeze witness");
        eprintln!("freeze witness: {}", w.how());
        w
    })
}

/// A pause a test measured on CLOCK_MONOTONIC, and how much of it the freeze witness saw the
/// machine (any of its CPUs) stand still: the rest is the processes' share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pause {
    pub from_ns: u64,
    pub to_ns: u64,
    pub ms: f64,
    /// The part of it during which a CPU of the machine stood still, ms.
    pub frozen_ms: f64,
}

impl Pause {
    /// Measures `[from_ns, to_ns]` against the witness (waiting until it has looked past
    /// `to_ns`: a freeze it has not seen yet is the process's).
    pub fn between(from_ns: u64, to_ns: u64) -> Self {
        let w = witness();
        w.catch_up(to_ns, Duration::from_secs(2));
        let to_ns = to_ns.max(from_ns);
        Self {
            from_ns,
            to_ns,
            ms: (to_ns - from_ns) as f64 * 1e-6,
            frozen_ms: w.frozen_ns(from_ns, to_ns) as f64 * 1e-6,
        }
    }

    /// What is charged to the processes: the pause less the machine's freezes inside it.
    pub fn share_ms(&self) -> f64 {
        self.ms - self.frozen_ms
    }
}

impl std::fmt::Display for Pause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.frozen_ms > 0.0 {
            write!(
                f,
                "{:.1} ms, of which {:.1} ms the machine stood still ({}): the processes' share \
                 {:.1} ms",
                self.ms,
                self.frozen_ms,
                witness().summary(self.from_ns, self.to_ns).describe(),
                self.share_ms()
            )
        } else {
            write!(
                f,
                "{:.1} ms (the freeze witness saw the machine run throughout)",
                self.ms
            )
        }
    }
}

/// The freezes the witness saw from `from_ns` until now, in words (for failure messages
/// and the tests' reports).
pub fn freezes_since(from_ns: u64) -> String {
    let w = witness();
    let now = rig_runtime::mono_ns();
    format!(
        "{} in the last {:.1} s (witness: {})",
        w.summary(from_ns.max(w.started_ns()), now).describe(),
        (now - from_ns.min(now)) as f64 * 1e-9,
        w.how()
    )
}

/// Busy loops beside a rig: CPU load the test itself makes, the way another job on the
/// machine would (normal scheduling, like the rig's processes in these tests). Threads of the
/// test process, so they cannot outlive it; each stops when the guard is dropped (the end of
/// the case, or its panic unwinding) or after `at_most`, whichever comes first.
pub struct BusyLoops {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<u64>>,
}

impl BusyLoops {
    pub fn start(n: usize, at_most: Duration) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..n)
            .map(|i| {
                let stop = stop.clone();
                std::thread::Builder::new()
                    .name(format!("busy-{i}"))
                    .spawn(move || {
                        let start = Instant::now();
                        let mut x = 0u64;
                        while !stop.load(Ordering::Relaxed) && start.elapsed() < at_most {
                            for _ in 0..10_000 {
                                x = std::hint::black_box(
                                    x.wrapping_mul(6364136223846793005).wrapping_add(1),
                                );
                            }
                        }
                        x
                    })
                    .expect("start a busy loop")
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for BusyLoops {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Path of one of the project's binaries (rigd, rig-daq, plant-sim, rigctl, rig-demo).
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(p.exists(), "binary {} not found", p.display());
    p
}

/// A process started by a test. Killed when dropped.
pub struct Proc {
    pub name: String,
    child: Option<Child>,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
    status: Option<ExitStatus>,
}

impl Proc {
    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    pub fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // SAFETY: kill on our own child's pid.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
        }
    }

    /// Waits for the process to end, at most `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        if let Some(s) = self.status {
            return Some(s);
        }
        let start = Instant::now();
        let child = self.child.as_mut()?;
        loop {
            if let Ok(Some(s)) = child.try_wait() {
                self.status = Some(s);
                return Some(s);
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    pub fn is_running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        }
    }

    pub fn stdout_text(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    pub fn stderr_text(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// The process's stdout as JSON (plant-sim --json, rigctl --json).
    pub fn json(&self) -> serde_json::Value {
        let text = self.stdout_text();
        serde_json::from_str(&text).unwrap_or_else(|e| {
            panic!(
                "{}: stdout is not JSON ({e}):\n{text}\n--- stderr ---\n{}",
                self.name,
                self.stderr_text()
            )
        })
    }

    fn stop(&mut self) {
        if self.status.is_some() {
            return;
        }
        if let Some(child) = self.child.as_mut() {
            if matches!(child.try_wait(), Ok(None)) {
                // SAFETY: signal to our own child.
                unsafe {
                    libc::kill(child.id() as i32, libc::SIGTERM);
                }
                let start = Instant::now();
                while start.elapsed() < Duration::from_secs(3) {
                    if let Ok(Some(_)) = child.try_wait() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                let _ = child.kill();
            }
            self.status = child.wait().ok();
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One rig of one test: a unique name, a scratch directory, the processes.
pub struct Rig {
    pub name: String,
    pub prefix: String,
    pub dir: PathBuf,
    procs: Vec<Proc>,
    /// CLOCK_MONOTONIC at the rig's creation: the freezes of the test are counted from here.
    pub started_ns: u64,
    /// The test injects sensor faults: rigd's sensor alarms are expected (else any fails the
    /// test when the rig is dropped: healthy channels must never raise one).
    sensor_alarms_expected: bool,
}

/// How rigd's log begins a sensor alarm (the event's kind, then the channel's text).
const SENSOR_ALARMS: [&str; 2] = ["alarm: base channel ", "alarm: mass channel "];

static COUNTER: AtomicU32 = AtomicU32::new(0);

impl Rig {
    /// A rig named after the test, unique across processes and calls.
    pub fn new(test: &str) -> Self {
        witness();
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let short: String = test
            .chars()
            .filter(|c| c.is_ascii_alphanumeric())
            .take(18)
            .collect();
        let name = format!("e{}_{}_{n}", std::process::id(), short);
        let prefix = format!("rig_{name}_");
        let dir = std::env::temp_dir().join(format!("rig-e2e-{name}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch dir");
        Self {
            name,
            prefix,
            dir,
            procs: Vec::new(),
            started_ns: rig_runtime::mono_ns(),
            sensor_alarms_expected: false,
        }
    }

    /// The test injects sensor faults: rigd's sensor alarms are no failure.
    pub fn expect_sensor_alarms(&mut self) {
        self.sensor_alarms_expected = true;
    }

    /// rigd's sensor alarms so far (lines of its log).
    pub fn sensor_alarms(&self) -> Vec<String> {
        self.procs
            .iter()
            .filter(|p| p.name.starts_with("rigd"))
            .flat_map(|p| {
                p.stderr_text()
                    .lines()
                    .filter(|l| SENSOR_ALARMS.iter().any(|a| l.contains(a)))
                    .map(str::to_owned)
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.dir.join(file)
    }

    /// Writes a file in the scratch directory and returns its path.
    pub fn write(&self, file: &str, text: &str) -> PathBuf {
        let p = self.path(file);
        std::fs::write(&p, text).expect("write scratch file");
        p
    }

    /// Starts `binary` with `--rig <name>` appended after `args`' subcommand position
    /// (the caller includes `--rig`; see [`Rig::rig_args`]). Returns its index.
    pub fn spawn(
        &mut self,
        label: &str,
        binary: &str,
        args: &[&str],
        env: &[(&str, &str)],
    ) -> usize {
        let i = self.procs.len();
        let stdout = self.path(&format!("{i}-{label}.out"));
        let stderr = self.path(&format!("{i}-{label}.err"));
        let mut cmd = Command::new(bin(binary));
        // The simulated plant shares the CPUs with the controller here, and a SCHED_FIFO
        // controller preempts it (a physical plant is never preempted): under load the
        // simulated board's timing then degraded the damping of the fault cases (ζ 0.05-0.12
        // instead of 0.14). So the controller's processes run with normal scheduling unless
        // a test asks for real time (`--realtime auto`, as the real-time test does).
        let controller = matches!(binary, "rigd" | "rig-daq");
        let subcommand = args.first().is_some_and(|a| !a.starts_with('-'));
        let mut args: Vec<&str> = args.to_vec();
        if controller
            && !subcommand
            && !args.contains(&"--realtime")
            && !args.contains(&"--print-config")
        {
            args.extend_from_slice(&["--realtime", "off"]);
        }
        cmd.args(&args)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).expect("stdout file"))
            .stderr(std::fs::File::create(&stderr).expect("stderr file"));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {binary}: {e}"));
        self.procs.push(Proc {
            name: label.into(),
            child: Some(child),
            stdout,
            stderr,
            status: None,
        });
        i
    }

    /// How many processes this rig started (the last one has index `procs_len() - 1`).
    pub fn procs_len(&self) -> usize {
        self.procs.len()
    }

    pub fn proc(&mut self, i: usize) -> &mut Proc {
        &mut self.procs[i]
    }

    /// Waits until process `i`'s log (stderr) holds `text`; fails the test with the rig's
    /// logs if it ends first or `within` passes.
    pub fn wait_for_log(&mut self, i: usize, text: &str, within: Duration) {
        let t = Instant::now();
        while !self.procs[i].stderr_text().contains(text) {
            assert!(
                t.elapsed() < within && self.procs[i].is_running(),
                "{} never said {text:?}: {}",
                self.procs[i].name,
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Starts a lab's Zenoh router (`rig-bridge --router`) on `endpoint`, with `config` (its
    /// access control) if given; returns its index once it listens.
    pub fn zenoh_router(&mut self, endpoint: &str, config: Option<&std::path::Path>) -> usize {
        let mut args = vec!["--router", endpoint];
        if let Some(c) = config {
            args.extend(["--router-config", c.to_str().expect("UTF-8 path")]);
        }
        let i = self.spawn("router", "rig-bridge", &args, &[]);
        self.wait_for_log(i, "listening on", Duration::from_secs(30));
        i
    }

    /// Starts rigd on this rig; waits until its control server answers.
    pub fn rigd(&mut self, extra: &[&str]) -> usize {
        self.rigd_env(extra, &[])
    }

    /// [`Rig::rigd`] with environment variables (the test hooks, `RIGD_TEST_*`).
    pub fn rigd_env(&mut self, extra: &[&str], env: &[(&str, &str)]) -> usize {
        let name = self.name.clone();
        // Event wake-up unless the test asks otherwise: busy-polling processes of parallel
        // tests would starve each other on a small machine.
        let mut args = vec!["--rig", name.as_str()];
        if !extra.contains(&"--wait") {
            args.extend_from_slice(&["--wait", "event"]);
        }
        // The rig's own state directory: a test's rigds carry state over to each other
        // and to nobody else, and it goes with the scratch directory.
        let state_dir = self.dir.join("state");
        let state_dir = state_dir.to_str().expect("UTF-8 scratch path").to_owned();
        if !extra.contains(&"--state-dir") {
            args.extend_from_slice(&["--state-dir", &state_dir]);
        }
        args.extend_from_slice(extra);
        let i = self.spawn("rigd", "rigd", &args, env);
        self.wait_for_rigd(i);
        i
    }

    /// Waits until rigd's control service answers (or the process died).
    pub fn wait_for_rigd(&mut self, i: usize) {
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            if !self.procs[i].is_running() {
                panic!("rigd exited at start:\n{}", self.procs[i].stderr_text());
            }
            let out = self.rigctl(&["status"]);
            if out.status.success() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!(
            "rigd did not answer within 20 s:\n{}",
            self.procs[i].stderr_text()
        );
    }

    /// Starts plant-sim `run` on this rig.
    pub fn plant(&mut self, extra: &[&str]) -> usize {
        let name = self.name.clone();
        let mut args = vec!["run", "--rig", name.as_str()];
        args.extend_from_slice(extra);
        self.spawn("plant-sim", "plant-sim", &args, &[])
    }

    /// Starts `rigctl record` into `file` (extra arguments after it, e.g. `--duration`),
    /// returns once it is subscribed.
    pub fn start_recorder(&mut self, file: &str, extra: &[&str]) -> usize {
        let name = self.name.clone();
        let out = self.path(file);
        let mut args = vec![
            "record",
            "--rig",
            name.as_str(),
            "--out",
            out.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        let i = self.spawn("record", "rigctl", &args, &[]);
        let start = Instant::now();
        while !self.procs[i].stderr_text().contains("recording rig") {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "recorder did not start: {}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        i
    }

    /// Runs plant-sim (`run` with `args`, which ask for `--json`) to completion within
    /// `timeout` and returns its summary; a failed run fails the test with the rig's logs.
    pub fn plant_json(&mut self, args: &[&str], timeout: Duration) -> serde_json::Value {
        let p = self.plant(args);
        assert!(
            self.wait(p, timeout).success(),
            "plant-sim failed: {}",
            self.logs()
        );
        self.proc(p).json()
    }

    /// rigd's status as `rigctl status --json` gives it.
    pub fn status_json(&self) -> serde_json::Value {
        let out = self.rigctl(&["status", "--json"]);
        serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("status: {e}: {}", text(&out).1))
    }

    /// Runs rigctl on this rig to completion (at most 30 s).
    pub fn rigctl(&self, args: &[&str]) -> Output {
        let mut cmd = Command::new(bin("rigctl"));
        // rigctl COMMAND --rig NAME ARGS...
        let (first, rest) = args.split_first().expect("a rigctl command");
        cmd.arg(first).args(["--rig", &self.name]).args(rest);
        run_with_timeout(cmd, Duration::from_secs(30))
    }

    /// Waits for process `i` to exit; panics with its logs after `timeout`.
    pub fn wait(&mut self, i: usize, timeout: Duration) -> ExitStatus {
        match self.procs[i].wait(timeout) {
            Some(s) => s,
            None => {
                let p = &self.procs[i];
                panic!(
                    "{} still running after {timeout:?}\n--- stderr ---\n{}",
                    p.name,
                    p.stderr_text()
                )
            }
        }
    }

    /// Waits until a serial board's port link exists (plant-sim --serial --link).
    pub fn wait_for_link(&self, link: &std::path::Path) {
        let t = Instant::now();
        while !link.exists() {
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "no pty at {}: {}",
                link.display(),
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// All the processes' logs, for failure messages.
    pub fn logs(&self) -> String {
        let mut s = format!(
            "freezes of the machine: {}\n",
            freezes_since(self.started_ns)
        );
        for p in &self.procs {
            s.push_str(&format!("--- {} stderr ---\n{}\n", p.name, p.stderr_text()));
        }
        s
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("rig {} logs:\n{}", self.name, self.logs());
        }
        for p in &mut self.procs {
            p.stop();
        }
        let _ = rig_runtime::remove_prefix_resources(&self.prefix);
        // Healthy simulated channels never raise a sensor alarm: one in any test that did
        // not inject a sensor fault is a false alarm of the checks (docs/sensors.md).
        let false_alarms = if self.sensor_alarms_expected || std::thread::panicking() {
            Vec::new()
        } else {
            self.sensor_alarms()
        };
        if !false_alarms.is_empty() {
            eprintln!("rig {} logs:\n{}", self.name, self.logs());
            panic!(
                "rig {}: sensor alarms with healthy channels:\n{}",
                self.name,
                false_alarms.join("\n")
            );
        }
        // RIG_TEST_KEEP=1 keeps every test's logs and files, for looking into a run that
        // passed (a failing one keeps them anyway).
        if !std::thread::panicking() && std::env::var_os("RIG_TEST_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// A loopback TCP port nobody listens on now (for a test's Zenoh router).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// Runs a command to completion with a timeout (then kills it).
pub fn run_with_timeout(mut cmd: Command, timeout: Duration) -> Output {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn");
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if start.elapsed() > timeout => {
                let _ = child.kill();
                break;
            }
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    child.wait_with_output().expect("output")
}

/// Runs a binary of the project to completion and returns its output.
pub fn run_bin(binary: &str, args: &[&str]) -> Output {
    let mut cmd = Command::new(bin(binary));
    cmd.args(args);
    run_with_timeout(cmd, Duration::from_secs(120))
}

/// A plant-sim summary from its stdout: as a serial board it prints its port first.
pub fn json_after_ports(out: &str) -> serde_json::Value {
    let text: String = out
        .lines()
        .skip_while(|l| l.starts_with("/dev/"))
        .collect::<Vec<_>>()
        .join("\n");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("plant-sim JSON: {e}\n{out}"))
}

/// Coil state at the plant at `t` and the time it next went safe (off), from the
/// transitions of the plant's summary; the coils start on.
/// One thread of a process: its name (`comm`), its id and the CPU time it has used, ns.
#[derive(Debug, Clone)]
pub struct ThreadCpu {
    pub comm: String,
    pub tid: i32,
    pub ns: u64,
}

/// The CPU time of each thread of process `pid`: the ns the scheduler accounts
/// (`/proc/PID/task/*/schedstat`), far finer than the 10 ms ticks of `stat`. Empty once the
/// process is gone.
pub fn thread_cpu(pid: i32) -> Vec<ThreadCpu> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    tasks
        .flatten()
        .filter_map(|t| {
            let stat = std::fs::read_to_string(t.path().join("schedstat")).ok()?;
            let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
            Some(ThreadCpu {
                comm: comm.trim().to_string(),
                tid: t.file_name().to_str()?.parse().ok()?,
                ns: stat.split_whitespace().next()?.parse().ok()?,
            })
        })
        .collect()
}

pub fn time_to_safe_ms(plant: &serde_json::Value, t: u64) -> Option<f64> {
    let tr = plant["coil_transitions_mono_ns"].as_array().unwrap();
    let mut on = true;
    for x in tr {
        let (at, state) = (x[0].as_u64().unwrap(), x[1].as_bool().unwrap());
        if at <= t {
            on = state;
        } else if on && !state {
            return Some((at - t) as f64 / 1e6);
        }
    }
    if on { None } else { Some(0.0) }
}

/// Whether the coils were on at the plant at `t`.
pub fn coil_on_at(plant: &serde_json::Value, t: u64) -> bool {
    let mut on = true;
    for x in plant["coil_transitions_mono_ns"].as_array().unwrap() {
        if x[0].as_u64().unwrap() <= t {
            on = x[1].as_bool().unwrap();
        }
    }
    on
}

/// Text of an output's stdout and stderr.
pub fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// rigd's `[rig]` for a preset of Table 5.1 (every value written out: `preset` alone names
/// it, the values make it).
pub fn rig_toml(p: rig_model::Preset) -> String {
    let r = p.params();
    let (zeta_off, zeta_on) = p.damping_ratios();
    format!(
        "[rig]\npreset = \"{}\"\nmass_kg = {}\nk_on_npm = {}\nk_off_npm = {}\nzeta_on = {}\nzeta_off = {}\n",
        p.name(),
        r.mass_kg,
        r.k_on_npm,
        r.k_off_npm,
        zeta_on,
        zeta_off
    )
}

/// The maximax relative displacement of the passive rig with the coils held on (no
/// controller, 100× real time) under plant-sim's `args`, µm: the reference every
/// controlled run under a forcing is compared with.
pub fn passive_on_maximax_um(name: &str, args: &[&str]) -> f64 {
    let mut rig = Rig::new(name);
    let mut all = vec!["--coil", "on", "--speed", "100", "--json"];
    all.extend_from_slice(args);
    rig.plant_json(&all, Duration::from_secs(60))["maximax"]["rel_disp_m"]
        .as_f64()
        .expect("maximax")
        * 1e6
}
