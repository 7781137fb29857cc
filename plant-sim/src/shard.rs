//! A sweep as shards of a job array: `plant-sim sweep … --shard I/N` computes every N-th
//! point of the grid from the I-th on, and `plant-sim merge FILES…` puts the shards' CSVs
//! back together, equal byte for byte to the run without `--shard`. The split is by the
//! grid point's index, so every point is computed once, by one shard, in the same way as
//! in the whole run, and the merge needs nothing but each shard's first line:
//!
//! `# plant-sim shard I/N of T points, grid G`
//!
//! where T is the grid's size and G a hash of the sweep's command line without `--shard`,
//! so that shards of different grids (other arguments, another program version's
//! columns) are refused by name, as are missing, repeated and truncated ones. The
//! interleaved split also spreads a grid's costly corner (long delays, compound models)
//! over all shards instead of giving it to one.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The I-th of N shares of a grid, 0 ≤ I < N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

/// At most this many shards: beyond, the first lines cost more than the points.
pub const MAX_SHARDS: usize = 100_000;

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "--shard {s:?}: I/N, the I-th of N shares, 0 ≤ I < N ≤ {MAX_SHARDS} (e.g. \
                 $SLURM_ARRAY_TASK_ID/16)"
            )
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || count > MAX_SHARDS || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// This process's shard and its grid's hash, set once by the sweep's entry.
static SHARD: OnceLock<(Shard, String)> = OnceLock::new();
/// The size of the grid that [`mine`] split.
static TOTAL: AtomicUsize = AtomicUsize::new(0);

/// The grid's hash: FNV-1a (64 bits) of the command line's words after the program's
/// name, `--shard` and its value left out.
pub fn grid_id(args: &[String]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut skip = false;
    for a in args {
        if std::mem::take(&mut skip) {
            continue;
        }
        if a == "--shard" {
            skip = true;
            continue;
        }
        if a.starts_with("--shard=") {
            continue;
        }
        for b in a.bytes().chain([0]) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// Makes this process compute `shard` of the grid whose command line is `args`.
pub fn set(shard: Shard, args: &[String]) {
    let _ = SHARD.set((shard, grid_id(args)));
}

/// The grid points of this process's shard (all of them without `--shard`), in the
/// grid's order.
pub fn mine<T>(points: Vec<T>) -> Vec<T> {
    let Some((s, _)) = SHARD.get() else {
        return points;
    };
    TOTAL.store(points.len(), Ordering::Relaxed);
    points
        .into_iter()
        .enumerate()
        .filter(|(i, _)| i % s.count == s.index)
        .map(|(_, p)| p)
        .collect()
}

/// The shard's first line (with its newline), before the CSV's header; None without
/// `--shard`.
pub fn first_line() -> Option<String> {
    let (s, id) = SHARD.get()?;
    Some(format!(
        "# plant-sim shard {s} of {} points, grid {id}\n",
        TOTAL.load(Ordering::Relaxed)
    ))
}

/// Why a set of shards does not merge; every message names the files.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MergeError {
    #[error("{0}: cannot read it: {1}")]
    Read(PathBuf, String),
    #[error(
        "{0}: not a shard of a sweep (its first line is not `# plant-sim shard I/N of T points, \
         grid G`: run the sweep with --shard)"
    )]
    NotAShard(PathBuf),
    #[error("{0} and {1} are shards of different grids ({2} against {3})")]
    DifferentGrids(PathBuf, PathBuf, String, String),
    #[error("{0} and {1} are both shard {2}")]
    Repeated(PathBuf, PathBuf, Shard),
    #[error("shard(s) {0} of {1} missing (given: {2})")]
    Missing(String, usize, String),
    #[error("{0}: holds {1} rows, but shard {2} of {3} points has {4} (cut short?)")]
    Rows(PathBuf, usize, Shard, usize, usize),
    #[error("no shard given")]
    Empty,
}

struct Part {
    path: PathBuf,
    shard: Shard,
    /// "T points, grid G" and the CSV header: what every shard of a grid shares.
    grid: (usize, String, String),
    rows: Vec<String>,
}

fn parse(path: &Path, text: &str) -> Result<Part, MergeError> {
    let not = || MergeError::NotAShard(path.to_owned());
    let mut lines = text.lines();
    let first = lines.next().ok_or_else(not)?;
    let rest = first.strip_prefix("# plant-sim shard ").ok_or_else(not)?;
    let (shard, rest) = rest.split_once(" of ").ok_or_else(not)?;
    let (total, id) = rest.split_once(" points, grid ").ok_or_else(not)?;
    let shard: Shard = shard.parse().map_err(|_| not())?;
    let total: usize = total.parse().map_err(|_| not())?;
    let header = lines.next().ok_or_else(not)?.to_owned();
    Ok(Part {
        path: path.to_owned(),
        shard,
        grid: (total, id.to_owned(), header),
        rows: lines.map(str::to_owned).collect(),
    })
}

fn shown(p: &Part) -> String {
    format!("{} points, grid {}", p.grid.0, p.grid.1)
}

/// The shards' CSVs merged into the whole sweep's: its header, then every point's row in
/// the grid's order.
pub fn merge(files: &[PathBuf]) -> Result<String, MergeError> {
    let mut parts = Vec::new();
    for f in files {
        let text =
            std::fs::read_to_string(f).map_err(|e| MergeError::Read(f.clone(), e.to_string()))?;
        parts.push(parse(f, &text)?);
    }
    let first = parts.first().ok_or(MergeError::Empty)?;
    let n = first.shard.count;
    let mut by_index: Vec<Option<&Part>> = vec![None; n];
    for p in &parts {
        if p.grid != first.grid || p.shard.count != n {
            let (a, b) = if p.grid.2 != first.grid.2 && p.grid.0 == first.grid.0 {
                ("its header".into(), "another".into())
            } else {
                (
                    format!("{} of {n}", shown(first)),
                    format!("{} of {}", shown(p), p.shard.count),
                )
            };
            return Err(MergeError::DifferentGrids(
                first.path.clone(),
                p.path.clone(),
                a,
                b,
            ));
        }
        let slot = &mut by_index[p.shard.index];
        if let Some(q) = slot {
            return Err(MergeError::Repeated(
                q.path.clone(),
                p.path.clone(),
                p.shard,
            ));
        }
        *slot = Some(p);
    }
    let missing: Vec<String> = by_index
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_none())
        .map(|(i, _)| i.to_string())
        .collect();
    if !missing.is_empty() {
        let given: Vec<String> = parts.iter().map(|p| p.path.display().to_string()).collect();
        return Err(MergeError::Missing(missing.join(", "), n, given.join(", ")));
    }
    let total = first.grid.0;
    let shards: Vec<&Part> = by_index.into_iter().flatten().collect();
    for p in &shards {
        let want = total.saturating_sub(p.shard.index).div_ceil(n);
        if p.rows.len() != want {
            return Err(MergeError::Rows(
                p.path.clone(),
                p.rows.len(),
                p.shard,
                total,
                want,
            ));
        }
    }
    let mut out = String::with_capacity(shards.iter().map(|p| p.rows.len() * 64).sum());
    out.push_str(&first.grid.2);
    out.push('\n');
    for i in 0..total {
        out.push_str(&shards[i % n].rows[i / n]);
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_refuse_what_is_not_one() {
        assert_eq!(
            "3/16".parse::<Shard>(),
            Ok(Shard {
                index: 3,
                count: 16
            })
        );
        for bad in ["16/16", "1/0", "-1/4", "1", "a/4", "1/100001"] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("0 ≤ I < N"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_grid_id_ignores_the_shard_only() {
        let w = |s: &str| s.split(' ').map(str::to_owned).collect::<Vec<_>>();
        let a = grid_id(&w("sweep srs --tau-hat 0.1:1:0.1 --shard 0/4"));
        assert_eq!(a, grid_id(&w("sweep srs --tau-hat 0.1:1:0.1 --shard=3/4")));
        assert_eq!(a, grid_id(&w("sweep srs --shard 2/4 --tau-hat 0.1:1:0.1")));
        assert_ne!(a, grid_id(&w("sweep srs --tau-hat 0.1:1:0.2 --shard 0/4")));
        // Words are separated in the hash: "a b" is not "ab".
        assert_ne!(grid_id(&w("sweep srs ab")), grid_id(&w("sweep srs a b")));
    }
}
