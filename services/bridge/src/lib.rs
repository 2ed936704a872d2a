//! The bridge between hosts (binary `uvs-bridge`): a pipeline spans hosts with iceoryx2 inside
//! each and Zenoh between them, one bridge per host. The bridge forwards the topics whose
//! publisher and subscribers run on different hosts ([`wire`]: one message per sample, a
//! frame's pixels written from the received shared-memory sample and into a loaned one), and
//! measures the offset between the hosts' clocks ([`clock`]), so that capture stamps from
//! another host can be read on this one.
//!
//! Zenoh is a large dependency; it lives in this crate alone, so the `uvs` binary never builds
//! it.

pub mod bench;
pub mod clock;
pub mod host;
pub mod wire;
