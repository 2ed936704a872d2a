//! The benchmarks of uvs (`uvs bench ipc | wakeup | stage | pipeline | idle`): measurements of
//! the transport, the machine, one service alone, and whole pipelines. Their figures go to
//! README and docs/performance.md, never into tests. Nothing but the `uvs` command depends on
//! this crate.

pub mod idle;
pub mod ipc;
pub mod pipeline;
pub mod stage;
pub mod wakeup;
