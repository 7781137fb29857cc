//! The freeze witness: one sleeper thread per CPU that records every gap of its own, so that
//! a pause the whole machine (or one of its virtual CPUs) made is told apart from a pause a
//! process made.
//!
//! Why it is needed: a virtual machine's CPUs are threads of the host, and a loaded host
//! preempts them. Here a vCPU stands still for ~100 ms at a time under load (one vCPU alone
//! most often, both at once sometimes); every process on it stops, rigd's control thread
//! included, and a timing bound measured across that instant ("the commands paused for
//! 101 ms") charges the controller with the host's pause.
//!
//! How it sees a freeze: each witness thread is pinned to one CPU, runs under SCHED_FIFO
//! above every loop of the rig (priority [`WitnessOptions::priority`]), sleeps
//! [`WitnessOptions::period`] and reads CLOCK_MONOTONIC when it wakes. On a CPU the guest
//! gets, such a thread wakes within tens of µs of its time whatever the load, since nothing
//! of the guest's user space preempts it; a wake more than [`WitnessOptions::min_gap`] late
//! means the CPU itself did not run, and the interval from the planned wake to the real one
//! is a [`Freeze`] of that CPU. A process stopped by a signal, a starved thread, a control
//! loop stuck in its own work: none of these delays the witness, so none is hidden by it.
//!
//! Without the privilege for SCHED_FIFO the threads run at normal priority and a busy CPU's
//! scheduling delays count as freezes too: [`Witness::how`] says so, and a bound that
//! subtracts freezes is then generous by up to the scheduler's latency.
//!
//! Queries take the union over the CPUs: while one vCPU stood still, whatever ran on it or
//! waited on it stood still too, and which CPU a process was on is not known afterwards.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::clock::mono_ns;

/// One CPU that did not run: from its witness's planned wake to its real one, CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Freeze {
    pub cpu: usize,
    pub from_ns: u64,
    pub to_ns: u64,
}

impl Freeze {
    pub fn ms(&self) -> f64 {
        (self.to_ns - self.from_ns) as f64 * 1e-6
    }
}

/// Freezes inside an interval, merged across the CPUs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    /// Merged freezes that overlap the interval.
    pub count: usize,
    /// The longest of them (its part inside the interval), ms.
    pub max_ms: f64,
    /// Time inside the interval during which some CPU stood still, ms.
    pub total_ms: f64,
}

impl Summary {
    /// "2 freezes, longest 101 ms, 201 ms in all" / "no freeze".
    pub fn describe(&self) -> String {
        match self.count {
            0 => "no freeze".into(),
            n => format!(
                "{n} freeze{}, longest {:.0} ms, {:.0} ms in all",
                if n == 1 { "" } else { "s" },
                self.max_ms,
                self.total_ms
            ),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WitnessOptions {
    /// How long each witness sleeps between looks at the clock.
    pub period: Duration,
    /// A wake later than this past the planned one is a freeze.
    pub min_gap: Duration,
    /// SCHED_FIFO priority of the witness threads (0: normal scheduling). Above the rig's
    /// loops (rigd's control thread: `timing.fifo_priority`, 50 by default), below the
    /// kernel's own per-CPU threads (99).
    pub priority: i32,
    /// Freezes kept (the oldest go first).
    pub capacity: usize,
}

impl Default for WitnessOptions {
    fn default() -> Self {
        Self {
            period: Duration::from_millis(1),
            min_gap: Duration::from_millis(3),
            priority: 98,
            capacity: 65_536,
        }
    }
}

struct Inner {
    freezes: Mutex<VecDeque<Freeze>>,
    /// Per witness thread: CLOCK_MONOTONIC of its last wake (what it has looked at so far).
    seen: Vec<AtomicU64>,
    /// The CPU of each witness thread.
    cpus: Vec<usize>,
    stop: AtomicBool,
    capacity: usize,
    /// A look this long overdue is a freeze under way, ns.
    overdue_ns: u64,
}

/// The running witness (threads stop when it is dropped).
pub struct Witness {
    inner: Arc<Inner>,
    threads: Vec<std::thread::JoinHandle<()>>,
    how: String,
    started_ns: u64,
}

/// The CPUs this process may run on.
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity(0) fills it for the calling thread;
    // CPU_ISSET reads inside it (i < CPU_SETSIZE).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&i| libc::CPU_ISSET(i, &set))
            .collect()
    }
}

impl Witness {
    /// Starts one witness thread per CPU the process may use.
    pub fn start(opt: WitnessOptions) -> std::io::Result<Self> {
        let cpus = allowed_cpus();
        let cpus = if cpus.is_empty() { vec![0] } else { cpus };
        let inner = Arc::new(Inner {
            freezes: Mutex::new(VecDeque::new()),
            seen: cpus.iter().map(|_| AtomicU64::new(mono_ns())).collect(),
            cpus: cpus.clone(),
            stop: AtomicBool::new(false),
            capacity: opt.capacity.max(1),
            overdue_ns: (opt.period + opt.min_gap).as_nanos() as u64,
        });
        let (tx, rx) = std::sync::mpsc::channel::<(bool, Option<String>)>();
        let mut threads = Vec::new();
        for (slot, &cpu) in cpus.iter().enumerate() {
            let inner = inner.clone();
            let tx = tx.clone();
            threads.push(
                std::thread::Builder::new()
                    .name(format!("freeze-witness{cpu}"))
                    .spawn(move || {
                        let pinned = crate::realtime::pin_current_thread(cpu).is_ok();
                        let fifo = if opt.priority > 0 {
                            crate::realtime::fifo_current_thread(opt.priority).err()
                        } else {
                            Some("normal scheduling asked for".into())
                        };
                        let _ = tx.send((pinned, fifo));
                        drop(tx);
                        watch(&inner, slot, cpu, opt);
                    })?,
            );
        }
        drop(tx);
        let (mut pinned, mut refused) = (0, None);
        for (p, f) in rx.iter().take(cpus.len()) {
            pinned += usize::from(p);
            refused = refused.or(f);
        }
        let how = match refused {
            None => format!(
                "{} CPU{}, SCHED_FIFO {}, {pinned} pinned, {:.0} ms sleeps, gaps over {:.0} ms",
                cpus.len(),
                if cpus.len() == 1 { "" } else { "s" },
                opt.priority,
                opt.period.as_secs_f64() * 1e3,
                opt.min_gap.as_secs_f64() * 1e3
            ),
            Some(why) => format!(
                "{} CPU(s), normal scheduling (SCHED_FIFO: {why}): a busy CPU's scheduling \
                 delays count as freezes too",
                cpus.len()
            ),
        };
        Ok(Self {
            inner,
            threads,
            how,
            started_ns: mono_ns(),
        })
    }

    /// How the witness runs (CPUs, scheduling), for logs and reports.
    pub fn how(&self) -> &str {
        &self.how
    }

    /// CLOCK_MONOTONIC when it started: it saw nothing before.
    pub fn started_ns(&self) -> u64 {
        self.started_ns
    }

    /// Up to when every CPU's witness has looked: a freeze ending before this is recorded.
    pub fn seen_until_ns(&self) -> u64 {
        self.inner
            .seen
            .iter()
            .map(|s| s.load(Ordering::Acquire))
            .min()
            .unwrap_or(0)
    }

    /// A CPU standing still now, as its witness's overdue look shows: the CPU and its
    /// witness's last look (CLOCK_MONOTONIC ns); the longest overdue if several.
    pub fn standing_still(&self) -> Option<(usize, u64)> {
        let now = mono_ns();
        let period = self.inner.overdue_ns;
        self.inner
            .seen
            .iter()
            .zip(&self.inner.cpus)
            .map(|(s, &cpu)| (cpu, s.load(Ordering::Acquire)))
            .filter(|&(_, last)| now.saturating_sub(last) > period)
            .min_by_key(|&(_, last)| last)
    }

    /// Waits (at most `max_wait`) until every witness has looked past `t_ns`; whether it has.
    pub fn catch_up(&self, t_ns: u64, max_wait: Duration) -> bool {
        let start = std::time::Instant::now();
        while self.seen_until_ns() < t_ns {
            if start.elapsed() > max_wait {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }

    /// Every freeze of any CPU that overlaps `[from_ns, to_ns]`, as recorded.
    pub fn freezes(&self, from_ns: u64, to_ns: u64) -> Vec<Freeze> {
        let f = self.inner.freezes.lock().unwrap_or_else(|e| e.into_inner());
        f.iter()
            .filter(|z| z.to_ns > from_ns && z.from_ns < to_ns)
            .copied()
            .collect()
    }

    /// The freezes of `[from_ns, to_ns]` merged across CPUs and clipped to it.
    pub fn merged(&self, from_ns: u64, to_ns: u64) -> Vec<(u64, u64)> {
        merge(&self.freezes(from_ns, to_ns), from_ns, to_ns)
    }

    /// Time inside `[from_ns, to_ns]` during which some CPU stood still, ns.
    pub fn frozen_ns(&self, from_ns: u64, to_ns: u64) -> u64 {
        self.merged(from_ns, to_ns).iter().map(|(a, b)| b - a).sum()
    }

    /// Count, longest and total of the freezes inside `[from_ns, to_ns]`.
    pub fn summary(&self, from_ns: u64, to_ns: u64) -> Summary {
        summarize(&self.merged(from_ns, to_ns))
    }
}

impl Drop for Witness {
    fn drop(&mut self) {
        self.inner.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// One CPU's witness loop.
fn watch(inner: &Inner, slot: usize, cpu: usize, opt: WitnessOptions) {
    let period = opt.period.as_nanos() as u64;
    let min_gap = opt.min_gap.as_nanos() as u64;
    let mut before = mono_ns();
    while !inner.stop.load(Ordering::Relaxed) {
        std::thread::sleep(opt.period);
        let now = mono_ns();
        let planned = before + period;
        if now > planned + min_gap {
            let mut f = inner.freezes.lock().unwrap_or_else(|e| e.into_inner());
            if f.len() >= inner.capacity {
                f.pop_front();
            }
            f.push_back(Freeze {
                cpu,
                from_ns: planned,
                to_ns: now,
            });
        }
        inner.seen[slot].store(now, Ordering::Release);
        // From after the bookkeeping: a wait for the lock is no freeze of the CPU.
        before = mono_ns();
    }
}

/// Intervals of `freezes` clipped to `[from_ns, to_ns]` and merged where they overlap.
pub fn merge(freezes: &[Freeze], from_ns: u64, to_ns: u64) -> Vec<(u64, u64)> {
    let mut iv: Vec<(u64, u64)> = freezes
        .iter()
        .map(|f| (f.from_ns.max(from_ns), f.to_ns.min(to_ns)))
        .filter(|(a, b)| b > a)
        .collect();
    iv.sort_unstable();
    let mut out: Vec<(u64, u64)> = Vec::with_capacity(iv.len());
    for (a, b) in iv {
        match out.last_mut() {
            Some(last) if a <= last.1 => last.1 = last.1.max(b),
            _ => out.push((a, b)),
        }
    }
    out
}

/// Count, longest and total of merged intervals.
pub fn summarize(merged: &[(u64, u64)]) -> Summary {
    Summary {
        count: merged.len(),
        max_ms: merged
            .iter()
            .map(|(a, b)| (b - a) as f64 * 1e-6)
            .fold(0.0, f64::max),
        // A fold from +0: an empty f64 sum is −0.0, which prints as "-0".
        total_ms: merged
            .iter()
            .map(|(a, b)| (b - a) as f64 * 1e-6)
            .fold(0.0, |s, x| s + x),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(cpu: usize, a: u64, b: u64) -> Freeze {
        Freeze {
            cpu,
            from_ns: a,
            to_ns: b,
        }
    }

    #[test]
    fn freezes_of_several_cpus_merge_and_clip_to_the_interval() {
        let z = [
            f(1, 100, 200),
            f(0, 150, 260),
            f(1, 400, 500),
            f(0, 900, 1000),
        ];
        assert_eq!(merge(&z, 120, 450), vec![(120, 260), (400, 450)]);
        let s = summarize(&merge(&z, 0, 2000));
        assert_eq!(s.count, 3);
        assert!((s.total_ms - 360e-6).abs() < 1e-12, "{s:?}");
        assert!((s.max_ms - 160e-6).abs() < 1e-12, "{s:?}");
        assert_eq!(merge(&z, 600, 800), vec![]);
        assert!(summarize(&[]).total_ms.is_sign_positive());
    }

    /// A stopped process does not stop the witness: a thread of this process that stands
    /// still for 60 ms (a stall of its own) is no freeze of the CPUs. The host may freeze a
    /// CPU during the stall too (~100 ms at a time on a loaded VM): of three tries, one must
    /// see less than the stall's length frozen.
    #[test]
    fn a_stall_of_a_thread_is_no_freeze() {
        let w = Witness::start(WitnessOptions::default()).unwrap();
        assert!(w.how().contains("CPU"), "{}", w.how());
        let mut tries = Vec::new();
        for _ in 0..3 {
            let a = mono_ns();
            std::thread::sleep(Duration::from_millis(60));
            let b = mono_ns();
            assert!(w.catch_up(b, Duration::from_secs(5)));
            let frozen = w.frozen_ns(a, b) as f64 * 1e-6;
            if frozen < 50.0 {
                return;
            }
            tries.push((frozen, w.freezes(a, b)));
        }
        panic!(
            "the thread's stall was seen as a freeze: {tries:?} ({})",
            w.how()
        );
    }

    /// What the witness records is what a pinned CPU's sleeper missed: a witness at normal
    /// priority on the same CPU as a busy SCHED_FIFO thread cannot run, and must report that
    /// time as a freeze (this is how a CPU that stood still looks to it).
    #[test]
    fn a_cpu_taken_away_from_the_witness_is_a_freeze() {
        let Some(&cpu) = allowed_cpus().first() else {
            return;
        };
        if crate::realtime::fifo_current_thread(1).is_err() {
            eprintln!("no SCHED_FIFO here: the CPU cannot be taken from the witness");
            return;
        }
        // Back to normal for this test thread; the hog below takes the CPU.
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: the calling thread; param outlives the call.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
        let w = Witness::start(WitnessOptions {
            priority: 0,
            ..WitnessOptions::default()
        })
        .unwrap();
        assert!(w.how().contains("normal scheduling"), "{}", w.how());
        std::thread::sleep(Duration::from_millis(20));
        let hog = std::thread::spawn(move || {
            crate::realtime::pin_current_thread(cpu).unwrap();
            crate::realtime::fifo_current_thread(10).unwrap();
            let (a, t) = (mono_ns(), std::time::Instant::now());
            while t.elapsed() < Duration::from_millis(40) {
                std::hint::spin_loop();
            }
            (a, mono_ns())
        });
        let (a, b) = hog.join().unwrap();
        assert!(w.catch_up(b, Duration::from_secs(5)));
        let on_cpu: Vec<Freeze> = w
            .freezes(a, b)
            .into_iter()
            .filter(|z| z.cpu == cpu)
            .collect();
        let ms: f64 = summarize(&merge(&on_cpu, a, b)).total_ms;
        // 40 ms taken, less the witness's 1 ms period and 3 ms threshold at the edges.
        assert!(ms > 30.0, "{ms} ms on CPU {cpu}: {on_cpu:?}");
    }
}
