//! Arbitrary and mutated MCAP files through the reader of `rigctl analyze/export/plot`
//! (`Recording::from_bytes`, what `Recording::load` does after reading the file), then
//! every message through the typed decoders and the CSV export: an error, never a panic;
//! allocations the file does not back are caught by libFuzzer's -malloc_limit_mb (run.sh).
#![no_main]

use libfuzzer_sys::fuzz_target;
use rig_client::mcapfmt::{CDR_HEADER, Recording, STREAMS};
use rig_protocol::{AccelSample, CoilCommand, DaqStatus, Event, RigStatus, SimTruth, Telemetry};

fuzz_target!(|data: &[u8]| {
    let Ok(rec) = Recording::from_bytes(data, "fuzz") else {
        return;
    };
    let mut decoded = [
        rec.decoded::<AccelSample>().len(),
        rec.decoded::<CoilCommand>().len(),
        rec.decoded::<Telemetry>().len(),
        rec.decoded::<Event>().len(),
        rec.decoded::<RigStatus>().len(),
        rec.decoded::<SimTruth>().len(),
        rec.decoded::<DaqStatus>().len(),
    ]
    .into_iter();
    for s in STREAMS {
        let messages = rec.messages.get(s.suffix).map_or(&[][..], |m| &m[..]);
        // The typed decoder takes exactly the messages the CSV export takes that carry
        // the CDR header.
        let whole = messages
            .iter()
            .filter(|m| s.csv_row(m).is_ok() && m[..4] == CDR_HEADER)
            .count();
        assert_eq!(decoded.next(), Some(whole), "{}", s.suffix);
        for m in messages {
            for (name, _) in s.fields {
                let _ = s.get(m, name);
            }
        }
    }
});
