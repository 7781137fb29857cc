//! rig-bridge: one rig's streams on the lab's Zenoh (rig_client::lab::bridge), and the lab's
//! router when it has none. Its own package, so that rigd and rig-daq link no Zenoh.

use std::cell::RefCell;
use std::fmt::Write as _;

use clap::Parser;
use rig_client::lab::bridge::{self, BridgeArgs};
use rig_client::lab::command::RefusalLog;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::Layer;
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::Context;

/// Where Zenoh 1.10 says whom its router refused: the access control's decisions (trace)
/// and the transport's failed handshakes, user/password among them (debug).
const ACCESS_CONTROL: &str = "zenoh::net::routing::interceptor::access_control";
const HANDSHAKE: &str = "zenoh_transport::unicast::establishment::accept";

/// The log's default filter.
const WARN: &str = "warn,zenoh::net::runtime::orchestrator=error,zenoh_link_tcp=error,\
                    zenoh_link_commons=error";

/// The router's refusals in its log, whatever the log's level: a lab's operator must see
/// who was turned away (a command the rules refuse never reaches a bridge to be logged).
struct Refusals;

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

thread_local! {
    static LOG: RefCell<RefusalLog> = RefCell::default();
}

impl<S: Subscriber> Layer<S> for Refusals {
    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        let mut m = Message(String::new());
        event.record(&mut m);
        if let Some(line) = LOG.with(|l| l.borrow_mut().line(&m.0)) {
            rig_runtime::say!("rig-bridge router: {line}");
        }
    }
}

fn main() {
    let args = BridgeArgs::parse();
    // Zenoh logs through tracing; its warnings and errors are worth an operator's eye, its
    // routine chatter is not, nor its warning at each try while the router is away (the
    // bridge says that once, as an event). RUST_LOG overrides.
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| WARN.into());
    // Only a router with access control refuses anyone; elsewhere its trace is not read.
    let refusals = args.router_config.is_some().then(|| {
        Refusals.with_filter(
            Targets::new()
                .with_target(ACCESS_CONTROL, Level::TRACE)
                .with_target(HANDSHAKE, Level::DEBUG),
        )
    });
    rig_runtime::log::init_with(&filter, WARN, refusals);
    if let Err(e) = bridge::run(&args) {
        rig_runtime::say!("rig-bridge: {e:#}");
        std::process::exit(1);
    }
}
