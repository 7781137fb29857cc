//! The lab's data plane on Zenoh: what `rig-bridge` puts on the network and what
//! `rigctl fleet`, `rigctl record --zenoh`, `rigctl monitor --zenoh` and the operator
//! commands over Zenoh read from it (docs/architecture.md, *A lab of rigs*).
//!
//! No protocol of our own: every stream of a rig is a Zenoh key `rig/<rig>/<stream>` whose
//! samples carry the recordings' bytes (the ROS 2 CDR encoding of [`crate::mcapfmt`]) with
//! the encoding `application/cdr;<schema name>`, and an attachment, [`Header`], that numbers
//! each stream's samples so that a receiver counts every gap. Discovery is Zenoh liveliness
//! (`rig/<rig>/alive`), the latest status and the event history are queryables, and who may
//! command a rig is decided by the router's access control ([`command`]).

pub mod bridge;
pub mod command;
pub mod fleet;
pub mod remote;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use rig_protocol::RigName;
use zenoh::Wait;

use crate::mcapfmt::{SNAPSHOT, STREAMS};
use crate::record::NAMES;

/// Where a process finds the lab's Zenoh: the router to connect to and an optional Zenoh
/// configuration file (credentials, TLS, access control: the Zenoh 1.10 JSON5 format).
#[derive(Debug, Clone, clap::Args)]
pub struct ZenohArgs {
    /// The lab's Zenoh router, e.g. tcp/192.168.1.10:7447 (rig-bridge --router or zenohd).
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub zenoh: Option<String>,
    /// A Zenoh configuration file (JSON5): user/password under transport/auth/usrpwd, TLS,
    /// timeouts; deploy/zenoh/ has examples. --zenoh names the router it connects to.
    #[arg(long, value_name = "FILE", global = true, requires = "zenoh")]
    pub zenoh_config: Option<PathBuf>,
}

/// The key expression of stream `suffix` of `rig`.
pub fn key(rig: &str, suffix: &str) -> String {
    format!("rig/{rig}/{suffix}")
}

/// The liveliness token a bridge holds while it runs.
pub fn alive_key(rig: &str) -> String {
    key(rig, "alive")
}

/// The bridge's own events (rigd silent or back, the router lost or found again): JSON.
pub const BRIDGE_EVENTS: &str = "bridge";

/// Index of the snapshot stream beside the seven of [`NAMES`].
pub const SNAPSHOT_STREAM: usize = 7;

/// Streams a bridge numbers: the seven of the recordings and the snapshots.
pub const STREAM_COUNT: usize = 8;

/// The topic suffix of stream `i` (`i` < [`STREAM_COUNT`]).
pub fn suffix(i: usize) -> &'static str {
    if i == SNAPSHOT_STREAM {
        SNAPSHOT.suffix
    } else {
        NAMES[i]
    }
}

/// The stream index of a key's last chunk.
pub fn stream_of(chunk: &str) -> Option<usize> {
    (0..STREAM_COUNT).find(|&i| suffix(i) == chunk)
}

/// The schema name of stream `i`, carried in the samples' encoding.
pub fn schema(i: usize) -> &'static str {
    if i == SNAPSHOT_STREAM {
        SNAPSHOT.schema
    } else {
        STREAMS[i].schema
    }
}

/// The Zenoh encoding of stream `i`'s samples: CDR with the ROS 2 schema name.
pub fn encoding(i: usize) -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_CDR.with_schema(schema(i))
}

/// The attachment of every sample a bridge publishes (and of its query replies), 48 bytes,
/// little-endian: the magic `RIGZ`, the format (1), then
/// - `session`: the bridge process's identity (its start time), so that a receiver tells a
///   restarted bridge (whose numbers start again) from a loss;
/// - `seq`: this stream's sample number from this bridge, 0, 1, 2, ... with no gap that the
///   bridge made itself (decimation counts only what goes out);
/// - `log_time`: the source time of the message (the recordings' log time), ns;
/// - `bridge_in_ns`: CLOCK_MONOTONIC when the bridge took it from iceoryx2, ns (on one
///   machine, a receiver's clock minus this is the network's delivery latency);
/// - `age_ns`: for a query's reply, how long ago the bridge received what it replies with;
///   0 for a live sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    pub session: u64,
    pub seq: u64,
    pub log_time: u64,
    pub bridge_in_ns: u64,
    pub age_ns: u64,
}

const MAGIC: [u8; 4] = *b"RIGZ";
const FORMAT: u32 = 1;
pub const HEADER_BYTES: usize = 48;

impl Header {
    pub fn encode(&self) -> [u8; HEADER_BYTES] {
        let mut b = [0u8; HEADER_BYTES];
        b[..4].copy_from_slice(&MAGIC);
        b[4..8].copy_from_slice(&FORMAT.to_le_bytes());
        for (i, v) in [
            self.session,
            self.seq,
            self.log_time,
            self.bridge_in_ns,
            self.age_ns,
        ]
        .into_iter()
        .enumerate()
        {
            b[8 + 8 * i..16 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b
    }

    /// None for anything that is not a header of this format.
    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != HEADER_BYTES || b[..4] != MAGIC || b[4..8] != FORMAT.to_le_bytes() {
            return None;
        }
        let word = |i: usize| u64::from_le_bytes(b[8 + 8 * i..16 + 8 * i].try_into().unwrap());
        Some(Self {
            session: word(0),
            seq: word(1),
            log_time: word(2),
            bridge_in_ns: word(3),
            age_ns: word(4),
        })
    }

    /// The header of a received sample or reply (None if it has none of ours).
    pub fn of(attachment: Option<&zenoh::bytes::ZBytes>) -> Option<Self> {
        attachment.and_then(|a| Self::decode(&a.to_bytes()))
    }
}

/// How a process joins the lab's Zenoh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A client of the lab's router (desks, the archive, operators): it fails at once when
    /// the router does not answer.
    Client,
    /// A bridge: a client that waits for its router at start for as long as it takes (a
    /// rig's PC may boot before the lab's router), as it does when the router goes later.
    Bridge,
    /// The router itself, listening on the endpoint (`rig-bridge --router`).
    Router,
}

/// A Zenoh configuration: `file` if given (else Zenoh's defaults), in `role`, with
/// `endpoint` to connect to (client) or to listen on (router), multicast scouting off (a
/// lab's routers are named, and tests stay on loopback), and a client that tries its router
/// again within a second after losing it (Zenoh's default backs off to 4 s).
pub fn config(endpoint: &str, file: Option<&Path>, role: Role) -> Result<zenoh::Config> {
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f)
            .map_err(|e| anyhow!("{}: not a Zenoh configuration: {e}", f.display()))?,
        None => zenoh::Config::default(),
    };
    let endpoint_json = serde_json::to_string(&[endpoint])?;
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow!("Zenoh configuration {k} = {v}: {e}"))
    };
    match role {
        Role::Client | Role::Bridge => {
            set(&mut c, "mode", r#""client""#)?;
            set(&mut c, "connect/endpoints", &endpoint_json)?;
            set(
                &mut c,
                "connect/retry",
                r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}"#,
            )?;
            if role == Role::Bridge {
                set(&mut c, "connect/timeout_ms", "-1")?;
            }
        }
        Role::Router => {
            set(&mut c, "mode", r#""router""#)?;
            set(&mut c, "listen/endpoints", &endpoint_json)?;
        }
    }
    set(&mut c, "scouting/multicast/enabled", "false")?;
    Ok(c)
}

/// Opens a Zenoh session of `role` on `endpoint`, saying what failed and what to check.
pub fn open(endpoint: &str, file: Option<&Path>, role: Role) -> Result<zenoh::Session> {
    check_endpoint(endpoint)?;
    let c = config(endpoint, file, role)?;
    zenoh::open(c).wait().map_err(|e| match role {
        Role::Client | Role::Bridge => anyhow!(
            "cannot reach the Zenoh router at {endpoint}: {e} (is a router running there — \
             rig-bridge --router or zenohd — and, if it asks for credentials, are they in \
             --zenoh-config?)"
        ),
        Role::Router => anyhow!("cannot run a Zenoh router on {endpoint}: {e}"),
    })
}

/// Runs a Zenoh router on `listen` (configured by `file`), connected to the router
/// `upstream` too if given (a lab of several routers).
pub fn open_router(
    listen: &str,
    file: Option<&Path>,
    upstream: Option<&str>,
) -> Result<zenoh::Session> {
    check_endpoint(listen)?;
    let mut c = config(listen, file, Role::Router)?;
    if let Some(up) = upstream {
        check_endpoint(up)?;
        c.insert_json5("connect/endpoints", &serde_json::to_string(&[up])?)
            .map_err(|e| anyhow!("cannot connect the router to {up}: {e}"))?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("cannot run a Zenoh router on {listen}: {e}"))
}

/// A Zenoh endpoint as a user types it: `tcp/HOST:PORT`.
pub fn check_endpoint(endpoint: &str) -> Result<()> {
    let Some((proto, addr)) = endpoint.split_once('/') else {
        bail!("Zenoh endpoint {endpoint:?}: write PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447");
    };
    if proto != "tcp" {
        bail!(
            "Zenoh endpoint {endpoint:?}: this build speaks tcp only (write tcp/HOST:PORT; \
             docs/operating.md, A lab of rigs, says why)"
        );
    }
    crate::serve::parse_host_port(
        &format!("Zenoh endpoint {endpoint:?}"),
        addr,
        "tcp/127.0.0.1:7447",
    )
    .map(drop)
}

/// A rig-name pattern as an operator writes it (`*`, `bench-*`, `*-left`, `bench-?` is not
/// one) as the one key chunk of Zenoh's syntax: a `*` inside a chunk is `$*` there, a lone
/// `*` stays. A pattern never spans chunks: a `/` is refused, and so is what no rig name
/// can contain.
pub fn rig_pattern(pattern: &str) -> Result<String> {
    if pattern == "*" {
        return Ok(pattern.into());
    }
    if pattern.is_empty() || pattern.contains('$') || pattern.contains("**") {
        bail!("rig pattern {pattern:?}: write a rig name with * for any characters (bench-*)");
    }
    for part in pattern.split('*') {
        if !part.is_empty() {
            RigName::new(part).map_err(|e| {
                anyhow!("rig pattern {pattern:?}: {e} (* stands for any characters)")
            })?;
        }
    }
    Ok(pattern.replace('*', "$*"))
}

/// Rigs whose bridge's liveliness token matches `pattern` (`*` for all, `bench-*`), sorted
/// by name.
pub fn live_rigs(
    session: &zenoh::Session,
    pattern: &str,
    timeout: Duration,
) -> Result<Vec<String>> {
    let replies = session
        .liveliness()
        .get(alive_key(&rig_pattern(pattern)?))
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow!("cannot ask for the live rigs: {e}"))?;
    let mut rigs = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result()
            && let Some(name) = rig_of(sample.key_expr().as_str())
        {
            rigs.push(name.to_string());
        }
    }
    rigs.sort();
    rigs.dedup();
    Ok(rigs)
}

/// The rig's name in a key `rig/<rig>/...`.
pub fn rig_of(key: &str) -> Option<&str> {
    let rest = key.strip_prefix("rig/")?;
    let name = rest.split('/').next()?;
    RigName::new(name).ok().map(|_| name)
}

/// The user name in a Zenoh configuration's transport/auth/usrpwd/user, if any: whom the
/// router authenticates this process as.
pub fn user_of(file: Option<&Path>) -> Result<Option<String>> {
    let Some(f) = file else { return Ok(None) };
    let c = zenoh::Config::from_file(f)
        .map_err(|e| anyhow!("{}: not a Zenoh configuration: {e}", f.display()))?;
    let user = c
        .get_json("transport/auth/usrpwd/user")
        .ok()
        .and_then(|j| serde_json::from_str::<Option<String>>(&j).ok().flatten());
    Ok(user)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_goes_and_comes_back_and_nothing_else_passes_for_one() {
        let h = Header {
            session: 7,
            seq: u64::MAX - 1,
            log_time: 123_456_789,
            bridge_in_ns: 42,
            age_ns: 3,
        };
        assert_eq!(Header::decode(&h.encode()), Some(h));
        let mut b = h.encode();
        b[0] = b'X';
        assert_eq!(Header::decode(&b), None);
        assert_eq!(Header::decode(&h.encode()[..40]), None);
        let mut v = h.encode();
        v[4] = 2;
        assert_eq!(
            Header::decode(&v),
            None,
            "another format is not read as this one"
        );
    }

    #[test]
    fn keys_and_streams() {
        assert_eq!(key("bench", "telemetry"), "rig/bench/telemetry");
        for i in 0..STREAM_COUNT {
            assert_eq!(stream_of(suffix(i)), Some(i));
        }
        assert_eq!(stream_of("alive"), None);
        assert_eq!(rig_of("rig/bench-2/status"), Some("bench-2"));
        assert_eq!(rig_of("other/bench/status"), None);
        assert_eq!(schema(2), "rig_msgs/msg/Telemetry");
        assert_eq!(
            encoding(2).to_string(),
            "application/cdr;rig_msgs/msg/Telemetry"
        );
    }

    #[test]
    fn rig_patterns_become_one_zenoh_chunk() {
        assert_eq!(rig_pattern("*").unwrap(), "*");
        assert_eq!(rig_pattern("bench-*").unwrap(), "bench-$*");
        assert_eq!(rig_pattern("*-left").unwrap(), "$*-left");
        assert_eq!(rig_pattern("bench-2").unwrap(), "bench-2");
        for p in ["", "a/b", "**", "a$*", "be nch*", "a*/b"] {
            assert!(rig_pattern(p).is_err(), "{p:?} is not a rig pattern");
        }
        // What passes is a key expression Zenoh takes (it refuses `rig/z*/alive`).
        for p in ["*", "z*", "*z", "a*b*c", "bench-1"] {
            let k = alive_key(&rig_pattern(p).unwrap());
            assert!(
                zenoh::key_expr::KeyExpr::try_from(k.as_str()).is_ok(),
                "{p}: {k}"
            );
        }
    }

    #[test]
    fn endpoints_are_checked_before_zenoh_sees_them() {
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        for (e, why) in [
            ("127.0.0.1:7447", "PROTOCOL/HOST:PORT"),
            ("udp/127.0.0.1:7447", "tcp only"),
            ("tcp/127.0.0.1", "port"),
            ("tcp/:7447", "HOST:PORT"),
            ("tcp/host:99999", "HOST:PORT"),
        ] {
            let m = check_endpoint(e).unwrap_err().to_string();
            assert!(m.contains(why), "{e}: {m}");
        }
    }
}
