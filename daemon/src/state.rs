//! rigd's state outside the control thread (docs/architecture.md, *State that outlives a
//! rigd*): the snapshots the control thread hands over in preallocated slots are encoded
//! here, published on `<rig>/snapshot` and written atomically to the state directory; at
//! start-up the last one written is read back and judged, so that a restarted rigd carries
//! on where the killed one was, and never takes hot coils for cold ones.

use std::convert::Infallible;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender, bounded};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ipc;
use rig_control::snapshot::{self, Header, Reason, Snapshot, SnapshotError};
use rig_control::{Pipeline, PipelineState};
use rig_protocol::{RigName, SNAPSHOT_FRAME_BYTES, SnapshotFrame};
use rig_runtime::lifecycle::{Flow, OpenError, Task, node, publisher};
use rig_runtime::{RigNode, mono_ns};

/// One snapshot on its way from the control thread: the state copied in place, why it was
/// taken, and the configuration text in force (an `Arc` clone: no allocation there).
pub struct Slot {
    pub state: PipelineState,
    pub reason: Reason,
    pub config: Option<Arc<str>>,
}

/// Slots in circulation: one being filled, one being encoded, two to spare for a stage
/// change that follows a periodic snapshot at once.
pub const SLOTS: usize = 4;

/// The control thread's ends of the slot pool: empty slots to fill, full ones to send.
pub struct SlotPool {
    pub free: Receiver<Box<Slot>>,
    pub full: Sender<Box<Slot>>,
}

/// The state thread's ends.
pub struct SlotReturn {
    pub full: Receiver<Box<Slot>>,
    pub free: Sender<Box<Slot>>,
}

/// [`SLOTS`] slots, each made from the pipeline's own state (so that every later copy into
/// them is a plain copy), and both ends of the pool.
pub fn slot_pool(pipe: &Pipeline) -> (SlotPool, SlotReturn) {
    let (free_tx, free_rx) = bounded(SLOTS);
    let (full_tx, full_rx) = bounded(SLOTS);
    for _ in 0..SLOTS {
        let slot = Box::new(Slot {
            state: pipe.state(),
            reason: Reason::Periodic,
            config: None,
        });
        free_tx.try_send(slot).expect("the pool holds SLOTS");
    }
    (
        SlotPool {
            free: free_rx,
            full: full_tx,
        },
        SlotReturn {
            full: full_rx,
            free: free_tx,
        },
    )
}

/// The state file of `rig` in `dir`.
pub fn state_file(dir: &Path, rig: &RigName) -> PathBuf {
    dir.join(format!("{}.snapshot", rig.as_str()))
}

/// The state directory when none is given: systemd's `$STATE_DIRECTORY` (the first of
/// them), else `$XDG_STATE_HOME/rigd`, else `~/.local/state/rigd`.
pub fn default_state_dir() -> Option<PathBuf> {
    let env = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty());
    if let Some(d) = env("STATE_DIRECTORY") {
        let first = d
            .to_string_lossy()
            .split(':')
            .next()
            .unwrap_or("")
            .to_owned();
        return Some(PathBuf::from(first));
    }
    if let Some(d) = env("XDG_STATE_HOME") {
        return Some(PathBuf::from(d).join("rigd"));
    }
    env("HOME").map(|h| PathBuf::from(h).join(".local/state/rigd"))
}

pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// What rigd found in its state directory at start-up.
#[derive(Debug)]
pub enum Found {
    /// No state directory, or no file in it.
    Nothing(String),
    /// A file that could not be read or was refused: nothing in it is trusted.
    Refused(String),
    /// An intact header (the coils' temperature) but no state to carry on: another
    /// format version, another configuration, or a state that does not decode.
    HeaderOnly { header: Header, why: String },
    /// A snapshot this rigd could carry on from, if the source session continues; made by a
    /// configuration that differs from this rigd's in these run-time parameters (carried on
    /// under this rigd's, [`rig_control::Pipeline::restore_reconfigured`]).
    Full {
        snap: Box<Snapshot>,
        differs: Vec<String>,
    },
}

/// Reads and judges the state file: the rig's own, intact, and (for its state) of this
/// format and made by this configuration (`config_toml`, the `--print-config` text).
pub fn find(dir: Option<&Path>, rig: &RigName, config_toml: &str) -> Found {
    let Some(dir) = dir else {
        return Found::Nothing("no state directory".into());
    };
    let path = state_file(dir, rig);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Found::Nothing("no snapshot".into());
        }
        Err(e) => return Found::Refused(format!("snapshot unreadable: {e}")),
    };
    judge(&bytes, rig, config_toml)
}

/// [`find`] on a file's bytes. The reasons are short: they go into an event's text.
pub fn judge(bytes: &[u8], rig: &RigName, config_toml: &str) -> Found {
    let header = match snapshot::decode_header(bytes) {
        Ok(h) => h,
        Err(e) => return Found::Refused(format!("snapshot refused: {e}")),
    };
    if header.rig != rig.as_str() {
        return Found::Refused(format!("the snapshot is of rig {:?}", header.rig));
    }
    match snapshot::decode(bytes) {
        Ok(s) => match fits(&s, config_toml) {
            Ok(differs) => Found::Full {
                snap: Box::new(s),
                differs,
            },
            Err(why) => Found::HeaderOnly { header, why },
        },
        Err(e @ SnapshotError::Version { .. }) => Found::HeaderOnly {
            header,
            why: e.to_string(),
        },
        Err(e) => Found::HeaderOnly {
            header,
            why: format!("its state was refused: {e}"),
        },
    }
}

/// Whether a snapshot's state can be carried on under `config_toml`: the run-time keys it
/// differs in (none: the same configuration), or why not (a key that is not a run-time
/// parameter shapes the state itself: the rate, the estimator, the rig).
pub fn fits(snap: &Snapshot, config_toml: &str) -> Result<Vec<String>, String> {
    use rig_control::config::{RuntimeKey, differing_keys, shapes_decisions};
    if snap.config_toml == config_toml {
        return Ok(Vec::new());
    }
    let keys: Vec<String> = differing_keys(&snap.config_toml, config_toml)
        .into_iter()
        .filter(|k| shapes_decisions(k))
        .collect();
    let fixed: Vec<&str> = keys
        .iter()
        .map(String::as_str)
        .filter(|k| RuntimeKey::find(k).is_none())
        .collect();
    if fixed.is_empty() {
        Ok(keys)
    } else {
        Err(format!(
            "made by another configuration ({})",
            fixed.join(", ")
        ))
    }
}

/// How the coils' temperature starts.
#[derive(Debug, Clone, PartialEq)]
pub enum CoilStart {
    /// Carried over from a snapshot's header, moved on by the model over the `gap_s` since
    /// it was taken ([`rig_control::thermal::ThermalModel::coast`]).
    Carried {
        temperature_c: f64,
        warned: bool,
        gap_s: f64,
    },
    /// Nothing could be trusted: at the warning temperature until the model cools them.
    AssumedHot { why: String },
    /// Nothing could be trusted, and the operator said they are at the ambient temperature
    /// (`--coils-at-ambient`).
    Ambient,
}

/// The coils' start from what was found: a trusted header's temperature moved on by the
/// model over the wall-clock time since it was written; else hot, or at the ambient
/// temperature when the operator says so (`at_ambient`, which never overrides a snapshot:
/// a service manager restarts rigd with the same flags).
pub fn coil_start(found: &Found, pipe: &Pipeline, now_unix_ns: u64, at_ambient: bool) -> CoilStart {
    let untrusted = |why: String| {
        if at_ambient {
            CoilStart::Ambient
        } else {
            CoilStart::AssumedHot { why }
        }
    };
    let header = match found {
        Found::Full { snap, .. } => &snap.header,
        Found::HeaderOnly { header, .. } => header,
        Found::Nothing(why) | Found::Refused(why) => return untrusted(why.clone()),
    };
    if now_unix_ns < header.taken_unix_ns {
        return untrusted("the snapshot is dated in the future (the clock was set back)".into());
    }
    let gap_s = (now_unix_ns - header.taken_unix_ns) as f64 * 1e-9;
    let mut model = pipe.coil_model();
    model.temperature_c = header.coil_temperature_c;
    model.coast(gap_s, pipe.safe_level());
    CoilStart::Carried {
        temperature_c: model.temperature_c,
        warned: header.thermal_warned || header.thermal_tripped,
        gap_s,
    }
}

/// The state thread: encodes the control thread's snapshots, publishes them and keeps the
/// state file. Slow work only; it never holds up the control thread (a slot it has not
/// returned yet is a snapshot the control thread skips, and counts).
pub struct StateTask {
    rig: RigName,
    publisher: Publisher<ipc::Service, SnapshotFrame, ()>,
    _node: RigNode,
    slots: SlotReturn,
    file: Option<PathBuf>,
    /// Set when the control thread is over (its last snapshot is in the queue).
    rt_done: Arc<AtomicBool>,
    bytes: Vec<u8>,
    frame: Box<SnapshotFrame>,
    last_sync: Option<Instant>,
    file_error_reported: bool,
    pub written: u64,
}

/// The state file is synced to the disk at most this often (a crash of rigd loses nothing
/// by the rename alone; a power cut loses at most this much, and a torn file is refused by
/// its checksum).
const SYNC_EVERY: Duration = Duration::from_secs(1);

impl StateTask {
    pub fn open(
        rig: RigName,
        slots: SlotReturn,
        dir: Option<PathBuf>,
        rt_done: Arc<AtomicBool>,
    ) -> Result<Self, OpenError> {
        let node = node(&rig, "rigd-state")?;
        let publisher = publisher::<SnapshotFrame>(&node)?;
        let file = dir.map(|d| {
            if let Err(e) = std::fs::create_dir_all(&d) {
                tracing::warn!("cannot create the state directory {}: {e}", d.display());
            }
            state_file(&d, &rig)
        });
        Ok(Self {
            rig,
            publisher,
            _node: node,
            slots,
            file,
            rt_done,
            bytes: Vec::with_capacity(SNAPSHOT_FRAME_BYTES),
            frame: Box::default(),
            last_sync: None,
            file_error_reported: false,
            written: 0,
        })
    }

    fn handle(&mut self, mut slot: Box<Slot>) {
        let config = slot.config.take();
        let header = Header::of(&slot.state, slot.reason, unix_ns(), self.rig.as_str());
        let text = config.as_deref().unwrap_or("");
        let encoded = snapshot::encode(
            &header,
            text,
            &slot.state,
            SNAPSHOT_FRAME_BYTES,
            &mut self.bytes,
        );
        // The slot goes back before the slow part (the file).
        let _ = self.slots.free.try_send(slot);
        if let Err(e) = encoded {
            tracing::error!("snapshot not encoded: {e}");
            return;
        }
        self.frame.mono_ns = mono_ns();
        self.frame.len = self.bytes.len() as u32;
        self.frame.bytes[..self.bytes.len()].copy_from_slice(&self.bytes);
        let _ = self.publisher.send_copy(*self.frame);
        if let Some(path) = self.file.clone() {
            let sync = self.last_sync.is_none_or(|t| t.elapsed() >= SYNC_EVERY)
                || header.reason == Reason::Shutdown;
            match write_atomic(&path, &self.bytes, sync) {
                Ok(()) => {
                    self.written += 1;
                    if sync {
                        self.last_sync = Some(Instant::now());
                    }
                }
                Err(e) if !self.file_error_reported => {
                    self.file_error_reported = true;
                    tracing::warn!(
                        "cannot write the state file {}: {e} (a restarted rigd will not \
                         carry on from it, and will assume the coils hot)",
                        path.display()
                    );
                }
                Err(_) => {}
            }
        }
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so that a reader (a
/// restarted rigd) finds the old file or the new one, never half of one.
fn write_atomic(path: &Path, bytes: &[u8], sync: bool) -> std::io::Result<()> {
    let tmp = path.with_extension("snapshot.tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        if sync {
            f.sync_data()?;
        }
    }
    std::fs::rename(&tmp, path)
}

impl Task for StateTask {
    type Ready = ();
    type Error = Infallible;
    type Output = ();

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, Infallible> {
        match self.slots.full.recv_timeout(Duration::from_millis(50)) {
            Ok(slot) => self.handle(slot),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(Flow::Done),
        }
        Ok(Flow::Continue)
    }

    /// Goes on until the control thread has finished (its shutdown snapshot), then writes
    /// what is left.
    fn safe(mut self) {
        let t0 = Instant::now();
        while !self.rt_done.load(Ordering::Relaxed) && t0.elapsed() < Duration::from_secs(5) {
            if let Ok(slot) = self.slots.full.recv_timeout(Duration::from_millis(10)) {
                self.handle(slot);
            }
        }
        while let Ok(slot) = self.slots.full.try_recv() {
            self.handle(slot);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_control::config::Config;

    fn rig() -> RigName {
        RigName::new("state-unit").unwrap()
    }

    fn encoded(cfg: &Config, pipe: &Pipeline, rig: &str, taken_unix_ns: u64) -> Vec<u8> {
        let st = pipe.state();
        let h = Header::of(&st, Reason::Periodic, taken_unix_ns, rig);
        let mut b = Vec::new();
        snapshot::encode(&h, &cfg.to_toml(), &st, SNAPSHOT_FRAME_BYTES, &mut b).unwrap();
        b
    }

    #[test]
    fn a_snapshot_is_judged_by_rig_checksum_and_configuration() {
        let cfg = Config::default();
        let pipe = Pipeline::new(cfg.clone());
        let toml = cfg.to_toml();
        let good = encoded(&cfg, &pipe, "state-unit", 0);
        assert!(matches!(
            judge(&good, &rig(), &toml),
            Found::Full { ref differs, .. } if differs.is_empty()
        ));
        // Another rig's: nothing in it is trusted.
        let other = encoded(&cfg, &pipe, "other", 0);
        assert!(matches!(judge(&other, &rig(), &toml), Found::Refused(w) if w.contains("other")));
        // Damaged: refused by the checksum.
        let mut bad = good.clone();
        bad[200] ^= 1;
        assert!(matches!(judge(&bad, &rig(), &toml), Found::Refused(w) if w.contains("checksum")));
        // Another run-time parameter: carried on under this configuration, the key named.
        let mut run_time = cfg.clone();
        run_time.residual.hysteresis *= 2.0;
        assert!(matches!(
            judge(&good, &rig(), &run_time.to_toml()),
            Found::Full { ref differs, .. } if differs == &["residual.hysteresis"]
        ));
        // Another rig model: the header only (the coils), the key named.
        let mut fixed = cfg.clone();
        fixed.rig.mass_kg *= 1.1;
        assert!(matches!(
            judge(&good, &rig(), &fixed.to_toml()),
            Found::HeaderOnly { ref why, .. } if why.contains("rig.mass_kg")
        ));
    }

    #[test]
    fn the_coils_start_from_a_trusted_header_or_hot_and_never_cooler() {
        let mut cfg = Config::default();
        cfg.coil.thermal_time_constant_s = 10.0;
        let mut pipe = Pipeline::new(cfg.clone());
        pipe.set_coil_temperature(80.0, false);
        let taken = 1_000_000_000_000;
        let found = judge(
            &encoded(&cfg, &pipe, "state-unit", taken),
            &rig(),
            &cfg.to_toml(),
        );
        // 10 s later: 0.2 s driven fully, then 9.8 s at the safe level (off), the model's
        // own steps.
        let mut m = pipe.coil_model();
        m.step(1.0, 0.2);
        m.step(0.0, 9.8);
        match coil_start(&found, &pipe, taken + 10_000_000_000, true) {
            CoilStart::Carried {
                temperature_c,
                gap_s,
                ..
            } => {
                assert!((gap_s - 10.0).abs() < 1e-9);
                assert!((temperature_c - m.temperature_c).abs() < 1e-9);
                assert!(temperature_c > cfg.coil.ambient_c + 1.0);
            }
            other => panic!("{other:?}"),
        }
        // A clock set back: nothing to trust.
        assert!(matches!(
            coil_start(&found, &pipe, taken - 1, false),
            CoilStart::AssumedHot { .. }
        ));
        // No snapshot: hot, or at ambient when the operator says so.
        let none = Found::Nothing("no snapshot".into());
        assert!(matches!(
            coil_start(&none, &pipe, taken, false),
            CoilStart::AssumedHot { .. }
        ));
        assert_eq!(coil_start(&none, &pipe, taken, true), CoilStart::Ambient);
    }

    #[test]
    fn the_state_file_is_written_whole_or_not_at_all() {
        let dir = std::env::temp_dir().join(format!("rigd-state-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = state_file(&dir, &rig());
        write_atomic(&path, b"first", true).unwrap();
        write_atomic(&path, b"second", false).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        assert!(!path.with_extension("snapshot.tmp").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
