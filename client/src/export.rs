//! `rigctl export FILE.mcap --csv DIR`: one CSV file per recorded stream, with a header row
//! of field names (units in the names), for MATLAB, pandas or a spreadsheet.
//! `--config FILE`: rigd's effective configuration as the recording holds it, for
//! `rigd --config FILE` to run again as the recorded rigd did.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::mcapfmt::{Recording, Stream};

/// What an old recording, or one made while no rigd ran, says about its configuration.
pub const NO_CONFIG: &str =
    "no configuration recorded (recorded by an older rigctl or no rigd running)";

#[derive(Debug, clap::Args, Clone)]
#[command(group(clap::ArgGroup::new("what").required(true).multiple(true).args(["csv", "config"])))]
#[command(after_help = "Examples:\n  \
    rigctl export run.mcap --csv run-csv\n  \
    rigctl export run.mcap --config run.toml && rigd --config run.toml\n  \
    rigctl export run.mcap --config - --config-index 1")]
pub struct ExportArgs {
    /// The recording (rigctl record).
    pub file: PathBuf,
    /// Directory for the CSV files: one per stream (accel.csv, telemetry.csv, ...) and
    /// recording.csv with the recorder's counts and gaps.
    #[arg(long, value_name = "DIR")]
    pub csv: Option<PathBuf>,
    /// Write rigd's effective configuration as recorded (the text `rigd --print-config`
    /// printed, from rigd's snapshots) to FILE, or to stdout with `-`: `rigd --config FILE`
    /// then runs with the configuration of the recording.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Which configuration, if it changed during the recording (`rigctl set`): 0 the one at
    /// the recording's start, 1 the one after the first change, and so on (`rigctl analyze`
    /// lists the changes).
    #[arg(long, value_name = "N", default_value_t = 0, requires = "config")]
    pub config_index: usize,
}

pub fn run(a: &ExportArgs) -> Result<()> {
    let rec = Recording::load(&a.file)?;
    if let Some(dir) = &a.csv {
        csv(&rec, dir)?;
    }
    if let Some(out) = &a.config {
        config(&rec, &a.file, out, a.config_index)?;
    }
    Ok(())
}

fn csv(rec: &Recording, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (suffix, msgs) in &rec.messages {
        let stream = Stream::of_topic(suffix).expect("recorded streams are known");
        let path = dir.join(format!("{suffix}.csv"));
        let f = std::fs::File::create(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = std::io::BufWriter::new(f);
        writeln!(w, "{}", stream.csv_header())?;
        for m in msgs {
            writeln!(w, "{}", stream.csv_row(m)?)?;
        }
        w.flush()?;
        println!("{}: {} rows", path.display(), msgs.len());
    }
    if !rec.metadata.is_empty() {
        let path = dir.join("recording.csv");
        let mut w = std::io::BufWriter::new(std::fs::File::create(&path)?);
        writeln!(w, "key,value")?;
        for (k, v) in &rec.metadata {
            writeln!(w, "{k},{v}")?;
        }
        println!(
            "{}: recorder gaps {}",
            path.display(),
            rec.metadata
                .get("recorder_gaps")
                .map_or("?", |s| s.as_str())
        );
    }
    Ok(())
}

/// Writes configuration `index` of the recording's history, byte for byte as rigd printed
/// it: a reformatted text could read back differently (a float's digits, a key's default).
fn config(rec: &Recording, file: &Path, out: &Path, index: usize) -> Result<()> {
    let history = rec.config_history();
    if history.is_empty() {
        bail!("{}: {NO_CONFIG}", file.display());
    }
    let Some(&(_, text)) = history.get(index) else {
        bail!(
            "{}: no configuration {index}: the recording holds {} (--config-index 0..={})",
            file.display(),
            history.len(),
            history.len() - 1
        );
    };
    // rigd refuses a configuration it cannot validate; say so now, not when it starts.
    if let Err(e) = rig_control::Config::from_toml(text) {
        rig_runtime::say!(
            "rigctl: warning: the recorded configuration does not load in this build's rigd ({e}); \
             written as recorded"
        );
    }
    let which = match index {
        0 => "at the recording's start".to_string(),
        n => format!("after change {n}"),
    };
    let later = match history.len() - 1 - index {
        0 => String::new(),
        n => format!(
            "; it changed {n} more time{} (--config-index {}..={})",
            if n == 1 { "" } else { "s" },
            index + 1,
            history.len() - 1
        ),
    };
    if out == Path::new("-") {
        let mut stdout = std::io::stdout().lock();
        stdout.write_all(text.as_bytes())?;
        stdout.flush()?;
        rig_runtime::say!("rigctl: rigd's configuration {which}{later}");
    } else {
        std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))?;
        println!(
            "{}: rigd's configuration {which} ({} lines){later}",
            out.display(),
            text.lines().count()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::testing::{Item, recording, snapshot_of, temp_path};
    use rig_control::Config;
    use rig_protocol::Telemetry;

    fn args(file: &Path, out: &Path, index: usize) -> ExportArgs {
        ExportArgs {
            file: file.to_path_buf(),
            csv: None,
            config: Some(out.to_path_buf()),
            config_index: index,
        }
    }

    /// The exported text is rigd's `--print-config` byte for byte: `rigd --config` of it is
    /// the recorded configuration; `--config-index` picks a later one.
    #[test]
    fn the_configuration_exports_as_rigd_printed_it() {
        let a = Config::default();
        let mut b = Config::default();
        b.residual.min_dwell_s *= 3.0;
        let file = temp_path("export-config.mcap");
        let bytes = recording(&[
            Item::Snapshot(snapshot_of(&a, 5)),
            Item::Snapshot(snapshot_of(&b, 9)),
        ]);
        std::fs::write(&file, bytes).unwrap();
        let out = temp_path("export-config.toml");
        run(&args(&file, &out, 0)).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        assert_eq!(text, a.to_toml());
        assert_eq!(Config::from_toml(&text).unwrap().to_toml(), a.to_toml());
        run(&args(&file, &out, 1)).unwrap();
        assert_eq!(std::fs::read_to_string(&out).unwrap(), b.to_toml());
        let e = run(&args(&file, &out, 2)).unwrap_err().to_string();
        assert!(
            e.contains("no configuration 2") && e.contains("0..=1"),
            "{e}"
        );
    }

    /// An old recording exports its CSV as before, and says it holds no configuration.
    #[test]
    fn a_recording_without_configuration_says_so() {
        let file = temp_path("export-none.mcap");
        let tel = Telemetry {
            seq: 3,
            ..Default::default()
        };
        std::fs::write(&file, recording(&[Item::Telemetry(tel)])).unwrap();
        let e = run(&args(&file, &temp_path("none.toml"), 0)).unwrap_err();
        assert!(format!("{e:#}").ends_with(NO_CONFIG), "{e:#}");
        let dir = temp_path("export-none-csv");
        let csv = ExportArgs {
            csv: Some(dir.to_path_buf()),
            config: None,
            ..args(&file, &dir, 0)
        };
        run(&csv).unwrap();
        let rows = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
        assert_eq!(rows.lines().count(), 2);
        assert!(rows.lines().nth(1).unwrap().starts_with("3,"));
    }
}
