//! `plant-sim sweep …`: the model studies as CSV on stdout, optionally drawn like the thesis's
//! figures. Column names and flags are an interface users' scripts rely on.

use crate::closed_loop::{Case, Row, Start, SweepBase, run_case};
use crate::shard;
use rig_control::config::EstimatorKind;
use rig_model::ResidualForm;
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use rig_model::Preset;
use rig_model::pulse::Shape;
use rig_model::studies::{self, Damping, Model};
use rig_plot::{Panel, Series};

/// A list of values: `a,b,c` or `start:stop:step` (stop included).
#[derive(Debug, Clone, PartialEq)]
pub struct List(pub Vec<f64>);

impl std::str::FromStr for List {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let num = |t: &str| -> Result<f64, String> {
            let v: f64 = t
                .trim()
                .parse()
                .map_err(|_| format!("{t:?} is not a number"))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!("{t:?} is not finite"))
            }
        };
        if s.contains(':') {
            let parts: Vec<&str> = s.split(':').collect();
            if parts.len() != 3 {
                return Err(format!("{s:?}: a range is start:stop:step"));
            }
            let (a, b, step) = (num(parts[0])?, num(parts[1])?, num(parts[2])?);
            if step <= 0.0 || b < a {
                return Err(format!("{s:?}: need start <= stop and step > 0"));
            }
            let n = ((b - a) / step + 1e-9).floor() as usize + 1;
            if n > 100_000 {
                return Err(format!("{s:?}: {n} values is too many (at most 100000)"));
            }
            Ok(List((0..n).map(|i| a + i as f64 * step).collect()))
        } else {
            let v = s.split(',').map(num).collect::<Result<Vec<_>, _>>()?;
            if v.is_empty() {
                return Err("empty list".into());
            }
            Ok(List(v))
        }
    }
}

/// `plant-sim sweep`: one study, or a shard of its grid.
#[derive(Debug, Args)]
pub struct SweepCmd {
    /// Compute only the I-th of N shares of the grid (every N-th point from the I-th), as
    /// one task of a cluster's job array; `plant-sim merge` joins the N shards' CSVs into
    /// the whole sweep's, byte for byte. No --plot with it: draw from the whole grid.
    #[arg(long, global = true, value_name = "I/N")]
    pub shard: Option<crate::shard::Shard>,
    #[command(subcommand)]
    pub study: Sweep,
}

#[derive(Debug, Subcommand)]
pub enum Sweep {
    /// Passive SDOF shock response spectrum (figs 2.5-2.9). Columns:
    /// tau_hat,primary,residual,maximax
    Srs(SrsArgs),
    /// Shock stage (3.3): switched over passive maximax (figs 3.6-3.10, 3.22-3.25). Columns:
    /// tau_hat,sigma,delay1,delay2,abs_disp_ratio,rel_disp_ratio,abs_accel_ratio
    Shock(ShockArgs),
    /// Residual on-off law (4.3): decay and equivalent damping (figs 4.11, 4.13, 4.20).
    /// Columns: sigma,zeta,decay_ratio_per_cycle,zeta_eq,zeta_eq_theory
    Residual(ResidualArgs),
    /// Compound model: energy dissipated by one impact (4.38, figs 4.18-4.21). Columns:
    /// omega,sigma,mu,energy_dissipated_pct,energy_dissipated_pct_theory
    Impact(ImpactArgs),
    /// Largest switching delay before the on-off law goes unstable (App. D, fig. E2).
    /// Columns: sigma,max_stable_delay_over_tm
    DelayStability(DelayArgs),
    /// The real controller pipeline (rig-control) in closed loop with the exact plant, over
    /// a grid of plant actuation delay, sensor noise, estimator, law, preset and noise seed:
    /// the robustness envelope. Columns: preset,model,estimator,law,noise_g_rms,
    /// delay_over_limit,delay_s,delay_limit_s,zeta,switches,end_stage,fault,fault_t_s,
    /// measured_delay_s,sensor_alarms (and seed, with --seeds)
    ClosedLoop(Box<ClosedLoopArgs>),
    /// The rig under a sustained base forcing (beyond the thesis): steady response to sine
    /// dwells from --from to --to Hz (or to random vibration, --random), passive stiff,
    /// passive soft and with the real controller in closed loop. Columns: f_hz,on_um,off_um,
    /// controlled_um,on_accel_mps2,off_accel_mps2,controlled_accel_mps2,switches,fault
    Transmissibility(Box<crate::transmissibility::TransmissibilityArgs>),
}

#[derive(Debug, Args)]
pub struct PlotArg {
    /// Also draw the sweep like the thesis's figure (.png or .svg).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct SrsArgs {
    /// versed-sine, half-sine or rectangular (unit pulse; response normalised by it).
    #[arg(long)]
    pub pulse: String,
    /// Pulse duration over natural period, τ/T: LIST.
    #[arg(long, value_name = "LIST")]
    pub tau_hat: List,
    /// Viscous damping ratio ζ.
    #[arg(long, default_value_t = 0.0)]
    pub zeta: f64,
    #[command(flatten)]
    pub plot: PlotArg,
}

#[derive(Debug, Args)]
pub struct ShockArgs {
    /// simple or compound.
    #[arg(long, default_value = "simple")]
    pub model: String,
    /// Stiffness ratio σ = Δk/k: LIST (taken from --preset when given).
    #[arg(long, value_name = "LIST")]
    pub sigma: Option<List>,
    /// τ/T of the versed-sine pulse, T the coils-on period: LIST.
    #[arg(long, value_name = "LIST")]
    pub tau_hat: List,
    /// Switch-off delay after the onset, Δ1 = Δt1/τ: LIST.
    #[arg(long, value_name = "LIST", default_value = "0")]
    pub delay1: List,
    /// Switch-on delay after the pulse, Δ2 = Δt2/τ: LIST.
    #[arg(long, value_name = "LIST", default_value = "0")]
    pub delay2: List,
    /// Compound model: frequency ratio Ω = ω_s/ω_p (μ from 4.43).
    #[arg(long, default_value_t = 3.0)]
    pub omega: f64,
    /// Damping ratio ζ = c/2√(km), the damper fixed in both states (3.3.4).
    #[arg(long, default_value_t = 0.0, conflicts_with = "preset")]
    pub zeta: f64,
    /// Use a rig preset's σ and its measured ζ_on, ζ_off (Table 5.1) instead of --sigma/--zeta.
    #[arg(long)]
    pub preset: Option<String>,
    #[command(flatten)]
    pub plot: PlotArg,
}

#[derive(Debug, Args)]
pub struct ResidualArgs {
    #[arg(long, default_value = "simple")]
    pub model: String,
    /// σ: LIST.
    #[arg(long, value_name = "LIST")]
    pub sigma: List,
    /// Passive damping ratio ζ (fixed damper): LIST.
    #[arg(long, value_name = "LIST", default_value = "0")]
    pub zeta: List,
    /// Compound model: Ω.
    #[arg(long, default_value_t = 3.0)]
    pub omega: f64,
    #[command(flatten)]
    pub plot: PlotArg,
}

#[derive(Debug, Args)]
pub struct ImpactArgs {
    /// Frequency ratio Ω = ω_s/ω_p: LIST (odd integers reconnect at the equilibrium).
    #[arg(long, value_name = "LIST")]
    pub omega: List,
    /// σ: LIST.
    #[arg(long, value_name = "LIST")]
    pub sigma: List,
    #[command(flatten)]
    pub plot: PlotArg,
}

#[derive(Debug, Args)]
pub struct DelayArgs {
    /// σ: LIST.
    #[arg(long, value_name = "LIST")]
    pub sigma: List,
    #[command(flatten)]
    pub plot: PlotArg,
}

#[derive(Debug, Args)]
pub struct ClosedLoopArgs {
    /// Rig presets of Table 5.1 (the plant and, unless --model fixes it, the model): LIST of
    /// names, comma separated.
    #[arg(long, default_value = "nylon-12v")]
    pub preset: String,
    /// Plant actuation delay over the App. D limit of its preset: LIST (unknown to rigd).
    #[arg(long, value_name = "LIST", default_value = "0:1.5:0.075")]
    pub delay: List,
    /// Sensor noise, g rms: LIST.
    #[arg(long, value_name = "LIST", default_value = "0.003")]
    pub noise: List,
    /// Estimators: observer, integrator (comma separated).
    #[arg(long, default_value = "observer,integrator")]
    pub estimator: String,
    /// Laws: disp-vel, accel-vel (comma separated).
    #[arg(long, default_value = "disp-vel,accel-vel")]
    pub law: String,
    /// Plant pulse (as `plant-sim run --pulse`).
    #[arg(long, default_value = "impulse")]
    pub pulse: String,
    /// Controller mode: combined, residual, shock.
    #[arg(long, default_value = "residual")]
    pub mode: String,
    /// rigd configuration (TOML) the cases start from; default: rigd's defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The controller's rig model for every plant preset (model-mismatch study): a preset
    /// name, or `config` for the --config file's [rig]. Default: each plant's own preset.
    #[arg(long, value_name = "PRESET|config")]
    pub model: Option<String>,
    /// Plant damping ratio override (both states), e.g. 0.005 for the delay study.
    #[arg(long)]
    pub zeta: Option<f64>,
    /// Length of each run, s.
    #[arg(long, default_value_t = 1.5)]
    pub duration: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Noise realisations per grid point: seeds --seed to --seed + K − 1, the innermost
    /// axis. The CSV then ends with a `seed` column, and the spread of ζ over the seeds of
    /// each point goes to stderr.
    #[arg(long, value_name = "K")]
    pub seeds: Option<u64>,
    #[command(flatten)]
    pub plot: PlotArg,
}

/// Computes `f` over `items` on all cores, keeping the order.
pub fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(items.len().max(1));
    let chunk = items.len().div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|c| s.spawn(|| c.iter().map(&f).collect::<Vec<R>>()))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("sweep worker panicked"))
            .collect()
    })
}

fn model(name: &str) -> Result<Model> {
    Model::parse(name).with_context(|| format!("--model {name:?}: use simple or compound"))
}

fn check_sigma(list: &[f64]) -> Result<()> {
    if let Some(s) = list.iter().find(|s| !(0.0..1.0).contains(*s)) {
        bail!("--sigma {s}: σ = Δk/k must be in [0, 1)");
    }
    Ok(())
}

fn check_positive(name: &str, list: &[f64]) -> Result<()> {
    if let Some(v) = list.iter().find(|v| **v <= 0.0) {
        bail!("{name} {v}: must be > 0");
    }
    Ok(())
}

fn write_csv(header: &str, rows: &[Vec<f64>]) -> Result<()> {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if let Some(l) = shard::first_line() {
        out.write_all(l.as_bytes())?;
    }
    writeln!(out, "{header}")?;
    for r in rows {
        let line: Vec<String> = r.iter().map(|v| format!("{v:.6}")).collect();
        writeln!(out, "{}", line.join(","))?;
    }
    out.flush()?;
    Ok(())
}

fn plot(path: &Option<PathBuf>, panels: Vec<Panel>) -> Result<()> {
    if let Some(p) = path {
        let h = 420 * panels.len() as u32;
        rig_plot::render(p, &panels, 1, 900, h)?;
        rig_runtime::say!("plot written to {}", p.display());
    }
    Ok(())
}

/// Groups rows by the value in column `key` into series of (column x, column y).
fn series_by(rows: &[Vec<f64>], key: usize, x: usize, y: usize, label: &str) -> Vec<Series> {
    let mut keys: Vec<f64> = Vec::new();
    for r in rows {
        if !keys.iter().any(|k| (k - r[key]).abs() < 1e-12) {
            keys.push(r[key]);
        }
    }
    keys.iter()
        .map(|k| {
            Series::line(
                format!("{label} = {k}"),
                rows.iter()
                    .filter(|r| (r[key] - k).abs() < 1e-12)
                    .map(|r| (r[x], r[y]))
                    .collect(),
            )
        })
        .collect()
}

/// A panel of simulated curves (column `sim`) with the theory's (column `theory`) dashed,
/// one pair per value of column `key`, against column `x`.
fn sim_vs_theory(
    title: &str,
    y_label: &str,
    rows: &[Vec<f64>],
    cols: (usize, usize, usize, usize),
    labels: (&str, &str),
) -> Panel {
    let (key, x, sim, theory) = cols;
    let mut p = Panel::new(title, "σ", y_label);
    p.series = series_by(rows, key, x, sim, labels.0);
    p.series.extend(
        series_by(rows, key, x, theory, labels.1)
            .into_iter()
            .map(|s| Series {
                style: rig_plot::Style::Dashed,
                ..s
            }),
    );
    p
}

/// Runs a study (its shard with `--shard`): CSV on stdout.
pub fn run(cmd: SweepCmd) -> Result<()> {
    if let Some(s) = cmd.shard {
        if draws(&cmd.study) {
            bail!("--shard {s} with --plot: a shard holds part of the grid; draw the whole sweep");
        }
        let args: Vec<String> = std::env::args().skip(1).collect();
        shard::set(s, &args);
    }
    match cmd.study {
        Sweep::Srs(a) => srs(a),
        Sweep::Shock(a) => shock(a),
        Sweep::Residual(a) => residual(a),
        Sweep::Impact(a) => impact(a),
        Sweep::ClosedLoop(a) => closed_loop(*a),
        Sweep::DelayStability(a) => delay_stability(a),
        Sweep::Transmissibility(a) => crate::transmissibility::run(*a),
    }
}

/// Whether the study was asked to draw its figure.
fn draws(s: &Sweep) -> bool {
    match s {
        Sweep::Srs(a) => a.plot.plot.is_some(),
        Sweep::Shock(a) => a.plot.plot.is_some(),
        Sweep::Residual(a) => a.plot.plot.is_some(),
        Sweep::Impact(a) => a.plot.plot.is_some(),
        Sweep::DelayStability(a) => a.plot.plot.is_some(),
        Sweep::ClosedLoop(a) => a.plot.plot.is_some(),
        Sweep::Transmissibility(a) => a.plot.is_some(),
    }
}

/// Passive SDOF shock response spectrum (figs 2.5-2.9).
fn srs(a: SrsArgs) -> Result<()> {
    let shape = Shape::parse(&a.pulse).with_context(|| {
        format!(
            "--pulse {:?}: use versed-sine, half-sine or rectangular",
            a.pulse
        )
    })?;
    check_positive("--tau-hat", &a.tau_hat.0)?;
    if !(0.0..1.0).contains(&a.zeta) {
        bail!("--zeta {}: must be in [0, 1)", a.zeta);
    }
    let rows: Vec<Vec<f64>> = par_map(&shard::mine(a.tau_hat.0.clone()), |&r| {
        let p = studies::srs_point(shape, r, a.zeta);
        vec![p.tau_hat, p.primary, p.residual, p.maximax]
    });
    write_csv("tau_hat,primary,residual,maximax", &rows)?;
    let col = |i: usize| rows.iter().map(|r| (r[0], r[i])).collect::<Vec<_>>();
    plot(
        &a.plot.plot,
        vec![
            Panel::new(
                &format!("SRS, {} pulse, ζ = {}", shape.name(), a.zeta),
                "τ/T",
                "response / pulse amplitude",
            )
            .with(Series::line("maximax", col(3)))
            .with(Series::dashed("residual", col(2)))
            .with(Series::line("primary", col(1))),
        ],
    )
}

/// Shock stage (3.3): switched over passive maximax (figs 3.6-3.10, 3.22-3.25).
fn shock(a: ShockArgs) -> Result<()> {
    let m = model(&a.model)?;
    let (sigmas, damping) = match &a.preset {
        Some(name) => {
            let p = Preset::parse(name)?;
            (vec![p.params().sigma()], Damping::Preset(p))
        }
        None => {
            let s = a
                .sigma
                .as_ref()
                .context("--sigma LIST is required (or --preset)")?;
            (s.0.clone(), Damping::Fixed(a.zeta))
        }
    };
    check_sigma(&sigmas)?;
    check_positive("--tau-hat", &a.tau_hat.0)?;
    if m == Model::Compound && (a.omega <= 0.0 || sigmas.contains(&0.0)) {
        bail!("the compound model needs --omega > 0 and σ > 0");
    }
    for (name, l) in [("--delay1", &a.delay1.0), ("--delay2", &a.delay2.0)] {
        if let Some(d) = l.iter().find(|d| !(0.0..=1.0).contains(*d)) {
            bail!("{name} {d}: a fraction of τ in [0, 1]");
        }
    }
    let mut cases = Vec::new();
    for &t in &a.tau_hat.0 {
        for &s in &sigmas {
            for &d1 in &a.delay1.0 {
                for &d2 in &a.delay2.0 {
                    cases.push((t, s, d1, d2));
                }
            }
        }
    }
    let rows: Vec<Vec<f64>> = par_map(&shard::mine(cases), |&(t, s, d1, d2)| {
        let p = studies::shock_point(m, s, t, d1, d2, a.omega, damping);
        vec![
            p.tau_hat,
            p.sigma,
            p.delay1,
            p.delay2,
            p.abs_disp_ratio,
            p.rel_disp_ratio,
            p.abs_accel_ratio,
        ]
    });
    write_csv(
        "tau_hat,sigma,delay1,delay2,abs_disp_ratio,rel_disp_ratio,abs_accel_ratio",
        &rows,
    )?;
    let mk = |title: &str, col: usize| {
        let mut p = Panel::new(title, "σ", "switched / passive maximax");
        p.series = series_by(&rows, 0, 1, col, "τ/T");
        p
    };
    plot(
        &a.plot.plot,
        vec![
            mk("absolute displacement (fig. 3.6)", 4),
            mk("relative displacement (fig. 3.7)", 5),
            mk("absolute acceleration (fig. 3.8)", 6),
        ],
    )
}

/// Residual on-off law (4.3): decay and equivalent damping (figs 4.11, 4.13, 4.20).
fn residual(a: ResidualArgs) -> Result<()> {
    let m = model(&a.model)?;
    check_sigma(&a.sigma.0)?;
    if let Some(z) = a.zeta.0.iter().find(|z| !(0.0..0.5).contains(*z)) {
        bail!("--zeta {z}: must be in [0, 0.5) (the law is for lightly damped rigs)");
    }
    let mut cases = Vec::new();
    for &z in &a.zeta.0 {
        for &s in &a.sigma.0 {
            cases.push((s, z));
        }
    }
    let rows: Vec<Vec<f64>> = par_map(&shard::mine(cases), |&(s, z)| {
        let p = studies::residual_point(m, s, z, a.omega);
        vec![
            p.sigma,
            p.zeta,
            p.decay_ratio_per_cycle,
            p.zeta_eq,
            p.zeta_eq_theory,
        ]
    });
    write_csv(
        "sigma,zeta,decay_ratio_per_cycle,zeta_eq,zeta_eq_theory",
        &rows,
    )?;
    let p = sim_vs_theory(
        "equivalent damping of the on-off law (figs 4.11, 4.13)",
        "ζ_eq",
        &rows,
        (1, 0, 3, 4),
        ("simulated, ζ", "theory, ζ"),
    );
    plot(&a.plot.plot, vec![p])
}

/// Compound model: energy dissipated by one impact (4.38, figs 4.18-4.21).
fn impact(a: ImpactArgs) -> Result<()> {
    check_sigma(&a.sigma.0)?;
    check_positive("--omega", &a.omega.0)?;
    check_positive("--sigma", &a.sigma.0)?;
    let mut cases = Vec::new();
    for &o in &a.omega.0 {
        for &s in &a.sigma.0 {
            cases.push((o, s));
        }
    }
    let rows: Vec<Vec<f64>> = par_map(&shard::mine(cases), |&(o, s)| {
        let p = studies::impact_point(o, s);
        vec![
            p.omega,
            p.sigma,
            p.mu,
            p.energy_dissipated_pct,
            p.energy_dissipated_pct_theory,
        ]
    });
    write_csv(
        "omega,sigma,mu,energy_dissipated_pct,energy_dissipated_pct_theory",
        &rows,
    )?;
    let p = sim_vs_theory(
        "energy dissipated at the first impact (fig. 4.19)",
        "% of the energy",
        &rows,
        (0, 1, 3, 4),
        ("simulated, Ω", "(4.38), Ω"),
    );
    plot(&a.plot.plot, vec![p])
}

/// Largest switching delay before the on-off law goes unstable (App. D, fig. E2).
fn delay_stability(a: DelayArgs) -> Result<()> {
    check_sigma(&a.sigma.0)?;
    check_positive("--sigma", &a.sigma.0)?;
    let rows: Vec<Vec<f64>> = par_map(&shard::mine(a.sigma.0.clone()), |&s| {
        vec![s, studies::max_stable_delay_over_tm(s)]
    });
    write_csv("sigma,max_stable_delay_over_tm", &rows)?;
    plot(
        &a.plot.plot,
        vec![
            Panel::new(
                "largest stable switching delay (fig. E2)",
                "σ",
                "delay / T_m",
            )
            .with(Series::line(
                "stability limit",
                rows.iter().map(|r| (r[0], r[1])).collect(),
            )),
        ],
    )
}

fn split_names(s: &str) -> Vec<String> {
    s.split(',')
        .map(|t| t.trim().to_owned())
        .filter(|t| !t.is_empty())
        .collect()
}

/// The closed-loop sweep's axes, checked: presets, estimators and residual laws.
struct LoopAxes {
    presets: Vec<String>,
    estimators: Vec<EstimatorKind>,
    laws: Vec<ResidualForm>,
}

impl LoopAxes {
    fn parse(a: &ClosedLoopArgs) -> Result<Self> {
        let mut presets = Vec::new();
        for p in split_names(&a.preset) {
            Preset::parse(&p)?;
            presets.push(p);
        }
        let mut estimators = Vec::new();
        for e in split_names(&a.estimator) {
            estimators.push(match e.as_str() {
                "observer" => EstimatorKind::Observer,
                "integrator" => EstimatorKind::Integrator,
                _ => bail!("--estimator {e:?}: use observer or integrator"),
            });
        }
        let mut laws = Vec::new();
        for l in split_names(&a.law) {
            match ResidualForm::parse(&l) {
                Some(f @ (ResidualForm::DispVel | ResidualForm::AccelVel)) => laws.push(f),
                _ => bail!("--law {l:?}: use disp-vel or accel-vel"),
            }
        }
        if let Some(d) = a.delay.0.iter().find(|d| !(0.0..=5.0).contains(*d)) {
            bail!("--delay {d}: a fraction of the stability limit in [0, 5]");
        }
        if let Some(n) = a.noise.0.iter().find(|n| !(0.0..=1.0).contains(*n)) {
            bail!("--noise {n}: g rms in [0, 1]");
        }
        if !(a.duration > 0.3 && a.duration <= 60.0) {
            bail!("--duration {}: in (0.3, 60] s", a.duration);
        }
        if let Some(k) = a.seeds {
            if !(1..=10_000).contains(&k) || a.seed.checked_add(k).is_none() {
                bail!(
                    "--seeds {k}: a count in [1, 10000] (from --seed {} on)",
                    a.seed
                );
            }
            if a.plot.plot.is_some() {
                bail!(
                    "--seeds with --plot: the figure draws one draw per point; plot without --seeds"
                );
            }
        }
        Ok(Self {
            presets,
            estimators,
            laws,
        })
    }

    /// Every combination, with the noise and delay lists of the arguments.
    fn cases(&self, a: &ClosedLoopArgs) -> Vec<Case> {
        let mut cases = Vec::new();
        for p in &self.presets {
            for &e in &self.estimators {
                for &l in &self.laws {
                    for &n in &a.noise.0 {
                        for &d in &a.delay.0 {
                            for seed in (0..a.seeds.unwrap_or(1)).map(|i| a.seed + i) {
                                cases.push(Case {
                                    preset: p.clone(),
                                    estimator: e,
                                    law: l,
                                    noise_g_rms: n,
                                    delay_over_limit: d,
                                    seed,
                                });
                            }
                        }
                    }
                }
            }
        }
        cases
    }
}

/// The configuration, model choice, scenario and start of every case.
fn loop_base(a: &ClosedLoopArgs) -> Result<SweepBase> {
    let mut config = rig_runtime::config::load_rigd(a.config.as_deref())?;
    let fixed_model = match a.model.as_deref() {
        None => false,
        Some("config") => true,
        Some(name) => {
            config.rig = rig_control::config::RigConfig::from_preset(Preset::parse(name)?);
            true
        }
    };
    let mode = rig_protocol::Mode::parse(&a.mode)
        .with_context(|| format!("--mode {:?}: use combined, residual or shock", a.mode))?;
    Ok(SweepBase {
        scenario: crate::scenario::Scenario {
            pulse: a.pulse.clone(),
            duration_s: a.duration,
            onset_s: 0.2,
            zeta: a.zeta,
            seed: a.seed,
            ..Default::default()
        },
        config,
        fixed_model,
        start: Start {
            mode: Some(mode),
            arm: true,
        },
    })
}

fn estimator_name(e: EstimatorKind) -> &'static str {
    match e {
        EstimatorKind::Observer => "observer",
        EstimatorKind::Integrator => "integrator",
    }
}

fn closed_loop(a: ClosedLoopArgs) -> Result<()> {
    let axes = LoopAxes::parse(&a)?;
    let base = loop_base(&a)?;
    // Check the scenario once, so a bad pulse is one error, not one per case.
    base.scenario.build()?;
    let cases = shard::mine(axes.cases(&a));
    let rows = par_map(&cases, |c| run_case(&base, c));
    let rows = rows.into_iter().collect::<Result<Vec<_>>>()?;
    write_loop_csv(&rows, a.seeds.is_some())?;
    if a.seeds.is_some() {
        for line in seed_spread(&rows) {
            rig_runtime::say!("{line}");
        }
    }
    if a.plot.plot.is_some() {
        plot_loop(&a, &rows, &axes.presets[0])?;
    }
    Ok(())
}

/// The spread of ζ over the seeds of each grid point (the rows of one point differ in
/// their seed only), one line per point: min, median and max over the seeds that gave a
/// ζ, and the faults. A shard spreads only over the seeds it holds.
fn seed_spread(rows: &[Row]) -> Vec<String> {
    let mut lines = Vec::new();
    let mut i = 0;
    while i < rows.len() {
        let c = &rows[i].case;
        let same = |r: &Row| {
            let d = &r.case;
            (
                &d.preset,
                d.estimator,
                d.law,
                d.noise_g_rms,
                d.delay_over_limit,
            ) == (
                &c.preset,
                c.estimator,
                c.law,
                c.noise_g_rms,
                c.delay_over_limit,
            )
        };
        let n = rows[i..].iter().take_while(|r| same(r)).count();
        let group = &rows[i..i + n];
        let mut z: Vec<f64> = group.iter().filter_map(|r| r.result.zeta).collect();
        z.sort_by(f64::total_cmp);
        let faults = group.iter().filter(|r| r.result.fault.is_some()).count();
        let spread = match z.len() {
            0 => "no ζ".to_string(),
            k => format!(
                "ζ min {:.4}, median {:.4}, max {:.4}",
                z[0],
                if k % 2 == 1 {
                    z[k / 2]
                } else {
                    0.5 * (z[k / 2 - 1] + z[k / 2])
                },
                z[k - 1]
            ),
        };
        lines.push(format!(
            "{} {} {} {} g, delay {:.4} of the limit: {spread} over {} seeds, {faults} faulted",
            c.preset,
            estimator_name(c.estimator),
            c.law.name(),
            c.noise_g_rms,
            c.delay_over_limit,
            z.len(),
        ));
        i += n;
    }
    lines
}

fn write_loop_csv(rows: &[Row], with_seed: bool) -> Result<()> {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    if let Some(l) = shard::first_line() {
        out.write_all(l.as_bytes())?;
    }
    writeln!(
        out,
        "preset,model,estimator,law,noise_g_rms,delay_over_limit,delay_s,delay_limit_s,zeta,switches,end_stage,fault,fault_t_s,measured_delay_s,sensor_alarms{}",
        if with_seed { ",seed" } else { "" }
    )?;
    for r in rows {
        let (fault, ft) = match &r.result.fault {
            Some((t, c, _)) => (c.to_string(), format!("{t:.4}")),
            None => ("none".into(), String::new()),
        };
        write!(
            out,
            "{},{},{},{},{},{:.4},{:.6},{:.6},{},{},{},{},{},{:.6},{}",
            r.case.preset,
            r.model,
            estimator_name(r.case.estimator),
            r.case.law.name(),
            r.case.noise_g_rms,
            r.case.delay_over_limit,
            r.delay_s,
            r.delay_limit_s,
            r.result.zeta.map_or(String::new(), |z| format!("{z:.4}")),
            r.result.switches,
            r.result.end_stage,
            fault,
            ft,
            r.result.measured_delay_s,
            r.result.sensor_alarms.len(),
        )?;
        if with_seed {
            write!(out, ",{}", r.case.seed)?;
        }
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}

/// Residual ζ against the delay, one series per configuration, with the no-delay theory of
/// `first_preset` and the App. D limit.
fn plot_loop(a: &ClosedLoopArgs, rows: &[Row], first_preset: &str) -> Result<()> {
    let mut p = Panel::new(
        "closed loop: residual ζ against the unknown actuation delay",
        "plant delay / App. D limit",
        "residual ζ (true motion)",
    );
    // One series per configuration, in the order the rows come.
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in rows {
        let k = format!(
            "{} {} {} {} g",
            r.case.preset,
            estimator_name(r.case.estimator),
            r.case.law.name(),
            r.case.noise_g_rms
        );
        // A faulted run ends passive: plot ζ 0 so that the fault shows.
        let z = if r.result.fault.is_some() {
            0.0
        } else {
            r.result.zeta.unwrap_or(0.0)
        };
        let point = (r.case.delay_over_limit, z);
        match series.iter_mut().find(|(name, _)| *name == k) {
            Some((_, pts)) => pts.push(point),
            None => series.push((k, vec![point])),
        }
    }
    for (k, pts) in series {
        p = p.with(Series::line(k, pts));
    }
    // The no-delay theory: passive ζ + ζ_eq (4.13) for the first preset, and the limit.
    let pr = Preset::parse(first_preset)?;
    let (zoff, zon) = pr.damping_ratios();
    let theory = 0.5 * (zoff + zon) + rig_model::theory::zeta_eq(pr.params().sigma());
    let xmax = a.delay.0.iter().cloned().fold(1.0, f64::max);
    p = p.with(Series::dashed(
        format!("theory, no delay ({theory:.3})"),
        vec![(0.0, theory), (xmax, theory)],
    ));
    p = p.with(Series::dashed(
        "App. D limit".to_string(),
        vec![(1.0, 0.0), (1.0, theory * 1.2)],
    ));
    plot(&a.plot.plot, vec![p])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse() {
        assert_eq!("0.1,0.2".parse::<List>().unwrap().0, vec![0.1, 0.2]);
        let r = "0:1:0.25".parse::<List>().unwrap().0;
        assert_eq!(r.len(), 5);
        assert!((r[4] - 1.0).abs() < 1e-12);
        assert!("1:0:0.1".parse::<List>().is_err());
        assert!("a,b".parse::<List>().is_err());
        assert!("0:1".parse::<List>().is_err());
        assert!("0:1:0".parse::<List>().is_err());
    }
}
