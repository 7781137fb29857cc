//! Arbitrary `ControlRequest`s against a `Pipeline` between fuzzed samples, decoded by
//! rigd's own `server::decode_request` and applied the way its control thread applies them:
//! no panic, every refusal a typed error code, and a refused request changes nothing.
#![no_main]

use arbitrary::{Arbitrary, Unstructured};
use libfuzzer_sys::fuzz_target;
use rig_control::Config;
use rig_control::config::RUNTIME_KEYS;
use rig_daemon::server::{Request, decode_request, refusal_code};
use rig_fuzz::Rig;
use rig_protocol::{CONTROL_KEY_LEN, ControlError, ControlRequest, PROTOCOL_VERSION, write_text};

/// A request: its 80 bytes as they come, or fields with the version, operation, mode and
/// key mostly valid so that the requests reach the control thread.
fn request(u: &mut Unstructured<'_>) -> arbitrary::Result<ControlRequest> {
    let raw = <[u8; 80]>::arbitrary(u)?;
    let word = |i: usize| u32::from_le_bytes(raw[i..i + 4].try_into().unwrap());
    let mut req = ControlRequest {
        request_id: u64::from_le_bytes(raw[0..8].try_into().unwrap()),
        value: f64::from_le_bytes(raw[8..16].try_into().unwrap()),
        version: word(16),
        op: word(20),
        mode: word(24),
        _pad: word(28),
        key: raw[32..].try_into().unwrap(),
    };
    let shape = u8::arbitrary(u)?;
    if shape & 1 == 0 {
        req.version = PROTOCOL_VERSION;
        req.op %= 8;
        req.mode %= 6;
    }
    if shape & 2 == 0 {
        let key = RUNTIME_KEYS[usize::from(raw[32]) % RUNTIME_KEYS.len()].key;
        req.key = [0; CONTROL_KEY_LEN];
        write_text(&mut req.key, key);
    }
    if shape & 4 == 0 {
        req.value = f64::from(raw[9] as i8) * 10f64.powi(i32::from(raw[10] % 12) - 9);
    }
    Ok(req)
}

/// What a refused request must leave alone.
fn snapshot(rig: &Rig) -> (String, Config) {
    (
        format!("{:?}", rig.pipe.status()),
        rig.pipe.config().clone(),
    )
}

fn apply(rig: &mut Rig, req: &ControlRequest) {
    let before = snapshot(rig);
    let decoded = match decode_request(req, rig.pipe.config()) {
        Ok(d) => d,
        Err(r) => {
            assert_ne!(r.code, ControlError::Ok, "a refusal with code ok: {r:?}");
            return;
        }
    };
    match decoded {
        // The snapshot and the seed act on rigd's other ports, not on the pipeline alone.
        Request::Status | Request::Snapshot | Request::Seed => {}
        Request::Get { key, value } => {
            assert_eq!(
                rig.pipe.config().get(&key).map(f64::to_bits),
                Ok(value.to_bits())
            );
        }
        Request::Operate(op) => {
            if let Err(refusal) = rig.pipe.operator(op, &mut rig.out) {
                let code = refusal_code(&refusal);
                assert_ne!(code, ControlError::Ok);
                assert_eq!(
                    snapshot(rig),
                    before,
                    "{op:?} refused ({refusal}) changed the state"
                );
                assert!(rig.out.events().is_empty(), "{op:?} refused with events");
            }
        }
        Request::Set { config, .. } => {
            config
                .validate()
                .expect("decode_request passes only valid configurations");
            let sent = config.clone();
            match rig.pipe.apply_config(config, &mut rig.out) {
                Ok(old) => {
                    assert_eq!(*old, before.1);
                    assert_eq!(rig.pipe.config(), &*sent);
                }
                Err((refusal, returned)) => {
                    assert_ne!(refusal_code(&refusal), ControlError::Ok);
                    assert_eq!(returned, sent);
                    assert_eq!(
                        snapshot(rig),
                        before,
                        "refused change ({refusal}) changed the state"
                    );
                }
            }
        }
    }
    rig_fuzz::check_published(&rig.pipe, &rig.out);
}

fn run(u: &mut Unstructured<'_>) -> arbitrary::Result<()> {
    let mut cfg = Config::default();
    cfg.control.start_armed = bool::arbitrary(u)?;
    cfg.conditioning.auto_zero = bool::arbitrary(u)?;
    let mut rig = Rig::new(cfg);
    while !u.is_empty() {
        match u8::arbitrary(u)? % 4 {
            0 => apply(&mut rig, &request(u)?),
            1 if bool::arbitrary(u)? => rig.timeout(None),
            _ => rig.sample(u)?,
        }
    }
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    let _ = run(&mut Unstructured::new(data));
});
