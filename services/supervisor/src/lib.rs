//! The `uvs` command's library: the in-process lock-step simulator, the delay sweep and the files
//! they write. `main.rs` is only the command line.

pub mod bench;
pub mod ipc;
pub mod lockstep;
pub mod output;
pub mod pipeline;
pub mod stage;
pub mod wakeup;
