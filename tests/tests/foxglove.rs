//! `rigctl serve`: the Foxglove WebSocket bridge, tested with a client that speaks the
//! protocol (subprotocol `foxglove.sdk.v1`: JSON `serverInfo`/`advertise`, `subscribe`, binary
//! message data 0x01 | u32 subscription | u64 log time | payload). Every message is decoded
//! from the schema text the server advertised (tests/src/ros2.rs), not from the Rust
//! structs. The tests of this file run one at a time: they pace plant-sim in real time.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rig_tests::Rig;
use rig_tests::ros2::{Schema, Value as Field};
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

static SERIAL: Mutex<()> = Mutex::new(());

/// A Foxglove WebSocket client: what the server said at the handshake.
struct Fox {
    ws: WebSocket<TcpStream>,
    info: Value,
    /// topic → advertised channel.
    channels: BTreeMap<String, Value>,
    services: Vec<Value>,
}

impl Fox {
    fn connect(port: u16) -> Self {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1, foxglove.websocket.v1".parse().unwrap(),
        );
        let stream = TcpStream::connect(("127.0.0.1", port)).expect("connect to rigctl serve");
        stream
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let (ws, resp) = tungstenite::client(req, stream).expect("WebSocket handshake");
        assert_eq!(
            resp.headers()["Sec-WebSocket-Protocol"],
            "foxglove.sdk.v1",
            "subprotocol"
        );
        let mut fox = Self {
            ws,
            info: Value::Null,
            channels: BTreeMap::new(),
            services: Vec::new(),
        };
        // serverInfo, then advertise (and advertiseServices when there are services).
        let start = Instant::now();
        while fox.info.is_null() || fox.channels.len() < 7 {
            assert!(start.elapsed() < Duration::from_secs(10), "no advertise");
            if let Message::Text(t) = fox.ws.read().expect("read the handshake messages") {
                fox.text(&t);
            }
        }
        fox
    }

    fn text(&mut self, t: &str) {
        let v: Value = serde_json::from_str(t).expect("server text is JSON");
        match v["op"].as_str() {
            Some("serverInfo") => self.info = v,
            Some("advertise") => {
                for c in v["channels"].as_array().unwrap() {
                    self.channels
                        .insert(c["topic"].as_str().unwrap().to_string(), c.clone());
                }
            }
            Some("advertiseServices") => self
                .services
                .extend(v["services"].as_array().unwrap().clone()),
            _ => {}
        }
    }

    /// Waits for the services the server advertises after its channels.
    fn wait_services(&mut self) {
        let start = Instant::now();
        while self.services.is_empty() {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "no advertiseServices"
            );
            if let Message::Text(t) = self.ws.read().expect("read advertiseServices") {
                self.text(&t);
            }
        }
    }

    fn subscribe(&mut self, id: u32, topic: &str) {
        let ch = self.channels[topic]["id"].as_u64().unwrap();
        let msg = json!({"op": "subscribe", "subscriptions": [{"id": id, "channelId": ch}]});
        self.ws.send(Message::text(msg.to_string())).unwrap();
    }

    /// The next binary message data: (subscription id, payload).
    fn next_data(&mut self) -> (u32, Vec<u8>) {
        loop {
            match self.ws.read().expect("read message data") {
                Message::Binary(b) if b.first() == Some(&1) => {
                    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                    return (sub, b[13..].to_vec());
                }
                Message::Text(t) => self.text(&t),
                _ => {}
            }
        }
    }

    /// The decoder of a channel, from the schema text the server advertised.
    fn schema(&self, topic: &str) -> Schema {
        let c = &self.channels[topic];
        assert_eq!(c["encoding"], "cdr", "{c}");
        assert_eq!(c["schemaEncoding"], "ros2msg", "{c}");
        Schema::parse(
            c["schemaName"].as_str().unwrap(),
            c["schema"].as_str().unwrap(),
        )
        .unwrap_or_else(|e| panic!("{topic}: {e}"))
    }
}

fn field(fields: &[(String, Field)], name: &str) -> f64 {
    fields
        .iter()
        .find(|(n, _)| n == name)
        .and_then(|(_, v)| v.as_f64())
        .unwrap_or_else(|| panic!("no numeric field {name}"))
}

/// Starts `rigctl serve` on a free port; returns its index and the port.
fn serve(rig: &mut Rig, extra: &[&str]) -> (usize, u16) {
    let name = rig.name.clone();
    let mut args = vec![
        "serve",
        "--rig",
        &name,
        "--foxglove",
        "127.0.0.1:0",
        "--json",
    ];
    args.extend_from_slice(extra);
    let i = rig.spawn("serve", "rigctl", &args, &[]);
    let start = Instant::now();
    loop {
        let err = rig.proc(i).stderr_text();
        if let Some(rest) = err.split("on ws://127.0.0.1:").nth(1) {
            let port: String = rest.chars().take_while(char::is_ascii_digit).collect();
            return (i, port.parse().unwrap());
        }
        assert!(
            start.elapsed() < Duration::from_secs(10) && rig.proc(i).is_running(),
            "serve did not start: {}",
            rig.logs()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// What client A saw of the telemetry.
struct Seen {
    messages: u64,
    seconds: f64,
    /// Sequence numbers missing from what A received, beyond those rigd itself lost or
    /// skipped as too old (its `samples-skipped` events, which come after the jump).
    gaps: u64,
    events: u64,
}

/// Client A: telemetry, events and status for `seconds`, every message decoded and the
/// telemetry's sequence checked.
fn watch(port: u16, seconds: f64, started: &AtomicBool) -> Seen {
    let mut a = Fox::connect(port);
    let topics: Vec<String> = a.channels.keys().cloned().collect();
    let topic = |s: &str| topics.iter().find(|t| t.ends_with(s)).unwrap().clone();
    let (tele, events, status) = (topic("/telemetry"), topic("/events"), topic("/status"));
    let decoders = [a.schema(&tele), a.schema(&events), a.schema(&status)];
    a.subscribe(1, &tele);
    a.subscribe(2, &events);
    a.subscribe(3, &status);
    let mut seen = Seen {
        messages: 0,
        seconds: 0.0,
        gaps: 0,
        events: 0,
    };
    let mut last: Option<(f64, f64)> = None;
    let (mut jumps, mut skipped) = (Vec::new(), Vec::new());
    let mut t0 = None;
    while t0.is_none_or(|t: Instant| t.elapsed().as_secs_f64() < seconds) {
        let (sub, payload) = a.next_data();
        let fields = decoders[sub as usize - 1]
            .decode(&payload)
            .unwrap_or_else(|e| panic!("subscription {sub}: {e}"));
        match sub {
            1 => {
                let (seq, lost) = (field(&fields, "seq"), field(&fields, "lost_samples"));
                if t0.is_none() {
                    t0 = Some(Instant::now());
                    started.store(true, Ordering::Relaxed);
                } else {
                    seen.messages += 1;
                }
                if let Some((s, l)) = last {
                    let missing = (seq - s - 1.0 - (lost - l)).max(0.0);
                    if missing > 0.0 {
                        jumps.push(((seq - missing) as u64, (seq - 1.0) as u64));
                    }
                }
                last = Some((seq, lost));
                assert!(field(&fields, "mass_accel_mps2").is_finite());
            }
            2 => {
                seen.events += 1;
                if field(&fields, "kind") == rig_protocol::EventKind::SamplesSkipped as u32 as f64 {
                    skipped.push((
                        field(&fields, "value_a") as u64,
                        field(&fields, "value_b") as u64,
                    ));
                }
            }
            _ => assert!(field(&fields, "sample_rate_hz") >= 0.0),
        }
    }
    seen.seconds = t0.unwrap().elapsed().as_secs_f64();
    seen.gaps = rig_client::record::uncovered(&jumps, &skipped);
    seen
}

#[test]
fn foxglove_clients_get_decodable_telemetry_at_full_rate_and_come_and_go_freely() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("foxglove");
    rig.rigd(&[]);
    let plant = rig.plant(&["--pulse", "impulse", "--repeat", "2", "--duration", "30"]);
    let (srv, port) = serve(&mut rig, &[]);

    let started = AtomicBool::new(false);
    let seen = std::thread::scope(|s| {
        let a = s.spawn(|| watch(port, 6.0, &started));
        while !started.load(Ordering::Relaxed) && !a.is_finished() {
            std::thread::sleep(Duration::from_millis(10));
        }
        // Client B: joins, reads, leaves, five times; the last time it just drops the TCP
        // connection, as a laptop that loses the Wi-Fi does.
        let t = Instant::now();
        for round in 0..5 {
            // Stage changes for the events stream.
            let _ = rig.rigctl(&[if round % 2 == 0 { "disarm" } else { "arm" }]);
            let mut b = Fox::connect(port);
            assert!(
                b.services.is_empty()
                    && !b.info["capabilities"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|c| c == "services" || c == "clientPublish"),
                "read-only by default: {}",
                b.info
            );
            let tele = b
                .channels
                .keys()
                .find(|t| t.ends_with("/telemetry"))
                .unwrap()
                .clone();
            let schema = b.schema(&tele);
            b.subscribe(7, &tele);
            for _ in 0..500 {
                let (sub, payload) = b.next_data();
                assert_eq!(sub, 7);
                schema.decode(&payload).expect("B decodes telemetry");
            }
            if round < 4 {
                b.ws.close(None).unwrap();
                while b.ws.read().is_ok() {}
            }
            eprintln!(
                "client B round {round} done at {:.2} s",
                t.elapsed().as_secs_f64()
            );
            std::thread::sleep(Duration::from_millis(300));
        }
        a.join().expect("client A")
    });
    let rate = seen.messages as f64 / seen.seconds;
    eprintln!(
        "client A: {} telemetry messages in {:.2} s ({rate:.0}/s), {} gaps, {} events",
        seen.messages, seen.seconds, seen.gaps, seen.events
    );
    assert!(rate >= 500.0, "{rate:.0} telemetry messages/s");
    assert_eq!(
        seen.gaps, 0,
        "client A lost telemetry while B came and went"
    );
    assert!(
        seen.events >= 1,
        "events reach the client (the impulses' stage changes)"
    );

    // The bridge only subscribed: rigd saw every sample.
    let st = rig.rigctl(&["status", "--json"]);
    let st: Value = serde_json::from_slice(&st.stdout).unwrap();
    assert_eq!(st["lost_samples"], 0, "{st:#}");
    rig.proc(srv).signal(libc::SIGINT);
    assert!(rig.wait(srv, Duration::from_secs(10)).success());
    let summary = rig.proc(srv).json();
    let tele = &summary["streams"]["telemetry"];
    assert_eq!(tele["received"], tele["forwarded"], "{summary:#}");
    assert_eq!(tele["gaps"], 0, "{summary:#}");
    rig.proc(plant).signal(libc::SIGINT);
}

#[test]
fn with_allow_control_a_foxglove_client_operates_the_rig_and_is_refused_with_reasons() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("foxglovectl");
    rig.rigd(&[]);
    let (srv, port) = serve(&mut rig, &["--allow-control", "--decimate", "10"]);
    let mut c = Fox::connect(port);
    c.wait_services();
    let svc = c
        .services
        .iter()
        .find(|s| s["name"] == format!("/{}/command", rig.name))
        .unwrap_or_else(|| panic!("no command service: {:?}", c.services))
        .clone();
    let call = |c: &mut Fox, call_id: u32, request: Value| -> Result<Value, String> {
        let body = request.to_string();
        let mut m = vec![2u8];
        m.extend((svc["id"].as_u64().unwrap() as u32).to_le_bytes());
        m.extend(call_id.to_le_bytes());
        m.extend(4u32.to_le_bytes());
        m.extend(b"json");
        m.extend(body.as_bytes());
        c.ws.send(Message::binary(m)).unwrap();
        loop {
            match c.ws.read().expect("service answer") {
                Message::Binary(b) if b[0] == 3 => {
                    assert_eq!(u32::from_le_bytes(b[5..9].try_into().unwrap()), call_id);
                    let n = u32::from_le_bytes(b[9..13].try_into().unwrap()) as usize;
                    return Ok(serde_json::from_slice(&b[13 + n..]).unwrap());
                }
                Message::Text(t) => {
                    let v: Value = serde_json::from_str(&t).unwrap();
                    if v["op"] == "serviceCallFailure" {
                        return Err(v["message"].as_str().unwrap().to_string());
                    }
                }
                _ => {}
            }
        }
    };
    let status = |rig: &Rig| -> Value {
        serde_json::from_slice(&rig.rigctl(&["status", "--json"]).stdout).unwrap()
    };
    let r = call(&mut c, 1, json!({"command": "disarm"})).expect("disarm");
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(status(&rig)["armed"], false);
    let r = call(&mut c, 2, json!({"command": "mode", "arg": "passive-off"})).unwrap();
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(status(&rig)["mode"], "passive-off");
    let r = call(
        &mut c,
        3,
        json!({"command": "get", "arg": "residual.hysteresis"}),
    )
    .unwrap();
    assert!(
        r["message"]
            .as_str()
            .unwrap()
            .starts_with("residual.hysteresis = "),
        "{r}"
    );
    for (id, bad, why) in [
        (4, json!({"command": "launch"}), "unknown command"),
        (5, json!({"command": "mode", "arg": "fast"}), "use combined"),
        (6, json!({"arg": "x"}), "no \"command\""),
        (
            7,
            json!({"command": "set", "arg": "no.such.key=1"}),
            "rigd refused",
        ),
    ] {
        let e = call(&mut c, id, bad).expect_err("refused");
        assert!(e.contains(why), "{e}");
    }
    rig.proc(srv).signal(libc::SIGINT);
    assert!(rig.wait(srv, Duration::from_secs(10)).success());
}

#[test]
fn the_bridge_starts_before_rigd_and_keeps_serving_across_a_rigd_crash_and_restart() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::new("foxglovecrash");
    // The bridge first: the services do not exist yet.
    let (srv, port) = serve(&mut rig, &["--decimate", "10"]);
    let mut c = Fox::connect(port);
    let tele = c
        .channels
        .keys()
        .find(|t| t.ends_with("/telemetry"))
        .unwrap()
        .clone();
    let schema = c.schema(&tele);
    c.subscribe(1, &tele);
    let seq_of = |c: &mut Fox| field(&schema.decode(&c.next_data().1).unwrap(), "seq");
    let d = rig.rigd(&[]);
    let _plant = rig.plant(&["--duration", "30"]);
    let before = seq_of(&mut c);
    rig.proc(d).signal(libc::SIGKILL);
    rig.wait(d, Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(500));
    rig.rigd(&[]);
    // The new rigd's telemetry comes through the same subscription. Telemetry's seq is the
    // sample's: the plant ran on without a controller for 0.5 s, so the first row of the new
    // rigd comes after a jump of thousands of samples.
    let start = Instant::now();
    let (mut last, mut jump, mut after) = (before, None, 0);
    while after < 100 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "no telemetry of the new rigd: {}",
            rig.logs()
        );
        let seq = seq_of(&mut c);
        if jump.is_none() && seq - last > 4000.0 {
            jump = Some((last, seq));
        }
        after += u32::from(jump.is_some());
        last = seq;
    }
    eprintln!("telemetry seq {before} before the crash, {jump:?} across the restart");
    assert!(rig.proc(srv).is_running(), "{}", rig.logs());
    assert!(
        rig.proc(srv).stderr_text().contains("was silent for"),
        "the bridge says the stream went quiet: {}",
        rig.logs()
    );
}
