//! The layout's rules, checked on the dependency graph itself (`cargo tree`, offline: the
//! test binaries were built, so every package is on the machine): the production binaries
//! link only what they run, and a shared library never depends on a process package.

use std::process::Command;

/// The contract and the pure libraries of core/.
const CONTRACT_AND_CORE: [&str; 5] = [
    "rig-protocol",
    "rig-model",
    "rig-control",
    "rig-analysis",
    "rig-plot",
];

/// Runs `cargo ARGS` (offline) in the workspace; its stdout, or a failure with its stderr.
fn cargo(args: &[&str]) -> String {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(args)
        .arg("--offline")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run cargo");
    assert!(
        out.status.success(),
        "cargo {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The packages in `package`'s normal (non-dev, non-build) dependency tree.
fn normal_deps(package: &str) -> Vec<String> {
    let tree = cargo(&["tree", "-e", "normal", "--prefix", "none", "-p", package]);
    let mut names: Vec<String> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect();
    names.sort();
    names.dedup();
    names
}

#[test]
fn rigd_and_rig_daq_link_no_simulator_ui_recording_plotting_or_bridge() {
    let deps = normal_deps("rig-daemon");
    assert!(deps.contains(&"iceoryx2".to_owned()), "{deps:?}");
    for banned in [
        "plant-sim",
        "rig-client",
        "rig-demo",
        "rig-analysis",
        "rig-plot",
        "ratatui",
        "crossterm",
        "mcap",
        "zstd",
        "plotters",
        "png",
        // The Foxglove bridge is rigctl's and the lab's Zenoh rig-bridge's; rigd must not
        // carry an async runtime, a network stack or TLS.
        "foxglove",
        "tokio",
        "zenoh",
        "rig-bridge",
        "rustls",
    ] {
        assert!(
            !deps.iter().any(|d| d == banned),
            "rig-daemon (rigd, rig-daq) depends on {banned}"
        );
    }
}

#[test]
fn plant_sim_links_no_network_and_rig_bridge_links_zenoh_with_tcp_alone() {
    let sim = normal_deps("plant-sim");
    for banned in ["zenoh", "tokio", "foxglove"] {
        assert!(
            !sim.iter().any(|d| d == banned),
            "plant-sim depends on {banned}"
        );
    }
    // The lab's transport is TCP with user/password (docs/operating.md, A lab of rigs):
    // Zenoh's other links (and QUIC's and TLS's crates) would add build time and no use.
    let bridge = normal_deps("rig-bridge");
    assert!(bridge.contains(&"zenoh-link-tcp".to_owned()), "{bridge:?}");
    let links: Vec<&String> = bridge
        .iter()
        .filter(|d| d.starts_with("zenoh-link-") && *d != "zenoh-link-commons")
        .collect();
    assert_eq!(links, ["zenoh-link-tcp"], "Zenoh links in rig-bridge");
    for banned in ["rustls", "quinn"] {
        assert!(
            !bridge.iter().any(|d| d == banned),
            "rig-bridge depends on {banned}"
        );
    }
}

#[test]
fn shared_libraries_never_depend_on_a_process_package() {
    let processes = [
        "rig-daemon",
        "plant-sim",
        "rig-client",
        "rig-tests",
        "rig-demo",
        "rig-bridge",
    ];
    for lib in CONTRACT_AND_CORE.into_iter().chain(["rig-runtime"]) {
        let deps = normal_deps(lib);
        for p in processes {
            assert!(!deps.iter().any(|d| d == p), "{lib} depends on {p}");
        }
    }
}

#[test]
fn the_core_and_the_contract_link_no_runtime() {
    // core/ is pure (no node, no port, no syscall of its own) and the contract is data: a
    // runtime crate in their trees would mean a core library started doing a process's work.
    for lib in CONTRACT_AND_CORE {
        let deps = normal_deps(lib);
        for banned in [
            "rig-runtime",
            "iceoryx2",
            "libc",
            "crossbeam",
            "serialport",
            "tracing-subscriber",
            "ctrlc",
        ] {
            assert!(
                !deps.iter().any(|d| d == banned),
                "{lib} depends on the runtime crate {banned}"
            );
        }
    }
}

#[test]
fn the_contract_and_the_core_build_without_iceoryx2() {
    // The workspace's own build turns the contract's `zero-copy` feature on (rig-runtime asks
    // for it), so only a build of these packages alone shows that nothing in them needs
    // iceoryx2 unless behind the feature (`cargo` fails the test with the compiler's errors).
    cargo(&[
        "check",
        "--release",
        "-p",
        "rig-protocol",
        "-p",
        "rig-model",
        "-p",
        "rig-control",
    ]);
}
