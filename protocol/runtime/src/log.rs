//! The processes' log: tracing to stderr, coloured only on a terminal, no targets.

use tracing_subscriber::EnvFilter;

/// Installs the process's subscriber with the filter `filter` (tracing syntax); a filter that
/// does not parse falls back to `fallback`. Called once, first thing in `main`.
pub fn init(filter: &str, fallback: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_new(filter).unwrap_or_else(|_| EnvFilter::new(fallback)))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .init();
}
