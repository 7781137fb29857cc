//! `rigctl export FILE.mcap --csv DIR`: one CSV file per recorded stream, with a header row
//! of field names (units in the names), for MATLAB, pandas or a spreadsheet.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

use crate::mcapfmt::{Recording, Stream};

pub fn run(file: &Path, dir: &Path) -> Result<()> {
    let rec = Recording::load(file)?;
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
