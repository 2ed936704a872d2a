//! What uvs does with a recording ([`uvs_record`]): re-estimate it offline with any method
//! ([`reestimate`], over [`open_loop`] and [`scores`]), or replay it into a live pipeline
//! ([`replay`], whose stand-ins for the odometry and the camera are [`serve`]). A binary of its
//! own (`uvs-replay`, run by `uvs reestimate` and `uvs replay`), so that `uvs` never builds MCAP
//! and zstd.

pub mod open_loop;
pub mod reestimate;
pub mod replay;
pub mod scores;
pub mod serve;

/// The exit status of a failed command: 2 for bad input (a bad file, method or config), 1
/// otherwise.
pub fn exit_status(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<reestimate::UsageError>().is_some()
        || e.downcast_ref::<uvs_service::UsageError>().is_some()
    {
        return 2;
    }
    match e.downcast_ref::<uvs_record::RecordError>() {
        Some(r) if r.is_bad_input() => 2,
        _ => 1,
    }
}
