//! rigd's identification thread: the control thread's [`Feed`] in, one fit per residual
//! decay out ([`rig_control::identify::Collector`]); the fits go back to the control thread,
//! which puts them in the status and raises the events. The fit allocates and takes
//! milliseconds, so it never runs on the control thread.

use std::convert::Infallible;
use std::time::Duration;

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender};
use rig_control::decayfit::DecayFit;
use rig_control::identify::{Collector, Feed};
use rig_runtime::lifecycle::{Flow, Task};

/// Feeds queued between the threads: 13 s of samples at 10 kHz, far more than a fit takes.
pub const FEED_QUEUE: usize = 1 << 17;

/// The identification as a [`Task`].
pub struct IdentTask {
    pub feed: Receiver<Feed>,
    pub fits: Sender<Option<DecayFit>>,
    /// The configured rig's (ω_on, ζ_on, ω_off, ζ_off): a second start for each fit.
    pub model: [f64; 4],
    collector: Collector,
}

impl IdentTask {
    pub fn new(feed: Receiver<Feed>, fits: Sender<Option<DecayFit>>, model: [f64; 4]) -> Self {
        Self {
            feed,
            fits,
            model,
            collector: Collector::default(),
        }
    }
}

impl Task for IdentTask {
    type Ready = ();
    type Error = Infallible;
    type Output = ();

    fn ready(&self) {}

    fn process(&mut self) -> Result<Flow, Infallible> {
        match self.feed.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => {
                if let Some(fit) = self.collector.push(f, Some(self.model)) {
                    // The control thread takes them between samples; a full queue means it
                    // has not for a while, and an old fit is worth less than the next one.
                    let _ = self.fits.try_send(fit);
                }
                Ok(Flow::Continue)
            }
            Err(RecvTimeoutError::Timeout) => Ok(Flow::Continue),
            Err(RecvTimeoutError::Disconnected) => Ok(Flow::Done),
        }
    }

    fn safe(self) {}
}
