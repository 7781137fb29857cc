//! `rigctl plot FILE.mcap -o FILE.png|svg`: the time history (base and mass acceleration,
//! estimated displacement) with the coils-off periods shaded, the phase plane `(v, v̇)` of
//! fig. 4.5, and the energy per cycle.

use std::path::Path;

use anyhow::{Result, bail};
use rig_plot::{Panel, Series};
use rig_protocol::{CoilState, SimTruth, Telemetry};

use crate::mcapfmt::Recording;

/// At most `n` points of `(t, y)`, keeping each bucket's min and max so peaks survive.
pub fn decimate(points: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
    if points.len() <= n || n < 4 {
        return points.to_vec();
    }
    let per = points.len().div_ceil(n / 2);
    let mut out = Vec::with_capacity(n + 2);
    for chunk in points.chunks(per) {
        let (mut lo, mut hi) = (chunk[0], chunk[0]);
        for &p in chunk {
            if p.1 < lo.1 {
                lo = p;
            }
            if p.1 > hi.1 {
                hi = p;
            }
        }
        if lo.0 <= hi.0 {
            out.push(lo);
            out.push(hi);
        } else {
            out.push(hi);
            out.push(lo);
        }
    }
    out
}

/// Intervals (s) where the commanded coils were off.
pub fn coil_off_intervals(tel: &[Telemetry], t0: u64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start: Option<f64> = None;
    for t in tel {
        let ts = (t.t_ns - t0) as f64 * 1e-9;
        let off = t.coil_state == CoilState::Off as u32;
        match (off, start) {
            (true, None) => start = Some(ts),
            (false, Some(s)) => {
                out.push((s, ts));
                start = None;
            }
            _ => {}
        }
    }
    if let (Some(s), Some(last)) = (start, tel.last()) {
        out.push((s, (last.t_ns - t0) as f64 * 1e-9));
    }
    out
}

/// Energy `V` at each positive displacement peak (one value per cycle), (t s, mJ).
pub fn energy_per_cycle(tel: &[Telemetry], t0: u64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for w in tel.windows(2) {
        if w[0].mass_vel_mps > 0.0 && w[1].mass_vel_mps <= 0.0 && w[1].rel_disp_m > 0.0 {
            out.push(((w[1].t_ns - t0) as f64 * 1e-9, w[1].energy_j * 1e3));
        }
    }
    out
}

pub fn run(file: &Path, out: &Path) -> Result<()> {
    let rec = Recording::load(file)?;
    let tel: Vec<Telemetry> = rec.decoded();
    if tel.is_empty() {
        bail!(
            "{}: no telemetry in this recording (was rigd running?)",
            file.display()
        );
    }
    let truth: Vec<SimTruth> = rec.decoded();
    let t0 = tel[0].t_ns;
    let ts = |t: u64| (t.saturating_sub(t0)) as f64 * 1e-9;
    let shade = coil_off_intervals(&tel, t0);
    let series = |f: &dyn Fn(&Telemetry) -> f64| -> Vec<(f64, f64)> {
        decimate(
            &tel.iter().map(|t| (ts(t.t_ns), f(t))).collect::<Vec<_>>(),
            6000,
        )
    };
    let mut accel = Panel::new("acceleration", "time (s)", "m/s²")
        .with(Series::line("base", series(&|t| t.base_accel_mps2)))
        .with(Series::line("mass", series(&|t| t.mass_accel_mps2)));
    accel.shaded = shade.clone();
    accel.shaded_label = "coils off".into();
    let mut disp = Panel::new("displacement of the mass", "time (s)", "mm").with(Series::line(
        "estimated v",
        series(&|t| t.mass_disp_m * 1e3),
    ));
    if !truth.is_empty() {
        let pts: Vec<(f64, f64)> = truth
            .iter()
            .filter(|x| x.t_ns >= t0)
            .map(|x| (ts(x.t_ns), x.disp_m * 1e3))
            .collect();
        disp = disp.with(Series::dashed("true v (simulator)", decimate(&pts, 6000)));
    }
    disp.shaded = shade;
    disp.shaded_label = "coils off".into();
    let stride = (tel.len() / 20_000).max(1);
    let phase: Vec<(f64, f64)> = tel
        .iter()
        .step_by(stride)
        .map(|t| (t.rel_disp_m * 1e3, (t.mass_vel_mps - t.base_vel_mps) * 1e3))
        .collect();
    let phase = Panel::new("phase plane (fig. 4.5)", "v (mm)", "v̇ (mm/s)")
        .with(Series::line("trajectory", phase));
    let energy = Panel::new(
        "energy per cycle",
        "time (s)",
        "V at the positive peak (mJ)",
    )
    .with(Series::points("V", energy_per_cycle(&tel, t0)));
    rig_plot::render(out, &[accel, disp, phase, energy], 1, 1200, 1800)?;
    println!(
        "{}: {} telemetry samples, plot written",
        out.display(),
        tel.len()
    );
    Ok(())
}
