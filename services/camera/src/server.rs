//! `uvs camera-server`: a stand-in IP camera. It renders a scenario's scene on its own free
//! clock (`pipeline.camera_period_ms`), as the robot stands at each exposure (it reads the
//! robot's ground truth from the bus of a running pipeline, as the rendering camera does), and
//! serves the frames as an MJPEG stream with the exposure's time in `X-Timestamp`.
//!
//! Its clock is not locked to the robot's ticks, as a real camera's is not. An exposure that
//! falls after a tick began but before that tick's pose reached the server waits for it (up to
//! [`POSE_WAIT`]), so that the pose it shows is the one of its timestamp.

use crate::ImageCamera;
use anyhow::{Context, Result};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, SystemTime};
use uvs_bus::Bus;
use uvs_config::Scenario;
use uvs_core::Vec2;
use uvs_mjpeg::MjpegServer;
use uvs_msg::{StageId, Truth, monotonic_ns, topic};
use uvs_service::{Ticker, millis};

/// The longest an exposure waits for the pose of a tick that is due but has not arrived.
pub const POSE_WAIT: Duration = Duration::from_millis(5);

/// How often the server looks for its run before it attaches.
const RUN_POLL: Duration = Duration::from_millis(20);

/// Poses kept to pick an exposure's from.
const POSES_KEPT: usize = 32;

/// When the robot's tick of `t` began (its odometry hop's receive time).
fn tick_ns(t: &Truth) -> Option<u64> {
    t.header.received_at(StageId::Odometry)
}

/// The monotonic time `ns` on the wall clock.
fn wall_of(ns: u64) -> SystemTime {
    let now = monotonic_ns();
    SystemTime::now() - Duration::from_nanos(now.saturating_sub(ns))
}

/// Serves the scene of `scenario` under the bus `prefix` on `listen` until SIGINT/SIGTERM;
/// `on_listening` is told the address once the server listens. It attaches to the bus once the
/// run under `prefix` is up (its supervisor's node alive), so it may be started before its run.
pub fn serve(
    scenario: &Scenario,
    prefix: &str,
    listen: &str,
    quality: u8,
    on_listening: impl FnOnce(std::net::SocketAddr),
) -> Result<()> {
    let geometry = scenario.frame_geometry();
    let mut frame = vec![0u8; geometry.byte_len()?];
    let mut camera = ImageCamera::new(
        scenario.camera_model()?,
        geometry,
        scenario.render,
        scenario.run.seed,
    );
    let server = MjpegServer::bind(listen).with_context(|| format!("cannot listen on {listen}"))?;
    on_listening(server.local_addr());
    // Attach only once the run holds its prefix (its supervisor is up): a run refuses a prefix
    // another process already uses, and a camera server is started beside its run.
    let mut waiting = false;
    while !uvs_bus::live_nodes(prefix)?
        .iter()
        .any(|(name, _)| name == "supervisor")
    {
        if uvs_bus::termination_requested() {
            return Ok(());
        }
        if !waiting {
            tracing::info!(prefix, "camera-server: waiting for a run under its prefix");
            waiting = true;
        }
        std::thread::sleep(RUN_POLL);
    }
    let bus = Bus::open(prefix, "camera-server")?;
    let truth = bus.subscriber::<Truth>(topic::TRUTH, &uvs_service::data_qos(scenario))?;
    let period = millis(scenario.pipeline.camera_period_ms);
    let robot_period = millis(scenario.pipeline.period_ms).as_nanos() as u64;
    let mut clock = Ticker::new(monotonic_ns() + period.as_nanos() as u64, period);
    let mut poses: VecDeque<Truth> = VecDeque::with_capacity(POSES_KEPT);
    let start = (scenario.robot_start(), scenario.target_path().position(0));
    let mut shown = start;
    let mut jpeg = Vec::new();
    let mut served = 0u64;
    let drain = |poses: &mut VecDeque<Truth>| -> Result<()> {
        while let Some(t) = truth.receive()? {
            if poses.back().is_some_and(|b| b.run != t.run) {
                poses.clear();
            }
            if poses.len() == POSES_KEPT {
                poses.pop_front();
            }
            poses.push_back(t);
        }
        Ok(())
    };
    while !uvs_bus::termination_requested() {
        let now = monotonic_ns();
        let wait = clock.wait(now);
        if !wait.is_zero() {
            std::thread::sleep(wait.min(Duration::from_millis(100)));
            continue;
        }
        clock.drop_behind(now, 1);
        let exposure = clock.due_ns();
        if clock.take(now).is_none() {
            continue;
        }
        drain(&mut poses)?;
        // A tick due before the exposure whose pose is not in yet: wait for it, briefly.
        let waited = std::time::Instant::now();
        while poses
            .back()
            .and_then(tick_ns)
            .is_some_and(|t| t + robot_period <= exposure)
            && waited.elapsed() < POSE_WAIT
        {
            std::thread::sleep(Duration::from_micros(250));
            drain(&mut poses)?;
        }
        if let Some(t) = poses
            .iter()
            .rev()
            .find(|t| tick_ns(t).is_some_and(|ns| ns <= exposure))
        {
            shown = (Vec2::from(t.robot), Vec2::from(t.target));
        }
        camera.capture(&shown.0, &shown.1, &mut frame)?;
        uvs_jpeg::encode(&geometry, &frame, quality, &mut jpeg)?;
        server.publish(Arc::new(jpeg.clone()), wall_of(exposure));
        served += 1;
    }
    tracing::info!(served, clients = server.clients(), "camera-server: stopped");
    Ok(())
}
