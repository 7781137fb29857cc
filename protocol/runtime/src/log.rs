//! The processes' log: tracing to stderr, coloured only on a terminal, no targets.

use tracing_subscriber::layer::{Identity, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer, Registry};

/// Installs the process's subscriber with the filter `filter` (tracing syntax); a filter that
/// does not parse falls back to `fallback`. Called once, first thing in `main`.
pub fn init(filter: &str, fallback: &str) {
    init_with(filter, fallback, Identity::new());
}

/// [`init`] with a layer of the process's own beside the log, which sees every event its
/// own filter lets through whatever `filter` keeps from the log (rig-bridge's router reads
/// Zenoh's refusals at trace level this way without printing Zenoh's trace).
pub fn init_with<L>(filter: &str, fallback: &str, extra: L)
where
    L: Layer<Registry> + Send + Sync + 'static,
{
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .with_filter(EnvFilter::try_new(filter).unwrap_or_else(|_| EnvFilter::new(fallback)));
    tracing_subscriber::registry().with(extra).with(log).init();
}
