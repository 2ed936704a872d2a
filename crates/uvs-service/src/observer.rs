//! What an observer of a running pipeline shares (the probe, the recorder): attaching to the
//! run's prefix, and saying so to a supervisor that started it.

use uvs_bus::{Bus, BusError, Publisher};
use uvs_msg::{Ready, StageId, topic};

/// There is no live run on the prefix to observe.
#[derive(Debug, thiserror::Error)]
#[error(
    "no live run on prefix {prefix:?}: start one with `uvs run CONFIG --prefix {prefix}` (or `{flag}`)"
)]
pub struct NoLiveRun {
    /// The prefix.
    pub prefix: String,
    /// The `uvs run` flag that starts this observer with a run (`--probe`, `--record`).
    pub flag: &'static str,
}

/// Why an observer could not attach.
#[derive(Debug, thiserror::Error)]
pub enum AttachError {
    /// The bus refused (a bad prefix, the same observer already attached to it, …).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// Nothing runs on the prefix.
    #[error(transparent)]
    NoLiveRun(#[from] NoLiveRun),
}

/// Opens the bus of the run under `prefix` as node `name`, after removing what a killed earlier
/// observer left. With nothing but itself on the prefix it says so, and leaves nothing behind.
pub fn attach(prefix: &str, name: &str, flag: &'static str) -> Result<Bus, AttachError> {
    let bus = Bus::open(prefix, name)?;
    bus.cleanup_dead_nodes();
    let me = std::process::id();
    if uvs_bus::live_nodes(prefix)?
        .iter()
        .all(|&(_, pid)| pid == me)
    {
        drop(bus);
        let _ = uvs_bus::remove_run_files(prefix);
        return Err(NoLiveRun {
            prefix: prefix.to_owned(),
            flag,
        }
        .into());
    }
    Ok(bus)
}

/// Attach passes at which an observer says it is attached.
const READY_PASSES: u32 = 3;

/// Tells a supervisor that started the observer that its taps are open: a `Ready` of its
/// stage at each of its first attach passes (a sample sent before the subscriber has connected
/// to the new publisher is lost; only a few, as the protocol topic does not drop and nobody
/// may drain it later).
pub struct Announcer {
    stage: StageId,
    ready: Option<Publisher<Ready>>,
    sent: u32,
}

impl Announcer {
    /// An announcer for `stage`.
    pub fn new(stage: StageId) -> Self {
        Self {
            stage,
            ready: None,
            sent: 0,
        }
    }

    /// Called after each attach pass.
    pub fn pass(&mut self, bus: &Bus) {
        if self.sent >= READY_PASSES {
            return;
        }
        self.sent += 1;
        if self.ready.is_none() {
            self.ready = bus
                .publisher::<Ready>(topic::READY, &crate::control_qos())
                .ok();
        }
        if let Some(ready) = &self.ready {
            let _ = ready.send(Ready {
                stage: self.stage as u32,
                instance: 0,
                run: u64::MAX,
                ready_ns: uvs_msg::monotonic_ns(),
            });
        }
    }
}

/// The exit status of an observer that failed: 2 for bad input (a bad prefix, the same observer
/// already attached to it), 1 otherwise (no live run among them).
pub fn exit_status(e: &anyhow::Error) -> u8 {
    let bus = e
        .downcast_ref::<BusError>()
        .or_else(|| match e.downcast_ref::<AttachError>() {
            Some(AttachError::Bus(b)) => Some(b),
            _ => None,
        });
    match bus {
        Some(BusError::BadPrefix(_) | BusError::PrefixInUse { .. }) => 2,
        _ => 1,
    }
}
