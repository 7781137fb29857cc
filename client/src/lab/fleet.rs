//! `rigctl fleet`: every rig whose bridge's liveliness token is seen on the lab's Zenoh, with
//! its latest status (asked of each bridge's status queryable), its last event and what its
//! bridge knows (rigd silent, the router lost), live in the terminal or as one JSON snapshot.

use std::io::{IsTerminal, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use rig_protocol::{Event, EventKind, FaultCode, RigStatus, Stage, read_text};
use serde_json::{Value, json};
use zenoh::Wait;

use super::{BRIDGE_EVENTS, Header};
use crate::mcapfmt::decode;

#[derive(Debug, Clone, clap::Args)]
pub struct FleetArgs {
    /// Print one snapshot of the fleet as JSON and stop.
    #[arg(long)]
    pub json: bool,
    /// Only the rigs whose names match (a Zenoh key chunk pattern: `bench-*`).
    #[arg(long, value_name = "PATTERN", default_value = "*")]
    pub rigs: String,
    /// Seconds between refreshes of the live view.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub interval: f64,
    /// Stop the live view after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
}

/// How long the fleet waits for each answer: a bridge that does not answer in this time is
/// shown as not answering, the others are not held up.
const ASK: Duration = Duration::from_millis(1500);

/// A query's answer: the payload and our header, if it has one.
pub(crate) type Answer = (Vec<u8>, Option<Header>);

/// One query's first answer (None: nobody answered; an error answer is returned as text).
pub(crate) fn ask(session: &zenoh::Session, selector: &str) -> Result<Option<Answer>, String> {
    let replies = session
        .get(selector)
        .timeout(ASK)
        .wait()
        .map_err(|e| e.to_string())?;
    match replies.recv() {
        Ok(r) => match r.result() {
            Ok(s) => Ok(Some((
                s.payload().to_bytes().into_owned(),
                Header::of(s.attachment()),
            ))),
            Err(e) => Err(e
                .payload()
                .try_to_string()
                .map_or_else(|_| "an error".into(), |s| s.into_owned())),
        },
        Err(_) => Ok(None),
    }
}

/// rigd's latest status through its bridge.
pub fn latest_status(session: &zenoh::Session, rig: &str) -> Result<RigStatus> {
    match ask(session, &super::key(rig, "status")) {
        Ok(Some((bytes, _))) => decode::<RigStatus>(&bytes).ok_or_else(|| {
            anyhow!("rig {rig}: its bridge's status is not a RigStatus of this version")
        }),
        Ok(None) => Err(anyhow!(
            "rig {rig}: no bridge answered on rig/{rig}/status (rigctl fleet lists the live rigs)"
        )),
        Err(e) => Err(anyhow!("rig {rig}: {e}")),
    }
}

/// One rig's line of the fleet: the status (or why none), the last event, the bridge.
pub fn rig_json(session: &zenoh::Session, rig: &str) -> Value {
    let mut v = json!({"rig": rig});
    match ask(session, &super::key(rig, "status")) {
        Ok(Some((bytes, h))) => match decode::<RigStatus>(&bytes) {
            Some(s) => {
                let st = crate::status_json(rig, &s);
                let age = h.map_or(0.0, |h| h.age_ns as f64 * 1e-9);
                v["status"] = json!({
                    "stage": st["stage"],
                    "mode": st["mode"],
                    "armed": st["armed"],
                    "coil": st["coil"],
                    "fault": st["fault"],
                    "samples_flowing": st["samples_flowing"],
                    "sample_rate_hz": st["sample_rate_hz"],
                    "zeta_eq_live": st["zeta_eq_live"],
                    "coil_temperature_c": st["thermal"]["temperature_c"],
                    "thermal": st["thermal"]["state"],
                    "uptime_s": st["uptime_s"],
                    "age_s": age,
                });
            }
            None => v["status_error"] = "the status is not a RigStatus of this version".into(),
        },
        Ok(None) => v["status_error"] = "the bridge did not answer".into(),
        Err(e) => v["status_error"] = e.into(),
    }
    if let Ok(Some((bytes, _))) = ask(session, &format!("{}?last=1", super::key(rig, "events")))
        && let Some(e) = decode::<Event>(&bytes)
    {
        v["last_event"] = json!({
            "seq": e.seq,
            "t_s": e.t_ns as f64 * 1e-9,
            "kind": EventKind::from_u32(e.kind).map_or("?", |k| k.as_str()),
            "stage": Stage::from_u32(e.stage_to).map_or("?", |s| s.as_str()),
            "fault": FaultCode::from_u32(e.code).map_or("?", |f| f.as_str()),
            "text": read_text(&e.text),
        });
    }
    if let Ok(Some((bytes, _))) = ask(
        session,
        &format!("{}?last=1", super::key(rig, BRIDGE_EVENTS)),
    ) && let Ok(b) = serde_json::from_slice::<Value>(&bytes)
    {
        v["bridge"] = json!({
            "rigd": b["rigd"],
            "router_connected": b["router_connected"],
            "decimate": b["decimate"],
            "control": b["control"],
            "last_event": b["events"].get(0).cloned().unwrap_or(Value::Null),
        });
    }
    v
}

/// The fleet now: every live rig matching `pattern`, sorted by name.
pub fn snapshot(session: &zenoh::Session, pattern: &str) -> Result<Value> {
    let rigs = super::live_rigs(session, pattern, ASK)?;
    // Asked in parallel: a lab of 20 rigs answers in one round trip, not twenty.
    let lines: Vec<Value> = std::thread::scope(|s| {
        let handles: Vec<_> = rigs
            .iter()
            .map(|r| s.spawn(move || rig_json(session, r)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or(Value::Null))
            .collect()
    });
    Ok(json!({"rigs": lines, "count": rigs.len()}))
}

/// One rig as a line of the live view.
fn line(v: &Value) -> String {
    let rig = v["rig"].as_str().unwrap_or("?");
    let s = &v["status"];
    let event = v["last_event"].as_object().map_or(String::from("-"), |e| {
        format!(
            "{} {}",
            e["kind"].as_str().unwrap_or("?"),
            e["text"].as_str().unwrap_or("")
        )
    });
    let rigd = &v["bridge"]["rigd"];
    let note = match rigd["state"].as_str() {
        Some("silent") => format!(
            "  RIGD SILENT {:.1} s",
            rigd["for_s"].as_f64().unwrap_or(0.0)
        ),
        Some("never seen") => "  rigd not seen yet".into(),
        _ => String::new(),
    };
    if s.is_null() {
        return format!(
            "{rig:<16} {}{note}",
            v["status_error"].as_str().unwrap_or("no status")
        );
    }
    format!(
        "{rig:<16} {:<9} {:<5} {:<8} {:>8.0} {:>7.3} {:>7.1} {:<40.40}{note}",
        s["stage"].as_str().unwrap_or("?"),
        if s["armed"].as_bool() == Some(true) {
            "yes"
        } else {
            "no"
        },
        s["fault"].as_str().unwrap_or("?"),
        s["sample_rate_hz"].as_f64().unwrap_or(0.0),
        s["zeta_eq_live"].as_f64().unwrap_or(0.0),
        s["coil_temperature_c"].as_f64().unwrap_or(0.0),
        event,
    )
}

/// The live view (or one JSON snapshot with `--json`).
pub fn run(session: &zenoh::Session, a: &FleetArgs) -> Result<()> {
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&snapshot(session, &a.rigs)?)?
        );
        return Ok(());
    }
    if !(a.interval.is_finite() && a.interval > 0.0) {
        return Err(anyhow!(
            "--interval {}: give a positive number of seconds",
            a.interval
        ));
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    let terminal = std::io::stdout().is_terminal();
    let started = Instant::now();
    while !stop.load(Ordering::Relaxed)
        && a.duration
            .is_none_or(|d| started.elapsed().as_secs_f64() < d)
    {
        let round = Instant::now();
        let fleet = snapshot(session, &a.rigs)?;
        let mut text = String::new();
        if terminal {
            // Home and clear: the view redraws in place.
            text += "\x1b[H\x1b[2J";
        }
        text += &format!(
            "{} rig(s) on the lab's Zenoh  (q: Ctrl-C)\n{:<16} {:<9} {:<5} {:<8} {:>8} {:>7} {:>7} {}\n",
            fleet["count"],
            "rig",
            "stage",
            "armed",
            "fault",
            "rate Hz",
            "ζ live",
            "coil °C",
            "last event"
        );
        for r in fleet["rigs"].as_array().into_iter().flatten() {
            text += &line(r);
            text += "\n";
        }
        let mut out = std::io::stdout().lock();
        // A closed pipe or terminal ends the view.
        if out
            .write_all(text.as_bytes())
            .and_then(|_| out.flush())
            .is_err()
        {
            return Ok(());
        }
        drop(out);
        let rest = Duration::from_secs_f64(a.interval).saturating_sub(round.elapsed());
        std::thread::sleep(rest);
    }
    Ok(())
}
