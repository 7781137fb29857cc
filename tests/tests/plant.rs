//! plant-sim as users run it: the sweeps' CSV interface and plots, passive runs of every
//! preset against Table 5.1, and clear errors for bad input.

use rig_tests::{Rig, run_bin, text};

fn csv(args: &[&str]) -> (String, Vec<Vec<f64>>) {
    let out = run_bin("plant-sim", args);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "plant-sim {args:?}: {stderr}");
    let mut lines = stdout.lines();
    let header = lines.next().unwrap().to_string();
    let rows = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

#[test]
fn sweeps_print_their_documented_columns() {
    let cases: [(&[&str], &str, usize); 5] = [
        (
            &[
                "sweep",
                "srs",
                "--pulse",
                "versed-sine",
                "--tau-hat",
                "0.5,1",
                "--zeta",
                "0",
            ],
            "tau_hat,primary,residual,maximax",
            2,
        ),
        (
            &[
                "sweep",
                "shock",
                "--model",
                "compound",
                "--sigma",
                "0.5",
                "--tau-hat",
                "0.25",
                "--delay1",
                "0,0.1",
                "--delay2",
                "0",
                "--omega",
                "3",
            ],
            "tau_hat,sigma,delay1,delay2,abs_disp_ratio,rel_disp_ratio,abs_accel_ratio",
            2,
        ),
        (
            &[
                "sweep", "residual", "--model", "compound", "--sigma", "0.5,0.75", "--zeta", "0",
                "--omega", "3",
            ],
            "sigma,zeta,decay_ratio_per_cycle,zeta_eq,zeta_eq_theory",
            2,
        ),
        (
            &[
                "sweep",
                "impact",
                "--omega",
                "3,7",
                "--sigma",
                "0.2:0.4:0.1",
            ],
            "omega,sigma,mu,energy_dissipated_pct,energy_dissipated_pct_theory",
            6,
        ),
        (
            &["sweep", "delay-stability", "--sigma", "0.5"],
            "sigma,max_stable_delay_over_tm",
            1,
        ),
    ];
    for (args, header, n) in cases {
        let (h, rows) = csv(args);
        assert_eq!(h, header);
        assert_eq!(rows.len(), n, "{args:?}");
    }
    // σ = 0.5, τ/T = 0.25: about 40 % less absolute displacement (fig. 3.6).
    let (_, rows) = csv(&["sweep", "shock", "--sigma", "0.5", "--tau-hat", "0.25"]);
    assert!((rows[0][4] - 0.6).abs() < 0.05, "{:?}", rows[0]);
    // Compound optimum (App. E): the first impact dissipates everything.
    let (_, rows) = csv(&["sweep", "impact", "--omega", "3", "--sigma", "0.75"]);
    assert!((rows[0][3] - 100.0).abs() < 1e-3 && (rows[0][2] - 0.25).abs() < 1e-9);
}

#[test]
fn sweeps_draw_their_figure_and_refuse_bad_input() {
    let rig = Rig::new("plots");
    let png = rig.path("srs.png");
    let out = run_bin(
        "plant-sim",
        &[
            "sweep",
            "srs",
            "--pulse",
            "half-sine",
            "--tau-hat",
            "0.1:2:0.1",
            "--plot",
            png.to_str().unwrap(),
        ],
    );
    assert!(out.status.success());
    assert_eq!(&std::fs::read(&png).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    let svg = rig.path("delay.svg");
    let out = run_bin(
        "plant-sim",
        &[
            "sweep",
            "delay-stability",
            "--sigma",
            "0.3,0.6",
            "--plot",
            svg.to_str().unwrap(),
        ],
    );
    assert!(out.status.success());
    assert!(std::fs::read_to_string(&svg).unwrap().contains("fig. E2"));
    for (args, needle) in [
        (
            &["sweep", "srs", "--pulse", "triangle", "--tau-hat", "1"][..],
            "use versed-sine, half-sine or rectangular",
        ),
        (
            &["sweep", "shock", "--sigma", "1.2", "--tau-hat", "1"][..],
            "σ = Δk/k must be in [0, 1)",
        ),
        (
            &["sweep", "shock", "--sigma", "0.5", "--tau-hat", "1:0:0.1"][..],
            "start <= stop",
        ),
        (
            &[
                "sweep",
                "srs",
                "--pulse",
                "half-sine",
                "--tau-hat",
                "1",
                "--plot",
                "x.jpg",
            ][..],
            "use a .png or .svg",
        ),
        (&["run", "--rig", "bad name"][..], "invalid rig name"),
        (&["run", "--rate", "5"][..], "rate = 5 Hz is out of range"),
        (&["run", "--preset", "steel-9v"][..], "unknown preset"),
        (
            &["run", "--pulse", "csv:/nonexistent.csv"][..],
            "cannot read pulse file",
        ),
        (&["run", "--fault", "melt@1"][..], "fault kinds are"),
    ] {
        let out = run_bin("plant-sim", args);
        let (_, stderr) = text(&out);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn a_sweep_in_shards_merges_to_the_whole_sweep_byte_for_byte() {
    let rig = Rig::new("shards");
    // Every study's grid, small: the closed loop (real pipeline, exact plant) with more
    // points than shards and fewer, the passive studies, the transmissibility dwells.
    let studies: [&[&str]; 4] = [
        &[
            "sweep",
            "closed-loop",
            "--delay",
            "0:1:0.25",
            "--estimator",
            "observer",
            "--law",
            "disp-vel,accel-vel",
            "--duration",
            "0.5",
        ],
        &[
            "sweep",
            "shock",
            "--sigma",
            "0.3,0.6",
            "--tau-hat",
            "0.5,1,2",
        ],
        &[
            "sweep",
            "srs",
            "--pulse",
            "half-sine",
            "--tau-hat",
            "0.5,1,2",
        ],
        &[
            "sweep",
            "transmissibility",
            "--from",
            "5",
            "--to",
            "40",
            "--points",
            "3",
            "--dwell",
            "3",
        ],
    ];
    for (k, study) in studies.iter().enumerate() {
        let whole = run_bin("plant-sim", study);
        assert!(whole.status.success(), "{study:?}: {}", text(&whole).1);
        let mut files = Vec::new();
        for i in 0..4 {
            let shard = format!("{i}/4");
            let out = run_bin("plant-sim", &[&study[..], &["--shard", &shard]].concat());
            let (stdout, stderr) = text(&out);
            assert!(out.status.success(), "{study:?} --shard {shard}: {stderr}");
            assert!(stdout.starts_with(&format!("# plant-sim shard {shard} of ")));
            let f = rig.path(&format!("study{k}-{i}.csv"));
            std::fs::write(&f, stdout).unwrap();
            files.push(f);
        }
        // In any order.
        files.reverse();
        let mut args = vec!["merge"];
        args.extend(files.iter().map(|f| f.to_str().unwrap()));
        let merged = run_bin("plant-sim", &args);
        assert!(merged.status.success(), "{}", text(&merged).1);
        assert_eq!(
            merged.stdout, whole.stdout,
            "{study:?}: the merged shards differ from the whole sweep"
        );
    }
    // Refusals, each naming the file: a shard missing, one given twice, shards of another
    // grid, a shard cut short, a file that is no shard, and a plot of a shard.
    let f = |k: usize, i: usize| rig.path(&format!("study{k}-{i}.csv"));
    let s = |p: &std::path::PathBuf| p.to_str().unwrap().to_owned();
    let cut = rig.path("cut.csv");
    let full = std::fs::read_to_string(f(0, 1)).unwrap();
    let mut lines: Vec<&str> = full.lines().collect();
    lines.pop();
    std::fs::write(&cut, lines.join("\n") + "\n").unwrap();
    let whole_csv = rig.path("whole.csv");
    std::fs::write(&whole_csv, run_bin("plant-sim", studies[1]).stdout).unwrap();
    let refusals: [(Vec<String>, String); 5] = [
        (
            vec![s(&f(0, 0)), s(&f(0, 1)), s(&f(0, 3))],
            "shard(s) 2 of 4 missing".into(),
        ),
        (
            vec![s(&f(0, 0)), s(&f(0, 1)), s(&f(0, 1)), s(&f(0, 3))],
            format!("{} and {} are both shard 1/4", s(&f(0, 1)), s(&f(0, 1))),
        ),
        (
            vec![s(&f(0, 0)), s(&f(1, 1))],
            format!(
                "{} and {} are shards of different grids",
                s(&f(0, 0)),
                s(&f(1, 1))
            ),
        ),
        (
            vec![s(&f(0, 0)), s(&cut), s(&f(0, 2)), s(&f(0, 3))],
            format!("{}: holds", s(&cut)),
        ),
        (
            vec![s(&whole_csv)],
            format!("{}: not a shard of a sweep", s(&whole_csv)),
        ),
    ];
    for (files, needle) in refusals {
        let mut args = vec!["merge"];
        args.extend(files.iter().map(String::as_str));
        let out = run_bin("plant-sim", &args);
        assert_eq!(out.status.code(), Some(2), "{files:?}");
        assert!(
            text(&out).1.contains(&needle),
            "{files:?}: {}",
            text(&out).1
        );
    }
    let png = s(&rig.path("shard.png"));
    let srs = [
        "sweep",
        "srs",
        "--pulse",
        "half-sine",
        "--tau-hat",
        "1",
        "--shard",
    ];
    for (extra, needle) in [
        (
            &["0/2", "--plot", &png][..],
            "a shard holds part of the grid",
        ),
        (&["2/2"][..], "0 ≤ I < N"),
    ] {
        let args = [&srs[..], extra].concat();
        let out = run_bin("plant-sim", &args);
        assert!(!out.status.success(), "{args:?}");
        assert!(text(&out).1.contains(needle), "{args:?}: {}", text(&out).1);
    }
}

#[test]
fn a_closed_loop_sweep_spreads_over_seeds() {
    let point = [
        "sweep",
        "closed-loop",
        "--delay",
        "0.5",
        "--estimator",
        "observer",
        "--law",
        "disp-vel",
        "--noise",
        "0.012",
        "--duration",
        "0.5",
        "--seed",
        "7",
    ];
    let one = run_bin("plant-sim", &point);
    let many = run_bin("plant-sim", &[&point[..], &["--seeds", "3"]].concat());
    assert!(many.status.success(), "{}", text(&many).1);
    let (one, (many, spread)) = (text(&one).0, text(&many));
    let rows: Vec<&str> = many.lines().collect();
    assert!(rows[0].ends_with(",sensor_alarms,seed"), "{}", rows[0]);
    assert_eq!(rows.len(), 4, "{many}");
    // Seeds 7, 8, 9, innermost; the first is the run without --seeds, to the byte.
    for (row, seed) in rows[1..].iter().zip(7..) {
        assert!(row.ends_with(&format!(",{seed}")), "{row}");
    }
    assert_eq!(
        rows[1].rsplit_once(',').unwrap().0,
        one.lines().nth(1).unwrap()
    );
    // The spread over the three, on stderr: the ζ of the rows, min to max.
    let zeta = |r: &str| r.split(',').nth(8).unwrap().parse::<f64>().unwrap();
    let mut z: Vec<f64> = rows[1..].iter().map(|r| zeta(r)).collect();
    z.sort_by(f64::total_cmp);
    let want = format!(
        "nylon-12v observer disp-vel 0.012 g, delay 0.5000 of the limit: ζ min {:.4}, median {:.4}, max {:.4} over 3 seeds, 0 faulted",
        z[0], z[1], z[2]
    );
    assert!(spread.contains(&want), "{spread}\nwanted: {want}");
    for (bad, needle) in [
        ("0", "--seeds 0: a count in [1, 10000]"),
        ("x", "invalid value"),
    ] {
        let out = run_bin("plant-sim", &[&point[..], &["--seeds", bad]].concat());
        assert!(!out.status.success());
        assert!(text(&out).1.contains(needle), "{}", text(&out).1);
    }
}

#[test]
fn passive_runs_reproduce_table_5_1() {
    // (preset, f_off, ζ_off, f_on, ζ_on); the frequencies of Table 5.1 and its stiffnesses
    // agree to 0.05 %, so 0.1 % holds against either.
    let table = [
        ("nylon-12v", 12.75, 0.034, 17.75, 0.045),
        ("nylon-18v", 12.75, 0.034, 19.00, 0.039),
        ("titanium-12v", 17.62, 0.064, 21.50, 0.072),
        ("titanium-18v", 17.62, 0.064, 22.87, 0.030),
    ];
    let mut rig = Rig::new("presets");
    for (preset, f_off, z_off, f_on, z_on) in table {
        for (coil, f, z) in [("off", f_off, z_off), ("on", f_on, z_on)] {
            let p = rig.plant(&[
                "--preset",
                preset,
                "--coil",
                coil,
                "--lockstep",
                "--pulse",
                "impulse",
                "--duration",
                "2",
                "--json",
            ]);
            assert!(
                rig.wait(p, std::time::Duration::from_secs(60)).success(),
                "{}",
                rig.logs()
            );
            let j = rig.proc(p).json();
            let fm = j["residual"]["natural_frequency_hz"].as_f64().unwrap();
            let zm = j["residual"]["zeta_eq"].as_f64().unwrap();
            eprintln!("{preset} coils {coil}: f = {fm:.4} Hz (table {f}), ζ = {zm:.5} (table {z})");
            assert!(
                (fm / f - 1.0).abs() < 1e-3,
                "{preset} {coil}: f {fm} vs {f}"
            );
            assert!(
                (zm / z - 1.0).abs() < 0.02,
                "{preset} {coil}: ζ {zm} vs {z}"
            );
        }
    }
}
