//! Operator commands over Zenoh, for whom the lab's router admits.
//!
//! A bridge with `--allow-control` declares the queryable `rig/<rig>/command/*`; an operator
//! sends the same JSON as to `rigctl serve`'s command service (`{"command", "arg"}`, parsed by
//! [`Operator`]) as a query on `rig/<rig>/command/<user>`, where `<user>` is the name the
//! router authenticated the operator's session with (transport/auth/usrpwd/user of its Zenoh
//! configuration).
//!
//! Who may is the router's decision, not the bridge's: Zenoh's access control runs where the
//! caller's session is authenticated, so the lab router's rules admit a query on
//! `rig/*/command/alice` only from the session authenticated as `alice`
//! (deploy/zenoh/router.json5). A query the rules refuse never reaches the bridge; the router
//! logs the refusal with the caller (`rig-bridge --router` says it in its log, zenohd at its
//! trace level). What reaches the bridge is therefore from the user its key names, and the
//! bridge logs every command it takes, accepted or refused by rigd, with that user. A query on
//! `rig/<rig>/command/anonymous` (a caller with no credentials, where a router admits it) is
//! refused by the bridge itself, and logged.
//!
//! The user in the key is only as good as the router's rules: a router without access control
//! lets anyone name any user, which the bridge cannot tell (docs/operating.md says so).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Result, anyhow};
use rig_protocol::RigName;
use serde_json::{Value, json};
use zenoh::Wait;

use crate::ctl::Operator;

/// The key chunk of a caller without credentials.
pub const ANONYMOUS: &str = "anonymous";

/// How long an operator waits for the bridge's answer (rigd answers within a second).
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(3);

/// The command key of `rig` for `user`.
pub fn key(rig: &str, user: &str) -> String {
    super::key(rig, &format!("command/{user}"))
}

/// The bridge's command service: a thread that takes the queries one at a time (each waits
/// for rigd's answer, up to a second, off Zenoh's own threads).
pub struct Commands {
    thread: JoinHandle<()>,
}

impl Commands {
    pub fn join(self) {
        let _ = self.thread.join();
    }
}

/// What the bridge answers to a command `payload` from `user`: rigd's answer, or why not.
/// Logged either way, with the user.
pub fn answer(rig: &RigName, user: &str, payload: &[u8]) -> Result<Vec<u8>, String> {
    let what = String::from_utf8_lossy(payload).into_owned();
    let result = if user == ANONYMOUS {
        Err(format!(
            "refused: the caller has no Zenoh credentials (commands need a user the lab \
             router authenticates and its access control admits for rig/{}/command)",
            rig.as_str()
        ))
    } else if RigName::new(user).is_err() {
        Err(format!("refused: {user:?} is not a user name"))
    } else {
        crate::serve::command_call(rig, payload).map_err(|e| format!("{e:#}"))
    };
    match &result {
        Ok(reply) => rig_runtime::say!(
            "rig-bridge {}: command {what} from {user}: accepted: {}",
            rig.as_str(),
            String::from_utf8_lossy(reply)
        ),
        Err(e) => rig_runtime::say!(
            "rig-bridge {}: command {what} from {user}: {e}",
            rig.as_str()
        ),
    }
    result
}

/// What a Zenoh router's log says of the callers it refused, as the router's log lines: its
/// access control's denials (`<zid> on <subject> is unauthorized to <action> on <key>`, trace
/// level) and the user/password handshakes it failed (debug). Zenoh 1.10 evaluates every
/// action on a key when a key is first used (`caching permissions for `<key>` ...`) and logs
/// those verdicts in the same words: they are no attempts, so the verdicts on the key being
/// cached, right after that line, are not reported. One per thread of the router (the
/// verdicts of a caching pass come on the thread that began it).
#[derive(Debug, Default)]
pub struct RefusalLog {
    caching: Option<String>,
}

impl RefusalLog {
    /// The log line for one of the router's messages, or None.
    pub fn line(&mut self, message: &str) -> Option<String> {
        if let Some(rest) = message
            .split_once("caching permissions for `")
            .map(|(_, r)| r)
        {
            self.caching = rest.split_once('`').map(|(k, _)| k.to_string());
            return None;
        }
        if let Some((who, rest)) = message.split_once(" is unauthorized to ") {
            let (action, key) = rest.split_once(" on ").unwrap_or((rest, "?"));
            let key = key.trim_matches('"');
            let cached = who.starts_with("Using cached result: ");
            if !cached && self.caching.as_deref() == Some(key) {
                return None;
            }
            self.caching = None;
            let who = who.strip_prefix("Using cached result: ").unwrap_or(who);
            let (zid, subject) = who.split_once(" on ").unwrap_or((who, ""));
            let user = subject
                .split_once("Username(")
                .and_then(|(_, r)| r.split_once(')'))
                .map(|(u, _)| u);
            let caller = match user {
                Some(u) => format!("user {u} (session {zid})"),
                None => format!("session {zid}"),
            };
            let mut parts = key.split('/');
            return Some(
                match (parts.next(), parts.next(), parts.next(), parts.next()) {
                    (Some("rig"), Some(rig), Some("command"), Some(claimed)) => {
                        let claim = match user {
                            Some(u) if u != claimed => format!(" in the name of {claimed}"),
                            _ => String::new(),
                        };
                        format!(
                            "refused a command for rig {rig} from {caller}{claim}: the access \
                         control does not admit it"
                        )
                    }
                    _ => format!("access control refused {caller} to {action} on {key}"),
                },
            );
        }
        // An admitted action on the key being cached is part of the same pass.
        let admitted_key = message
            .split_once(" is authorized to ")
            .and_then(|(_, r)| r.split_once(" on "))
            .map(|(_, k)| k.trim_matches('"'));
        if admitted_key.is_none() || admitted_key != self.caching.as_deref() {
            self.caching = None;
        }
        message
            .contains("UsrPwd extension")
            .then(|| format!("refused a session at the handshake (credentials): {message}"))
    }
}

/// Declares the bridge's command queryable and starts its thread (until `stop`).
pub fn serve(session: &zenoh::Session, rig: &RigName, stop: Arc<AtomicBool>) -> Result<Commands> {
    let queryable = session
        .declare_queryable(key(rig.as_str(), "*"))
        .wait()
        .map_err(|e| anyhow!("cannot declare the command queryable: {e}"))?;
    let rig = rig.clone();
    let thread = std::thread::Builder::new()
        .name("rig-bridge-commands".into())
        .spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(q)) = queryable.recv_timeout(Duration::from_millis(100)) else {
                    continue;
                };
                let user = q
                    .key_expr()
                    .as_str()
                    .rsplit('/')
                    .next()
                    .unwrap_or(ANONYMOUS)
                    .to_string();
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let reply = match answer(&rig, &user, &payload) {
                    Ok(bytes) => q.reply(q.key_expr().clone(), bytes).wait(),
                    Err(e) => q
                        .reply_err(json!({"ok": false, "error": e}).to_string())
                        .wait(),
                };
                if let Err(e) = reply {
                    rig_runtime::say!("rig-bridge: cannot answer the command of {user}: {e}");
                }
            }
        })?;
    Ok(Commands { thread })
}

/// Why a command went unanswered, from what the rig's bridge says of itself: read-only, or
/// taking commands (then the router's access control dropped this one), or not there.
fn unanswered(session: &zenoh::Session, rig: &str, user: &str, key: &str) -> anyhow::Error {
    let state = super::fleet::ask(session, &super::key(rig, super::BRIDGE_EVENTS))
        .ok()
        .flatten()
        .and_then(|(bytes, _)| serde_json::from_slice::<Value>(&bytes).ok());
    let why = match state.as_ref().map(|s| s["control"].as_bool()) {
        Some(Some(true)) => format!(
            "the lab router's access control refused it: user {user} may not command rig \
             {rig} (an operator's credentials go in --zenoh-config; deploy/zenoh/ shows the \
             rules)"
        ),
        Some(Some(false)) => {
            format!("rig {rig}'s rig-bridge is read-only (it runs without --allow-control)")
        }
        _ => format!("no rig-bridge of rig {rig} answers (rigctl fleet lists the live rigs)"),
    };
    anyhow!(
        "no answer on {key} within {:.0} s: {why}",
        ANSWER_TIMEOUT.as_secs_f64()
    )
}

/// Sends an operator command to `rig` through the lab's Zenoh as `user` (None: anonymous);
/// rigd's answer as rigctl prints it.
pub fn send(
    session: &zenoh::Session,
    rig: &str,
    user: Option<&str>,
    op: &Operator,
) -> Result<String> {
    let user = user.unwrap_or(ANONYMOUS);
    let key = key(rig, user);
    let replies = session
        .get(&key)
        .payload(op.request_json().to_string())
        .timeout(ANSWER_TIMEOUT)
        .wait()
        .map_err(|e| anyhow!("cannot send the command on {key}: {e}"))?;
    let Ok(reply) = replies.recv() else {
        return Err(unanswered(session, rig, user, &key));
    };
    match reply.result() {
        Ok(sample) => {
            let v: Value = serde_json::from_slice(&sample.payload().to_bytes())
                .map_err(|e| anyhow!("the bridge's answer is not JSON: {e}"))?;
            Ok(v["message"].as_str().unwrap_or_default().to_string())
        }
        Err(e) => {
            let text = e.payload().try_to_string().map_or_else(
                |_| "an answer that is not text".to_string(),
                |s| s.into_owned(),
            );
            let v: Value = serde_json::from_str(&text).unwrap_or(Value::String(text.clone()));
            Err(anyhow!(
                "rig {rig}: {}",
                v["error"].as_str().map_or(text.clone(), str::to_string)
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_router_s_refusals_are_told_apart_from_its_chatter_and_its_caching() {
        // Lines of zenoh 1.10's access control and user/password handshake.
        let mut log = RefusalLog::default();
        let subject = "Interface(lo)+Username(desk)+Transport(Tcp)+49b9";
        let m = log.line(&format!(
            "49b9 on {subject} is unauthorized to Query (ingress) on rig/za/command/desk"
        ));
        assert_eq!(
            m.as_deref(),
            Some(
                "refused a command for rig za from user desk (session 49b9): the access \
                 control does not admit it"
            )
        );
        let m = log.line(&format!(
            "49b9 on {subject} is unauthorized to Query (ingress) on rig/za/command/alice"
        ));
        assert!(
            m.unwrap()
                .contains("from user desk (session 49b9) in the name of alice")
        );
        let m =
            log.line("Using cached result: ed8e is unauthorized to Put (ingress) on rig/za/accel");
        assert_eq!(
            m.as_deref(),
            Some("access control refused session ed8e to Put (ingress) on rig/za/accel")
        );
        // A caching pass: its verdicts are not attempts; the attempt after it is.
        assert_eq!(
            log.line("ACL (ingress): caching permissions for `rig/za/accel` ..."),
            None
        );
        for (verdict, action) in [
            ("unauthorized", "Query (ingress)"),
            ("authorized", "Put (ingress)"),
            ("unauthorized", "Delete (ingress)"),
        ] {
            let v = format!("f032 on {subject} is {verdict} to {action} on rig/za/accel");
            assert_eq!(log.line(&v), None, "{v}");
        }
        let v = format!("f032 on {subject} is unauthorized to Put (ingress) on rig/za/coil");
        assert!(log.line(&v).is_some(), "another key is an attempt");
        let m = log
            .line("UsrPwd extension - Recv OpenSyn. Invalid password.")
            .unwrap();
        assert!(
            m.contains("handshake") && m.contains("Invalid password"),
            "{m}"
        );
        for chatter in [
            "ed8e on subject 1 is authorized to put on rig/za/accel",
            "Using cached result: ed8e is authorized to query on rig/za/status",
            "Access control is enabled",
        ] {
            assert_eq!(log.line(chatter), None, "{chatter}");
        }
    }
}
