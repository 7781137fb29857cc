//! `rigctl analyze`: the numbers a lab reports from recordings.
//!
//! - one recording: maximax absolute and relative displacement and absolute acceleration,
//!   the residual ζ_eq from the peaks (4.11, 4.13), and the SRS of the base pulse (Smallwood
//!   ramp-invariant filter, as ISO 18431-4);
//! - `--on FILE --off FILE`, recordings of broadband excitation with the coils held on and
//!   off: transmissibility (Welch H1, Hann, 50 % overlap), natural frequencies, half-power
//!   damping (5.2) and σ from (5.1): the identification of chapter 5;
//! - with each, the configuration rigd ran with, as the recording holds it (rigctl record
//!   reads it from rigd's snapshots), and its changes during the recording.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use rig_analysis::{
    DecayOptions, DecayPeaks, SrsOptions, WelchOptions, log_decrement, log_frequencies, maximax,
    shock_response_spectrum, sigma_from_frequencies, transmissibility,
};
use rig_control::config::{flat_values, value_changes};
use rig_protocol::{AccelSample, SimTruth, Stage, Telemetry};
use serde_json::{Value, json};

use crate::export::NO_CONFIG;
use crate::mcapfmt::Recording;

#[derive(Debug, clap::Args, Clone)]
pub struct AnalyzeArgs {
    /// A recording (rigctl record) of a shock and its residual vibration.
    pub file: Option<PathBuf>,
    /// Broadband recording with the coils held on (chapter-5 identification).
    #[arg(long, requires = "off")]
    pub on: Option<PathBuf>,
    /// Broadband recording with the coils held off.
    #[arg(long, requires = "on")]
    pub off: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Damping ratio of the SRS oscillators.
    #[arg(long, default_value_t = 0.05)]
    pub srs_zeta: f64,
    /// SRS frequency range, Hz.
    #[arg(long, default_value_t = 2.0)]
    pub srs_fmin: f64,
    #[arg(long, default_value_t = 500.0)]
    pub srs_fmax: f64,
    /// Welch segment length for the transmissibility, s (frequency resolution 1/T).
    #[arg(long, default_value_t = 4.0)]
    pub segment: f64,
}

fn dt_of(t_ns: &[u64]) -> Result<f64> {
    if t_ns.len() < 3 {
        bail!("too few samples");
    }
    let d = (t_ns[t_ns.len() - 1] - t_ns[0]) as f64 * 1e-9 / (t_ns.len() - 1) as f64;
    if d <= 0.0 {
        bail!("sample times do not increase");
    }
    Ok(d)
}

/// The base channel of a recording: the samples if it has them, else the telemetry.
struct BaseSeries {
    base: Vec<f64>,
    times: Vec<u64>,
    dt: f64,
}

impl BaseSeries {
    fn of(accel: &[AccelSample], tel: &[Telemetry]) -> Result<Self> {
        let (base, times): (Vec<f64>, Vec<u64>) = if !accel.is_empty() {
            accel.iter().map(|s| (s.base_accel_mps2, s.t_ns)).unzip()
        } else {
            tel.iter().map(|t| (t.base_accel_mps2, t.t_ns)).unzip()
        };
        let dt = dt_of(&times)?;
        Ok(Self { base, times, dt })
    }
}

/// The controller's shock stage, as indices into the telemetry: (start, end).
fn shock_stage(tel: &[Telemetry]) -> (Option<usize>, Option<usize>) {
    let start = tel.iter().position(|t| t.stage == Stage::Shock as u32);
    let end = start.and_then(|s| {
        tel[s..]
            .iter()
            .position(|t| t.stage != Stage::Shock as u32)
            .map(|e| s + e)
    });
    (start, end)
}

/// ζ_eq of the residual decay (4.11, 4.13) from the relative displacement after the pulse
/// (simulator truth if recorded, the controller's estimate otherwise). The residual phase
/// starts once the base is quiet: after the controller's shock stage and after the last base
/// acceleration above 10 % of its peak, plus 10 ms.
fn residual_decay(
    series: &BaseSeries,
    tel: &[Telemetry],
    truth: &[SimTruth],
    t_onset: u64,
    t_end: Option<u64>,
) -> Value {
    let (disp, disp_t, source): (Vec<f64>, Vec<u64>, &str) = if !truth.is_empty() {
        let (d, t) = truth
            .iter()
            .map(|x| (x.disp_m - x.base_disp_m, x.t_ns))
            .unzip();
        (d, t, "simulator truth")
    } else {
        let (d, t) = tel.iter().map(|x| (x.rel_disp_m, x.t_ns)).unzip();
        (d, t, "controller estimate")
    };
    if disp.len() <= 100 {
        return Value::Null;
    }
    let peak_base = maximax(&series.base);
    let last_loud = series
        .base
        .iter()
        .rposition(|v| v.abs() >= 0.1 * peak_base)
        .map_or(t_onset, |i| series.times[i]);
    let start_t = t_end.unwrap_or(t_onset).max(last_loud) + 10_000_000;
    let i0 = disp_t.iter().position(|&t| t >= start_t).unwrap_or(0);
    let d_dt = dt_of(&disp_t).unwrap_or(series.dt);
    let options = DecayOptions {
        peaks: DecayPeaks::Positive,
        min_relative_amplitude: 0.05,
        ..Default::default()
    };
    match log_decrement(&disp[i0..], d_dt, &options) {
        Ok(d) => json!({
            "source": source,
            "zeta_eq": d.zeta,
            "zeta_eq_fit": d.zeta_fit,
            "decay_ratio_per_cycle": 1.0 / d.mean_decay_ratio,
            "peaks_used": d.n_peaks,
            "natural_frequency_hz": d.natural_frequency,
        }),
        Err(e) => json!({"source": source, "error": e.to_string()}),
    }
}

/// The SRS of the base pulse (Smallwood) and its peak.
fn srs_json(series: &BaseSeries, a: &AnalyzeArgs) -> Result<Value> {
    let freqs = log_frequencies(a.srs_fmin, a.srs_fmax.min(0.1 / series.dt), 12.0)?;
    let options = SrsOptions {
        zeta: a.srs_zeta,
        ..Default::default()
    };
    let srs = shock_response_spectrum(&series.base, series.dt, &freqs, &options)?;
    let peak = srs
        .iter()
        .copied()
        .fold(None::<rig_analysis::SrsPoint>, |m, p| match m {
            Some(q) if q.maximax >= p.maximax => Some(q),
            _ => Some(p),
        });
    Ok(json!({
        "zeta": a.srs_zeta,
        "peak": peak.map(|p| json!({"frequency_hz": p.frequency, "maximax_mps2": p.maximax})),
        "points": srs.iter().map(|p| json!([p.frequency, p.primary, p.residual, p.maximax])).collect::<Vec<_>>(),
        "columns": ["frequency_hz", "primary_mps2", "residual_mps2", "maximax_mps2"],
    }))
}

/// Maximax of what was measured, what the controller estimated and, if simulated, the truth.
fn maximax_json(accel: &[AccelSample], tel: &[Telemetry], truth: &[SimTruth]) -> Value {
    let max_abs = |v: &mut dyn Iterator<Item = f64>| v.map(f64::abs).fold(0.0, f64::max);
    let mut out = json!({
        // The measured channel may hold a corrupt sample: maximax reports NaN rather than
        // a finite maximum that hides it.
        "measured_abs_accel_mps2": if accel.is_empty() { Value::Null } else { json!(maximax(&accel.iter().map(|s| s.mass_accel_mps2).collect::<Vec<_>>())) },
        "estimated_abs_disp_m": if tel.is_empty() { Value::Null } else { json!(max_abs(&mut tel.iter().map(|t| t.mass_disp_m))) },
        "estimated_rel_disp_m": if tel.is_empty() { Value::Null } else { json!(max_abs(&mut tel.iter().map(|t| t.rel_disp_m))) },
    });
    if !truth.is_empty() {
        out["true_abs_accel_mps2"] = json!(max_abs(&mut truth.iter().map(|x| x.accel_mps2)));
        out["true_abs_disp_m"] = json!(max_abs(&mut truth.iter().map(|x| x.disp_m)));
        out["true_rel_disp_m"] =
            json!(max_abs(&mut truth.iter().map(|x| x.disp_m - x.base_disp_m)));
    }
    out
}

/// The configuration rigd ran with, as the recording holds it: the text at the start (and
/// its values, for scripts), every change, at seconds from `t0_ns` (the first sample's
/// time), and what kept snapshots from giving it.
pub fn config_json(rec: &Recording, t0_ns: Option<u64>) -> Value {
    let history = rec.config_history();
    let unreadable: Vec<&str> = rec
        .configs()
        .iter()
        .filter_map(|c| c.toml.as_ref().err().map(String::as_str))
        .collect();
    let snapshots = rec.snapshots().len();
    let Some(&(_, first)) = history.first() else {
        return json!({
            "recorded": false,
            "snapshots": snapshots,
            "note": NO_CONFIG,
            "unreadable": unreadable,
        });
    };
    let offset_s = |t: u64| t0_ns.map(|t0| (t as f64 - t0 as f64) * 1e-9);
    let changes: Vec<Value> = history
        .windows(2)
        .map(|w| {
            let changed: Vec<Value> = value_changes(w[0].1, w[1].1)
                .into_iter()
                .map(|(key, from, to)| json!({"key": key, "from": from, "to": to}))
                .collect();
            json!({
                "log_time_ns": w[1].0,
                "offset_s": offset_s(w[1].0),
                "changed": changed,
                "toml": w[1].1,
            })
        })
        .collect();
    let values = first
        .parse::<toml::Table>()
        .ok()
        .and_then(|t| serde_json::to_value(t).ok())
        .unwrap_or(Value::Null);
    json!({
        "recorded": true,
        "snapshots": snapshots,
        "toml": first,
        "values": values,
        "changes": changes,
        "unreadable": unreadable,
    })
}

/// The first sample's time of a recording, ns: samples if it has them, else telemetry.
fn first_sample_ns(accel: &[AccelSample], tel: &[Telemetry]) -> Option<u64> {
    accel
        .first()
        .map(|s| s.t_ns)
        .or_else(|| tel.first().map(|t| t.t_ns))
}

/// The analysis of one shock recording, as JSON.
pub fn shock(path: &std::path::Path, a: &AnalyzeArgs) -> Result<Value> {
    let rec = Recording::load(path)?;
    let accel: Vec<AccelSample> = rec.decoded();
    let tel: Vec<Telemetry> = rec.decoded();
    let truth: Vec<SimTruth> = rec.decoded();
    if accel.is_empty() && tel.is_empty() {
        bail!(
            "{}: no samples or telemetry in this recording",
            path.display()
        );
    }
    let series = BaseSeries::of(&accel, &tel)?;
    let (shock_start, shock_end) = shock_stage(&tel);
    let peak_base = maximax(&series.base);
    let onset_idx = series
        .base
        .iter()
        .position(|v| v.abs() > 0.2 * peak_base)
        .unwrap_or(0);
    let t_onset = series.times[onset_idx];
    let t_end = shock_end.map(|e| tel[e].t_ns);
    let shock_stage_s = match (shock_start, shock_end) {
        (Some(s), Some(e)) => json!((tel[e].t_ns - tel[s].t_ns) as f64 * 1e-9),
        _ => Value::Null,
    };
    Ok(json!({
        "file": path.display().to_string(),
        "rig": rec.rig,
        "samples": series.base.len(),
        "sample_rate_hz": 1.0 / series.dt,
        "pulse": {
            "peak_base_accel_mps2": peak_base,
            "onset_s": (t_onset - series.times[0]) as f64 * 1e-9,
            "shock_stage_s": shock_stage_s,
        },
        "maximax": maximax_json(&accel, &tel, &truth),
        "residual": residual_decay(&series, &tel, &truth, t_onset, t_end),
        "srs": srs_json(&series, a)?,
        "recording": rec.metadata,
        "configuration": config_json(&rec, first_sample_ns(&accel, &tel)),
    }))
}

fn identify(path: &std::path::Path, segment_s: f64) -> Result<Value> {
    let rec = Recording::load(path)?;
    let accel: Vec<AccelSample> = rec.decoded();
    if accel.len() < 1000 {
        bail!("{}: too few samples for a transmissibility", path.display());
    }
    let t: Vec<u64> = accel.iter().map(|s| s.t_ns).collect();
    let dt = dt_of(&t)?;
    let base: Vec<f64> = accel.iter().map(|s| s.base_accel_mps2).collect();
    let mass: Vec<f64> = accel.iter().map(|s| s.mass_accel_mps2).collect();
    let nperseg = ((segment_s / dt) as usize).min(base.len());
    let tr = transmissibility(
        &base,
        &mass,
        dt,
        &WelchOptions {
            nperseg,
            noverlap: None,
        },
    )
    .with_context(|| format!("{}: transmissibility", path.display()))?;
    // The rig's modes lie between 5 and 100 Hz (Table 5.1); DC and the noise floor above
    // are excluded from the peak search.
    let hp = tr.half_power(Some((5.0, 100.0)))?;
    let coh = tr.coherence[hp.peak_index];
    Ok(json!({
        "file": path.display().to_string(),
        "natural_frequency_hz": hp.f_peak,
        "peak_transmissibility": hp.peak_magnitude,
        "f1_hz": hp.f1,
        "f2_hz": hp.f2,
        "zeta_half_power": hp.zeta,
        "coherence_at_peak": coh,
        "resolution_hz": 1.0 / (nperseg as f64 * dt),
        "segments_overlap": 0.5,
        "configuration": config_json(&rec, first_sample_ns(&accel, &[])),
    }))
}

pub fn run(a: &AnalyzeArgs) -> Result<()> {
    let out = match (&a.file, &a.on, &a.off) {
        (_, Some(on), Some(off)) => {
            let on_id = identify(on, a.segment)?;
            let off_id = identify(off, a.segment)?;
            let f_on = on_id["natural_frequency_hz"].as_f64().unwrap_or(f64::NAN);
            let f_off = off_id["natural_frequency_hz"].as_f64().unwrap_or(f64::NAN);
            let mut v = json!({"coils_on": on_id, "coils_off": off_id, "sigma": sigma_from_frequencies(f_off, f_on)});
            if let Some(f) = &a.file {
                v["shock"] = shock(f, a)?;
            }
            v
        }
        (Some(f), None, None) => shock(f, a)?,
        _ => bail!("give a recording, or --on FILE --off FILE (see rigctl analyze --help)"),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print_text(&out);
    }
    Ok(())
}

/// A displacement in the unit that reads best: mm from 1 mm up, µm below.
fn disp_text(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x.abs() >= 1e-3 => format!("{:.3} mm", x * 1e3),
        Some(x) => format!("{:.1} µm", x * 1e6),
        None => "-".into(),
    }
}

/// An acceleration in m/s² and in g (9.80665 m/s²).
fn accel_text(v: &Value) -> String {
    v.as_f64().map_or("-".into(), |a| {
        format!("{a:.3} m/s² ({:.3} g)", a / rig_model::sensor::G)
    })
}

/// A duration in ms.
fn ms_text(v: &Value) -> String {
    v.as_f64()
        .map_or("-".into(), |t| format!("{:.1} ms", t * 1e3))
}

fn print_text(v: &Value) {
    let f = |v: &Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.6}"));
    if let Some(on) = v.get("coils_on") {
        let off = &v["coils_off"];
        println!("identification (chapter 5):");
        println!(
            "  coils on : f = {} Hz, ζ = {} (half power), coherence {}",
            f(&on["natural_frequency_hz"]),
            f(&on["zeta_half_power"]),
            f(&on["coherence_at_peak"])
        );
        println!(
            "  coils off: f = {} Hz, ζ = {} (half power), coherence {}",
            f(&off["natural_frequency_hz"]),
            f(&off["zeta_half_power"]),
            f(&off["coherence_at_peak"])
        );
        println!("  σ = 1 − (f_off/f_on)² = {}  (5.1)", f(&v["sigma"]));
        for (name, r) in [("coils on ", on), ("coils off", off)] {
            print!("{}", config_brief(name, &r["configuration"]));
        }
    }
    let s = if v.get("maximax").is_some() {
        v
    } else if let Some(s) = v.get("shock") {
        s
    } else {
        return;
    };
    let m = &s["maximax"];
    println!(
        "{}: {} samples at {} Hz",
        s["file"].as_str().unwrap_or(""),
        s["samples"],
        f(&s["sample_rate_hz"])
    );
    println!(
        "  base pulse: peak {}, shock stage {}",
        accel_text(&s["pulse"]["peak_base_accel_mps2"]),
        ms_text(&s["pulse"]["shock_stage_s"])
    );
    println!(
        "  maximax: abs accel {} (measured), abs disp {}, rel disp {} (estimated)",
        accel_text(&m["measured_abs_accel_mps2"]),
        disp_text(&m["estimated_abs_disp_m"]),
        disp_text(&m["estimated_rel_disp_m"])
    );
    if m.get("true_abs_accel_mps2").is_some() {
        println!(
            "  maximax (simulator truth): abs accel {}, abs disp {}, rel disp {}",
            accel_text(&m["true_abs_accel_mps2"]),
            disp_text(&m["true_abs_disp_m"]),
            disp_text(&m["true_rel_disp_m"])
        );
    }
    let r = &s["residual"];
    println!(
        "  residual ({}): ζ_eq = {}, decay per cycle {}, {} peaks",
        r["source"].as_str().unwrap_or("-"),
        f(&r["zeta_eq"]),
        f(&r["decay_ratio_per_cycle"]),
        r["peaks_used"]
    );
    let p = &s["srs"]["peak"];
    println!(
        "  SRS (ζ = {}): peak {} at {:.2} Hz",
        f(&s["srs"]["zeta"]),
        accel_text(&p["maximax_mps2"]),
        p["frequency_hz"].as_f64().unwrap_or(f64::NAN)
    );
    print!("{}", config_text(&s["configuration"]));
}

/// The line of width at most this that a section's values are wrapped to.
const CONFIG_WIDTH: usize = 100;

/// The recorded configuration as text: one line per section with its `key = value`s
/// (wrapped), then each change by key, then what kept snapshots from giving it.
pub fn config_text(c: &Value) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let snapshots = c["snapshots"].as_u64().unwrap_or(0);
    let Some(text) = c["toml"].as_str() else {
        let _ = writeln!(
            out,
            "  configuration: {}{}",
            c["note"].as_str().unwrap_or(NO_CONFIG),
            match snapshots {
                0 => String::new(),
                n => format!("; none of its {n} snapshots gave it"),
            }
        );
        return out + &unreadable_text(c);
    };
    let _ = writeln!(
        out,
        "  configuration at the start, from {snapshots} snapshots (rigctl export --config \
         writes it):"
    );
    match flat_values(text).context("the recorded configuration") {
        Ok(values) => {
            let mut sections: Vec<(&str, Vec<String>)> = Vec::new();
            for (key, value) in &values {
                let (section, name) = key.rsplit_once('.').unwrap_or(("", key));
                let item = format!("{name} = {value}");
                match sections.last_mut() {
                    Some((s, items)) if *s == section => items.push(item),
                    _ => sections.push((section, vec![item])),
                }
            }
            for (section, items) in sections {
                let mut line = format!("    [{section}]");
                for (i, item) in items.iter().enumerate() {
                    let sep = if i == 0 { " " } else { ", " };
                    if line.len() + sep.len() + item.len() > CONFIG_WIDTH && i > 0 {
                        let _ = writeln!(out, "{line},");
                        line = format!("      {item}");
                    } else {
                        line = format!("{line}{sep}{item}");
                    }
                }
                let _ = writeln!(out, "{line}");
            }
        }
        // Not TOML this build reads: shown as recorded.
        Err(_) => {
            for line in text.lines() {
                let _ = writeln!(out, "    {line}");
            }
        }
    }
    for ch in c["changes"].as_array().into_iter().flatten() {
        let at = ch["offset_s"]
            .as_f64()
            .map_or(format!("log time {} ns", ch["log_time_ns"]), |t| {
                format!("{t:.3} s")
            });
        let what: Vec<String> = ch["changed"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|k| {
                let side = |v: &Value| v.as_str().unwrap_or("(none)").to_string();
                format!(
                    "{} {} → {}",
                    k["key"].as_str().unwrap_or("?"),
                    side(&k["from"]),
                    side(&k["to"])
                )
            })
            .collect();
        let _ = writeln!(out, "  configuration changed at {at}: {}", what.join(", "));
    }
    out + &unreadable_text(c)
}

/// One line per recording of an identification: whether it holds its configuration.
fn config_brief(name: &str, c: &Value) -> String {
    let snapshots = c["snapshots"].as_u64().unwrap_or(0);
    let what = if c["recorded"].as_bool() == Some(true) {
        let changes = c["changes"].as_array().map_or(0, Vec::len);
        format!(
            "configuration recorded ({snapshots} snapshots, {changes} change{})",
            if changes == 1 { "" } else { "s" }
        )
    } else {
        NO_CONFIG.to_string()
    };
    format!("  {name}: {what}\n") + &unreadable_text(c)
}

/// Snapshots the configuration could not be read from, if any.
fn unreadable_text(c: &Value) -> String {
    match c["unreadable"].as_array().map(Vec::as_slice) {
        Some([first, rest @ ..]) => format!(
            "  {} configuration record{} unreadable, first: {}\n",
            rest.len() + 1,
            if rest.is_empty() { "" } else { "s" },
            first.as_str().unwrap_or("?")
        ),
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn engineering_units() {
        assert_eq!(disp_text(&json!(0.000342)), "342.0 µm");
        assert_eq!(disp_text(&json!(0.0123)), "12.300 mm");
        assert_eq!(disp_text(&Value::Null), "-");
        assert_eq!(accel_text(&json!(14.981898)), "14.982 m/s² (1.528 g)");
        assert_eq!(ms_text(&json!(0.025)), "25.0 ms");
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;
    use crate::record::testing::{Item, TempPath, recording, snapshot_of, temp_path};
    use rig_control::Config;

    /// 2 s at 1 kHz of a half-sine base pulse and a decaying mass, with rigd's snapshots in
    /// it (the second after an operator's change) or without.
    fn shock_recording(name: &str, snapshots: bool) -> TempPath {
        let a = Config::default();
        let mut b = Config::default();
        b.residual.hysteresis = 0.125;
        let mut items = Vec::new();
        for seq in 0..2000u64 {
            let t = seq as f64 * 1e-3;
            let base = if (0.2..0.22).contains(&t) {
                50.0 * (std::f64::consts::PI * (t - 0.2) / 0.02).sin()
            } else {
                0.0
            };
            let mass =
                (-(t - 0.2).max(0.0) * 3.0).exp() * (2.0 * std::f64::consts::PI * 8.0 * t).sin();
            items.push(Item::Accel(AccelSample {
                seq,
                t_ns: (seq + 1) * 1_000_000,
                base_accel_mps2: base,
                mass_accel_mps2: mass,
                ..Default::default()
            }));
            if snapshots && seq == 100 {
                items.push(Item::Snapshot(snapshot_of(&a, 100)));
            }
            if snapshots && seq == 1500 {
                items.push(Item::Snapshot(snapshot_of(&b, 1500)));
            }
        }
        let path = temp_path(name);
        std::fs::write(&path, recording(&items)).unwrap();
        path
    }

    fn args(file: &std::path::Path) -> AnalyzeArgs {
        AnalyzeArgs {
            file: Some(file.to_path_buf()),
            on: None,
            off: None,
            json: true,
            srs_zeta: 0.05,
            srs_fmin: 2.0,
            srs_fmax: 500.0,
            segment: 4.0,
        }
    }

    #[test]
    fn analyze_shows_the_recorded_configuration_and_its_changes() {
        let file = shock_recording("analyze-config.mcap", true);
        let v = shock(&file, &args(&file)).unwrap();
        let c = &v["configuration"];
        assert_eq!(c["recorded"], true, "{c:#}");
        assert_eq!(c["snapshots"], 2);
        assert_eq!(c["toml"], Config::default().to_toml());
        assert_eq!(
            c["values"]["residual"]["hysteresis"],
            Config::default().residual.hysteresis
        );
        let change = &c["changes"][0];
        // At the snapshot's last sample, 1.5 s after the first sample.
        assert!(
            (change["offset_s"].as_f64().unwrap() - 1.499).abs() < 1e-9,
            "{change:#}"
        );
        assert_eq!(
            change["changed"],
            json!([{"key": "residual.hysteresis",
                "from": Config::default().residual.hysteresis.to_string(), "to": "0.125"}])
        );
        assert!(v["recording"].get("toml").is_none());
        let text = config_text(c);
        assert!(text.contains("configuration at the start"), "{text}");
        assert!(text.contains("    [residual] "), "{text}");
        let h = Config::default().residual.hysteresis;
        assert!(text.contains(&format!("hysteresis = {h}")), "{text}");
        assert!(
            text.contains(&format!(
                "configuration changed at 1.499 s: residual.hysteresis {h} → 0.125"
            )),
            "{text}"
        );
        assert!(
            text.lines().all(|l| l.chars().count() <= CONFIG_WIDTH + 20),
            "{text}"
        );
    }

    #[test]
    fn analyze_of_a_recording_without_configuration_says_so() {
        let file = shock_recording("analyze-none.mcap", false);
        let v = shock(&file, &args(&file)).unwrap();
        let c = &v["configuration"];
        assert_eq!(
            (&c["recorded"], &c["snapshots"], &c["note"]),
            (&json!(false), &json!(0), &json!(NO_CONFIG))
        );
        assert_eq!(config_text(c), format!("  configuration: {NO_CONFIG}\n"));
        assert!(v["samples"].as_u64().unwrap() == 2000);
    }

    #[test]
    fn configuration_values_flatten_by_section() {
        let v = flat_values("a = 1\n[s]\nx = \"y\"\n[s.t]\nz = [1, 2]\n").unwrap();
        let v: Vec<(&str, &str)> = v.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        assert_eq!(v, [("a", "1"), ("s.t.z", "[1, 2]"), ("s.x", "\"y\"")]);
        assert_eq!(
            value_changes("[s]\nx = 1\ny = 2\n", "[s]\nx = 1\ny = 3\nw = 4\n"),
            [
                ("s.w".to_string(), None, Some("4".to_string())),
                (
                    "s.y".to_string(),
                    Some("2".to_string()),
                    Some("3".to_string())
                )
            ]
        );
    }
}
