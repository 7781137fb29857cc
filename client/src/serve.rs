//! `rigctl serve`: the rig live in Foxglove. A Foxglove WebSocket server (the official SDK)
//! advertises every stream of the rig with the recordings' ROS 2 schemas (`ros2msg` text, CDR
//! messages), so the Foxglove app decodes them as it decodes a recording. The streams come
//! from the same reader thread as `rigctl record`: subscribers only, so rigd never waits for
//! the bridge, and a slow client loses its own oldest messages (the server's per-client
//! backlog), never anyone else's. Read-only unless `--allow-control`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use crossbeam::channel::RecvTimeoutError;
use foxglove::websocket::{
    ChannelView, Client, ServerListener,
    service::{Request, Service, ServiceSchema},
};
use foxglove::{ChannelBuilder, RawChannel, Schema, WebSocketServer};
use rig_protocol::RigName;
use serde_json::{Value, json};

use crate::ctl::{Ctl, Operator};
use crate::mcapfmt::STREAMS;
use crate::record::{Feed, Msg, NAMES};

#[derive(Debug, clap::Args, Clone)]
pub struct ServeArgs {
    /// Where the Foxglove WebSocket server listens (0.0.0.0:8765 to serve the lab's network;
    /// port 0 picks a free one, printed at start).
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:8765")]
    pub foxglove: String,
    /// Forward every Nth message of the per-sample streams (samples, coil commands,
    /// telemetry, simulator truth); 1 is the full rate. Events and status always go.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub decimate: u32,
    /// Let Foxglove clients send operator commands through the service /<rig>/command
    /// (JSON {"command": "arm"|"disarm"|"reset"|"mode"|"set"|"get", "arg": "..."}, as
    /// rigctl's subcommands). Without it the bridge is read-only.
    #[arg(long)]
    pub allow_control: bool,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `HOST:PORT` (`[::1]:8765` for IPv6) as the server binds it.
pub fn parse_listen(text: &str) -> Result<(String, u16)> {
    parse_host_port(&format!("--foxglove {text:?}"), text, "127.0.0.1:8765")
}

/// `HOST:PORT` (`[::1]:PORT` for IPv6) as a user types it, for `what` (the option and its
/// value, in the errors, with `example`).
pub(crate) fn parse_host_port(what: &str, text: &str, example: &str) -> Result<(String, u16)> {
    let (host, port) = text.rsplit_once(':').with_context(|| {
        format!("{what}: write HOST:PORT, e.g. {example} (the port is missing)")
    })?;
    let host = host
        .strip_prefix('[')
        .and_then(|h| h.strip_suffix(']'))
        .unwrap_or(host);
    if host.is_empty() || host.contains(char::is_whitespace) {
        bail!("{what}: the host is missing: write HOST:PORT, e.g. {example}");
    }
    let port = port.parse::<u16>().with_context(|| {
        format!("{what}: the port must be 0..65535 (HOST:PORT, e.g. {example})")
    })?;
    Ok((host.to_string(), port))
}

fn is_loopback(host: &str) -> bool {
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Which messages of each stream go out: the per-sample streams every `every`th, the others
/// all. Per stream, so a decimated telemetry still has every status.
#[derive(Debug, Clone)]
pub struct Decimate {
    every: u32,
    seen: [u32; 7],
}

/// The streams with one message per sample (indices of [`STREAMS`]): accel, coil,
/// telemetry, truth.
const PER_SAMPLE: [bool; 7] = [true, true, true, false, false, true, false];

/// Whether stream `i` has one message per sample (false for any index past the seven, the
/// snapshots').
pub(crate) fn per_sample(i: usize) -> bool {
    PER_SAMPLE.get(i).copied().unwrap_or(false)
}

impl Decimate {
    pub fn new(every: u32) -> Self {
        Self {
            every: every.max(1),
            seen: [0; 7],
        }
    }

    /// Whether this message of `stream` is forwarded.
    pub fn keep(&mut self, stream: usize) -> bool {
        if !per_sample(stream) {
            return true;
        }
        let n = self.seen[stream];
        self.seen[stream] = if n + 1 == self.every { 0 } else { n + 1 };
        n == 0
    }
}

/// Says who subscribed to what, and counts the subscriptions in force.
struct Listener {
    subscriptions: AtomicUsize,
}

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let n = self.subscriptions.fetch_add(1, Ordering::Relaxed) + 1;
        rig_runtime::say!(
            "rigctl serve: client {} subscribed {} ({n} subscriptions)",
            u32::from(client.id()),
            channel.topic()
        );
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        let n = self
            .subscriptions
            .fetch_sub(1, Ordering::Relaxed)
            .saturating_sub(1);
        rig_runtime::say!(
            "rigctl serve: client {} unsubscribed {} ({n} subscriptions)",
            u32::from(client.id()),
            channel.topic()
        );
    }
}

/// The answer to a call of /<rig>/command: rigd's answer, or why not.
pub fn command_call(rig: &RigName, payload: &[u8]) -> Result<Vec<u8>> {
    let req: Value = serde_json::from_slice(payload)
        .map_err(|e| anyhow!("the request must be JSON {{\"command\", \"arg\"}}: {e}"))?;
    let command = req["command"]
        .as_str()
        .ok_or_else(|| anyhow!("the request has no \"command\" string"))?;
    let arg = req["arg"].as_str();
    let op = Operator::parse(command, arg)?;
    let message = op.send(&mut Ctl::connect(rig)?)?;
    Ok(serde_json::to_vec(
        &json!({"ok": true, "message": message}),
    )?)
}

const COMMAND_REQUEST_SCHEMA: &str = r#"{"type": "object", "properties": {
  "command": {"type": "string", "enum": ["arm", "disarm", "reset", "mode", "set", "get"]},
  "arg": {"type": "string", "description": "mode name, KEY=VALUE for set, KEY for get"}},
  "required": ["command"]}"#;
const COMMAND_RESPONSE_SCHEMA: &str = r#"{"type": "object", "properties": {
  "ok": {"type": "boolean"}, "message": {"type": "string"}}}"#;

fn command_service(rig: &RigName) -> Service {
    let schema = ServiceSchema::new("rig_msgs/srv/Command")
        .with_request(
            "json",
            Schema::new("Command", "jsonschema", COMMAND_REQUEST_SCHEMA.as_bytes()),
        )
        .with_response(
            "json",
            Schema::new(
                "CommandResult",
                "jsonschema",
                COMMAND_RESPONSE_SCHEMA.as_bytes(),
            ),
        );
    let rig = rig.clone();
    // Blocking: the answer waits for rigd (up to a second), off the server's poll loop.
    Service::builder(format!("/{}/command", rig.as_str()), schema).blocking_handler_fn(
        move |req: Request| {
            let answer = command_call(&rig, req.payload()).map_err(|e| format!("{e:#}"));
            rig_runtime::say!(
                "rigctl serve: client {} called command {}: {}",
                u32::from(req.client_id()),
                String::from_utf8_lossy(req.payload()),
                answer.as_ref().map_or_else(|e| e.clone(), |_| "ok".into())
            );
            answer
        },
    )
}

/// One raw channel per stream, topics as in the recordings (`/<rig>/<stream>`).
fn channels(rig: &RigName, ctx: &Arc<foxglove::Context>) -> Result<Vec<Arc<RawChannel>>> {
    STREAMS
        .iter()
        .map(|s| {
            ChannelBuilder::new(format!("/{}/{}", rig.as_str(), s.suffix))
                .context(ctx)
                .message_encoding("cdr")
                .schema(Schema::new(
                    s.schema,
                    "ros2msg",
                    s.schema_text().into_bytes(),
                ))
                .build_raw()
                .map_err(|e| anyhow!("cannot create the channel of {}: {e}", s.suffix))
        })
        .collect()
}

/// Messages queued per client before its oldest are dropped: 0.4 s of the full 10 kHz
/// telemetry with the other per-sample streams.
const BACKLOG: usize = 16_384;

pub fn run(rig: &RigName, a: &ServeArgs) -> Result<()> {
    let (host, port) = parse_listen(&a.foxglove)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration {d}: give a positive number of seconds");
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    }
    if a.allow_control && !is_loopback(&host) {
        rig_runtime::say!(
            "rigctl serve: --allow-control on {host}: every client that reaches this address \
             can arm, disarm and retune the rig"
        );
    }
    let ctx = foxglove::Context::new();
    let channels = channels(rig, &ctx)?;
    let listener = Arc::new(Listener {
        subscriptions: AtomicUsize::new(0),
    });
    let mut server = WebSocketServer::new()
        .name(format!("rigctl serve {}", rig.as_str()))
        .bind(host.clone(), port)
        .context(&ctx)
        .message_backlog_size(BACKLOG)
        .listener(listener.clone());
    if a.allow_control {
        server = server
            .services([command_service(rig)])
            .supported_encodings(["json"]);
    }
    let server = server
        .start_blocking()
        .map_err(|e| anyhow!("cannot serve Foxglove on {host}:{port}: {e}"))?;
    let feed = Feed::start(rig, "rigctl-serve", stop.clone(), false)?;
    rig_runtime::say!(
        "rigctl serve: rig {} on ws://{host}:{} for Foxglove ({}, {}){}",
        rig.as_str(),
        server.port(),
        if a.decimate == 1 {
            "full rate".to_string()
        } else {
            format!("every {}th per-sample message", a.decimate)
        },
        if a.allow_control {
            format!("commands allowed through /{}/command", rig.as_str())
        } else {
            "read-only".into()
        },
        a.duration
            .map_or(" until Ctrl-C".into(), |d| format!(" for {d} s"))
    );
    let started = Instant::now();
    let mut decimate = Decimate::new(a.decimate);
    let mut forwarded = forward(&feed, &channels, &mut decimate, a, &stop);
    stop.store(true, Ordering::Relaxed);
    let Feed { join, messages, .. } = feed;
    let counts = join()?.streams;
    // What the reader drained at its stop goes out too: nothing received is held back.
    for m in messages.try_iter() {
        send(&m, &channels, &mut decimate, &mut forwarded);
    }
    let bound = server.port();
    server.stop().wait_blocking();
    let elapsed = started.elapsed().as_secs_f64();
    let summary = json!({
        "rig": rig.as_str(),
        "listen": format!("{host}:{bound}"),
        "duration_s": elapsed,
        "decimate": a.decimate,
        "control": a.allow_control,
        "streams": NAMES.iter().enumerate().map(|(i, n)| (n.to_string(), json!({
            "received": counts[i].messages, "forwarded": forwarded[i], "gaps": counts[i].gaps,
            "restarts": counts[i].restarts}))).collect::<serde_json::Map<_, _>>(),
    });
    rig_runtime::say!(
        "rigctl serve: {elapsed:.1} s, telemetry {} received, {} forwarded; events {}",
        counts[2].messages,
        forwarded[2],
        forwarded[3]
    );
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

/// One message to its channel, if the decimation keeps it.
fn send(m: &Msg, channels: &[Arc<RawChannel>], decimate: &mut Decimate, forwarded: &mut [u64; 7]) {
    if decimate.keep(m.stream) {
        channels[m.stream].log(m.cdr());
        forwarded[m.stream] += 1;
    }
}

/// Forwards the reader's messages to the channels until `stop` or the duration; returns
/// how many of each stream went out.
fn forward(
    feed: &Feed,
    channels: &[Arc<RawChannel>],
    decimate: &mut Decimate,
    a: &ServeArgs,
    stop: &AtomicBool,
) -> [u64; 7] {
    let started = Instant::now();
    let mut forwarded = [0u64; 7];
    while !stop.load(Ordering::Relaxed) {
        if let Some(d) = a.duration
            && started.elapsed().as_secs_f64() >= d
        {
            break;
        }
        match feed.messages.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => send(&m, channels, decimate, &mut forwarded),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(s) = feed.silences.try_recv() {
            rig_runtime::say!(
                "rigctl serve: {} was silent for {:.0} ms (its publisher stopped, stalled or restarted)",
                NAMES[s.stream],
                (s.to_ns - s.from_ns) as f64 / 1e6
            );
        }
    }
    forwarded
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listen_addresses() {
        assert_eq!(
            parse_listen("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(parse_listen("[::1]:0").unwrap(), ("::1".into(), 0));
        assert!(is_loopback("127.0.0.1") && is_loopback("::1") && is_loopback("localhost"));
        assert!(!is_loopback("0.0.0.0") && !is_loopback("rigpc.lab"));
        assert_eq!(
            parse_listen("rigpc.lab:9000").unwrap(),
            ("rigpc.lab".into(), 9000)
        );
        for (bad, why) in [
            ("8765", "HOST:PORT"),
            (":8765", "host is missing"),
            ("localhost:http", "port must be"),
            ("localhost:70000", "port must be"),
        ] {
            let e = parse_listen(bad).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn decimation_thins_the_per_sample_streams_only() {
        let mut d = Decimate::new(10);
        let kept = |d: &mut Decimate, s| (0..1000).filter(|_| d.keep(s)).count();
        for s in 0..7 {
            let n = kept(&mut d, s);
            assert_eq!(n, if PER_SAMPLE[s] { 100 } else { 1000 }, "{}", NAMES[s]);
        }
        // The first message of each stream goes out: a client sees the stream at once.
        let mut d = Decimate::new(1000);
        assert!(d.keep(2) && !d.keep(2));
        let mut all = Decimate::new(1);
        assert_eq!(kept(&mut all, 2), 1000);
    }

    #[test]
    fn the_per_sample_streams_are_those_of_the_names() {
        let per_sample: Vec<&str> = (0..7)
            .filter(|&i| PER_SAMPLE[i])
            .map(|i| NAMES[i])
            .collect();
        assert_eq!(per_sample, ["accel", "coil", "telemetry", "truth"]);
        for (i, s) in STREAMS.iter().enumerate() {
            assert!(
                s.suffix.contains(NAMES[i].split('_').next().unwrap()),
                "{}",
                s.suffix
            );
        }
    }
}
