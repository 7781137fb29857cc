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
