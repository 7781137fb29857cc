//! The Python payload layouts (client/python/rig_payloads.py, ctypes) against the Rust ones:
//! every payload's size (`size_of`) and every field's offset (rig-client's stored-stream
//! tables, themselves checked against `offset_of!`).

use std::process::Command;

use rig_client::mcapfmt::STREAMS;
use rig_protocol::{
    AccelSample, CoilCommand, DaqStatus, Event, RigStatus, SimTruth, Telemetry, Topic,
};

fn rust_size(name: &str) -> usize {
    match name {
        "AccelSample" => size_of::<AccelSample>(),
        "CoilCommand" => size_of::<CoilCommand>(),
        "Telemetry" => size_of::<Telemetry>(),
        "Event" => size_of::<Event>(),
        "RigStatus" => size_of::<RigStatus>(),
        "SimTruth" => size_of::<SimTruth>(),
        "DaqStatus" => size_of::<DaqStatus>(),
        other => panic!("the Python module has a payload {other} that Rust has not"),
    }
}

#[test]
fn python_payload_layouts_are_the_rust_layouts() {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../client/python/rig_payloads.py"
    );
    let out = match Command::new("python3")
        .args([script, "--layout-json"])
        .output()
    {
        Ok(o) => o,
        Err(e) => panic!("python3 is needed for this test: {e}"),
    };
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let py = v.as_object().unwrap();
    assert_eq!(py.len(), STREAMS.len());
    for s in STREAMS {
        let name = s.schema.rsplit('/').next().unwrap();
        let p = &py[name];
        assert_eq!(
            p["size"].as_u64().unwrap() as usize,
            rust_size(name),
            "{name}"
        );
        let offsets = p["offsets"].as_object().unwrap();
        assert_eq!(offsets.len(), s.fields.len(), "{name}");
        for (field, _) in s.fields {
            let (rust, _) = s.offset(field).unwrap();
            assert_eq!(
                offsets[*field].as_u64(),
                Some(rust as u64),
                "{name}.{field}"
            );
        }
    }
    // The stored streams are the payloads' own suffixes.
    assert!(STREAMS.iter().any(|s| s.suffix == Telemetry::SUFFIX));
}

/// A virtual environment with iceoryx2's Python binding of the version rigd is built with
/// (from Cargo.lock), made once under the target directory.
fn python_with_iceoryx2() -> std::path::PathBuf {
    let lock =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.lock")).unwrap();
    let key = "name = \"iceoryx2\"\nversion = \"";
    let at = lock.find(key).expect("iceoryx2 in Cargo.lock") + key.len();
    let version = lock[at..].split('"').next().unwrap().to_owned();
    let target = rig_tests::bin("rigd")
        .parent()
        .and_then(|p| p.parent())
        .unwrap()
        .to_path_buf();
    let venv = target.join(format!("py-iceoryx2-{version}"));
    let python = venv.join("bin/python");
    let has_binding = |py: &std::path::Path| {
        Command::new(py)
            .args(["-c", "import iceoryx2"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has_binding(&python) {
        let ok = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "python3 -m venv {} failed", venv.display());
        let out = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", &format!("iceoryx2=={version}")])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "pip install iceoryx2=={version}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    python
}

#[test]
fn the_python_example_reads_a_live_rigd_s_telemetry_and_events() {
    let python = python_with_iceoryx2();
    let mut rig = rig_tests::Rig::new("pytel");
    rig.rigd(&[]);
    let name = rig.name.clone();
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../client/python");
    let child = Command::new(&python)
        .current_dir(dir)
        .args([
            "rig_telemetry.py",
            "--rig",
            &name,
            "--seconds",
            "6",
            "--json",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start rig_telemetry.py");
    // Start the samples only once it has subscribed, so that it can see every one.
    // Stopped by the test also when it fails: the reader is killed when this guard drops.
    let mut child = KillOnDrop(Some(child));
    let running = child.0.as_mut().unwrap();
    let mut stderr = std::io::BufReader::new(running.stderr.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut stderr, &mut line).unwrap();
    if !line.contains("subscribed") {
        panic!("rig_telemetry.py did not subscribe: {line}");
    }
    let p = rig.plant(&["--pulse", "impulse", "--duration", "2", "--json"]);
    assert!(
        rig.wait(p, std::time::Duration::from_secs(60)).success(),
        "{}",
        rig.logs()
    );
    let samples = rig.proc(p).json()["samples_sent"].as_u64().unwrap();
    let out = child.0.take().unwrap().wait_with_output().unwrap();
    assert!(out.status.success(), "rig_telemetry.py failed");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("its JSON");
    eprintln!("rig_telemetry.py: {v}");
    let received = v["received"].as_u64().unwrap();
    let gaps = v["gaps"].as_u64().unwrap();
    // From the first sample on, every one rigd answered is received or counted as missing.
    assert_eq!(v["first_seq"], 0, "{v}");
    assert_eq!(received + gaps, samples, "{v}");
    assert!(received * 10 >= samples * 9, "{v}");
    let events = v["events"].as_array().unwrap();
    assert!(
        events
            .iter()
            .any(|e| e.as_str().unwrap().starts_with("offsets measured")),
        "{v}"
    );
}

/// A child process outside the harness's own, killed and reaped when dropped.
struct KillOnDrop(Option<std::process::Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
