//! Arbitrary sample streams (NaN, ±inf, subnormals, huge values, a channel's value again or
//! at its rail, sequence numbers and time going back, gaps, duplicates, any flags) and
//! sample timeouts through `Pipeline::process`:
//! every command a valid coil state with its level in [0, 1], no NaN in anything published,
//! the safe state after a fault and after the sample timeout.
#![no_main]

use arbitrary::{Arbitrary, Unstructured};
use libfuzzer_sys::fuzz_target;
use rig_control::{Config, Operator};
use rig_fuzz::Rig;
use rig_protocol::Mode;

/// The rig: the default configuration with the switches that open other code paths, then
/// a delay and a mode changed the way an operator changes them at run time (each distinct
/// configuration costs one slow `Pipeline::new`, see `Rig::new`, so there are only 16). A
/// 10-sample auto-zero (its shortest window) reaches the sensor checks, which judge a
/// channel only against the noise floor it measured, within an input's few hundred samples.
fn rig(u: &mut Unstructured<'_>) -> arbitrary::Result<Rig> {
    let mut c = Config::default();
    c.control.start_armed = bool::arbitrary(u)?;
    c.conditioning.auto_zero = bool::arbitrary(u)?;
    c.estimator.adapt_noise = bool::arbitrary(u)?;
    c.conditioning.zero_window_s = *u.choose(&[0.05, 0.001])?;
    let delay = *u.choose(&[0.0, 1e-3, 2.5e-3, 6e-3])?;
    let changed = c.with("delay.actuation_delay_s", delay);
    let mut rig = Rig::new(c);
    let changed = changed.expect("the fuzzed delay is valid");
    rig.pipe
        .apply_config(Box::new(changed), &mut rig.out)
        .expect("a change before the first sample is applied");
    let mode = *u.choose(Mode::ALL)?;
    rig.pipe
        .operator(Operator::SetMode(mode), &mut rig.out)
        .expect("a mode change before the first sample is applied");
    Ok(rig)
}

fn run(u: &mut Unstructured<'_>) -> arbitrary::Result<()> {
    let mut rig = rig(u)?;
    while !u.is_empty() {
        match u8::arbitrary(u)? {
            0 => rig.timeout(None),
            1 => rig.timeout(Some(f64::from(u16::arbitrary(u)?))),
            _ => rig.sample(u)?,
        }
    }
    rig.timeout(None);
    Ok(())
}

fuzz_target!(|data: &[u8]| {
    let _ = run(&mut Unstructured::new(data));
});
