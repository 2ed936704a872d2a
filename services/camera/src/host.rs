//! The service host of the camera stage (binary `uvs-camera`, or `uvs service camera`): the
//! simulated camera. It renders the scene directly into a loaned shared-memory slice
//! (`features = "image"`), or projects the markers and adds pixel noise (`features = "direct"`),
//! stamps the capture time and publishes. A frame's sequence number is the tick of the robot
//! pose it shows, which is what the estimator aligns odometry by.
//!
//! * Lock-step: one frame for each ground-truth sample, frame k of tick k.
//! * Real time: on its own clock of `pipeline.camera_period_ms`, its first exposure
//!   `pipeline.camera_phase_ms` after the robot's first tick (taken from that tick's truth), each
//!   exposure shows the pose of its own time (the newest tick before it) and is stamped with
//!   it, however late the process wakes: a camera exposes on its clock and only delivers late.
//!   The clock alone wakes it.
//!
//! In real time a rendering camera draws each frame's background (level + noise) into the next
//! loaned slice ahead of the exposure: at the run's start, then half a period after each
//! exposure, clear of that frame's way down the pipeline. An exposure then only draws the
//! markers on it and sends. The bytes are the same as rendered at once.

use crate::{DirectCamera, FolderCamera, ImageCamera};
use anyhow::{Context, Result};
use std::collections::VecDeque;
use std::time::Duration;
use uvs_bus::FrameLoan;
use uvs_config::{CameraSource, FeatureSource};
use uvs_core::Vec2;
use uvs_msg::{FrameHeader, Header, StageId, Truth, monotonic_ns, topic};
use uvs_service::{Flow, RunEvent, ServiceArgs, Ticker, Wake, millis, start};

enum Eye {
    Direct(Box<DirectCamera>),
    Image(Box<ImageCamera>),
    /// Recorded frames, and the next one's index (real time: one per exposure).
    Folder(Box<FolderCamera>, u64),
}

struct Run {
    run: u64,
    /// The run's seed (scrambled frame numbers are drawn from it).
    seed: u64,
    eye: Eye,
    /// Real time: the newest poses, oldest first (a late wake-up still shows each exposure the
    /// pose of its own time).
    poses: VecDeque<Truth>,
    /// Real time: `GO` came; the clock starts from the robot's first tick.
    going: bool,
    /// Real time: the camera's clock, from the robot's first tick + the phase to the run's last
    /// pose.
    clock: Option<Ticker>,
    /// Real time, rendering: the next frame's slice, its background drawn.
    ahead: Option<FrameLoan>,
    /// Real time, rendering: when to draw the next background (half a period after the last
    /// exposure).
    ahead_ns: Option<u64>,
}

/// Real time: the most late exposures taken in one pass; the rest are taken in the passes
/// after it, so that a camera far behind its clock still answers its control port between.
const EXPOSURES_PER_PASS: usize = 4;

/// Real time: the most due exposures a camera behind its clock still takes (the newest);
/// older ones are skipped, each a gap in its place. Two: the one due now and the one a wake-up
/// a little late finds due just before it; after a stall, frames are fresh again within a few
/// periods (at 1 kHz, a 5-exposure allowance took 13).
pub const MAX_BEHIND: u64 = 2;

/// Real time: the fewest poses kept to pick each exposure's from (more when a burst of late
/// exposures spans more robot ticks).
const MIN_POSES: usize = 16;

/// When the robot's tick of `t` happened: its odometry hop's receive time (the odometry's
/// clock tick).
fn tick_ns(t: &Truth) -> Option<u64> {
    t.header.received_at(StageId::Odometry)
}

/// Hosts the stage on the bus until the supervisor says `EXIT` or a signal arrives.
pub fn run(args: &ServiceArgs) -> Result<()> {
    let svc = start(args, StageId::Camera, "camera")?;
    match &svc.scenario.camera.source {
        CameraSource::Mjpeg { .. } | CameraSource::V4l2 { .. } => {
            return crate::live::run(args, svc);
        }
        CameraSource::Render | CameraSource::Images { .. } => {}
    }
    let s = &svc.scenario;
    let qos = uvs_service::data_qos(s);
    let camera = s.camera_model()?;
    let geometry = s.frame_geometry();
    let frame_len = geometry.byte_len()?;
    let truth = svc.bus.subscriber::<Truth>(topic::TRUTH, &qos)?;
    let uvs_service::CameraPorts { observed, frames } =
        uvs_service::CameraPorts::open(&svc, frame_len)?;
    // Recorded frames: the folder is listed once, each run reads it from its first image.
    let folder = match &s.camera.source {
        CameraSource::Images { dir, .. } => Some(
            FolderCamera::open(dir, geometry)
                .map_err(|e| uvs_service::UsageError(format!("camera.source.dir: {e}")))?,
        ),
        _ => None,
    };
    let mut misses = 0u64;
    let steps = s.run.steps;
    // Recorded frames are shown at their own rate.
    let period = match &s.camera.source {
        CameraSource::Images { fps, .. } => millis(1000.0 / fps),
        _ => millis(s.pipeline.camera_period_ms),
    };
    let phase = millis(s.pipeline.camera_phase_ms);
    let robot_period = millis(s.pipeline.period_ms);
    // Real time: a camera behind its clock by more than MAX_BEHIND exposures takes only the
    // newest and skips the older: a real camera exposes now, and a queue of old exposures would
    // turn one stall into latency for the rest of the run.
    let burst = MAX_BEHIND;
    let mut skip_log = uvs_service::SkipLog::new("camera: behind its clock, exposures skipped");
    // Poses enough for the oldest exposure of such a burst to find its own.
    let poses_kept = MIN_POSES.max(
        (burst as f64 * s.pipeline.camera_period_ms / s.pipeline.period_ms).ceil() as usize + 2,
    );
    // The next frame's slice with its background drawn (real time, ahead of the exposure).
    let draw_ahead = |cam: &mut ImageCamera| -> Result<Option<FrameLoan>> {
        let Some(p) = &frames else { return Ok(None) };
        let mut loan = p.loan(frame_len)?;
        cam.background(loan.payload_mut())?;
        Ok(Some(loan))
    };
    // The camera's hop runs from the exposure (the capture time) to the publish.
    let capture = |run: u64,
                   seed: u64,
                   misses: &mut u64,
                   eye: &mut Eye,
                   ahead: Option<FrameLoan>,
                   t: &Truth,
                   exposure_ns: u64|
     -> Result<()> {
        let k = t.header.tick;
        let mut header = Header::new(k);
        header.frame_seq = s.camera.sequence.number(k, seed);
        header.capture_ns = exposure_ns;
        let (robot, target) = (Vec2::from(t.robot), Vec2::from(t.target));
        match eye {
            Eye::Direct(cam) => {
                let seen = cam.observe(k, &robot, &target);
                header.push_hop(StageId::Camera, header.capture_ns, monotonic_ns());
                if let Some(p) = &observed {
                    p.send(uvs_msg::Features::from_frame(header, run, Some(&seen)))?;
                }
            }
            Eye::Image(_) | Eye::Folder(..) => {
                let Some(p) = &frames else { return Ok(()) };
                let mut loan = match (eye, ahead) {
                    (Eye::Image(cam), Some(mut loan)) => {
                        cam.expose(&robot, &target, loan.payload_mut())?;
                        loan
                    }
                    (Eye::Image(cam), None) => {
                        let mut loan =
                            draw_ahead(cam)?.context("rendering without a frame topic")?;
                        cam.expose(&robot, &target, loan.payload_mut())?;
                        loan
                    }
                    (Eye::Folder(folder, next), _) => {
                        // Lock-step: image k is the frame of tick k; real time: the next.
                        let i = if s.realtime() { *next } else { k };
                        *next = i + 1;
                        let mut loan = p.loan(frame_len)?;
                        if let Err(e) = folder.capture(i, loan.payload_mut()) {
                            *misses += 1;
                            if *misses <= 3 {
                                tracing::warn!(
                                    image = i,
                                    misses = *misses,
                                    "camera: a black frame: {e}"
                                );
                            }
                        }
                        loan
                    }
                    (Eye::Direct(_), _) => return Ok(()),
                };
                header.push_hop(StageId::Camera, header.capture_ns, monotonic_ns());
                *loan.user_header_mut() = FrameHeader::of(header, run, &geometry);
                p.send(loan)?;
            }
        }
        Ok(())
    };
    let mut current: Option<Run> = None;
    // Real time: the camera's clock is what wakes it; poses are picked up when it fires.
    let inputs = if s.realtime() {
        vec![]
    } else {
        vec![truth.listener()]
    };
    svc.serve(&inputs, |wake| {
        if let Wake::Control(event) = wake {
            if let (RunEvent::Go { run }, Some(r)) = (*event, current.as_mut())
                && r.run == run
                && s.realtime()
            {
                // The clock starts once the robot's first tick is known (its truth).
                r.going = true;
                return Ok(Flow::WakeIn(phase));
            }
            if let RunEvent::Start { run, seed, .. } = *event {
                let eye = match s.run.features {
                    FeatureSource::Direct => Eye::Direct(Box::new(DirectCamera::new(
                        camera.clone(),
                        s.camera.width,
                        s.camera.height,
                        s.noise.pixel_sigma_px,
                        seed,
                    )
                        .with_target_offset(s.noise.target_offset_px),
                    )),
                    FeatureSource::Image => match &folder {
                        Some(f) => Eye::Folder(Box::new(f.clone()), 0),
                        None => Eye::Image(Box::new(ImageCamera::new(
                            camera.clone(),
                            geometry,
                            s.render,
                            seed,
                        ))),
                    },
                };
                // The previous run's slice goes back before this run's is loaned.
                current = None;
                let mut r = Run {
                    run,
                    seed,
                    eye,
                    poses: VecDeque::with_capacity(poses_kept),
                    going: false,
                    clock: None,
                    ahead: None,
                    ahead_ns: None,
                };
                if let (true, Eye::Image(cam)) = (s.realtime(), &mut r.eye) {
                    let began = std::time::Instant::now();
                    r.ahead = draw_ahead(cam)?;
                    // Loudly: a camera that cannot draw a frame in a period skips most of its
                    // exposures, and the estimator sees few frames or none in time.
                    // (The first draw pays the page faults of fresh shared memory: only one
                    // far slower than the clock is worth the warning.)
                    let took = began.elapsed();
                    if took > (period * 4).max(std::time::Duration::from_millis(10)) {
                        tracing::warn!(
                            "camera: drawing one {}×{} frame takes {:.1} ms, far longer than pipeline.camera_period_ms = {} ms: most exposures will be skipped (smaller frames, or a longer period)",
                            geometry.width,
                            geometry.height,
                            took.as_secs_f64() * 1e3,
                            s.pipeline.camera_period_ms
                        );
                    }
                }
                current = Some(r);
            }
            return Ok(Flow::Continue);
        }
        let Some(r) = current.as_mut() else {
            while truth.receive()?.is_some() {}
            return Ok(Flow::Continue);
        };
        while let Some(t) = truth.receive()? {
            if t.run != r.run {
                continue;
            }
            if !s.realtime() {
                capture(r.run, r.seed, &mut misses, &mut r.eye, None, &t, monotonic_ns())?;
                continue;
            }
            if r.poses.len() == poses_kept {
                r.poses.pop_front();
            }
            r.poses.push_back(t);
        }
        // Real time: the first exposure is `camera_phase_ms` after the robot's first tick (not
        // after this process saw GO: processes see GO at different times).
        if r.going && r.clock.is_none() {
            // The robot's first tick, from the oldest pose there is (tick 0's, unless lost).
            let first = r.poses.front().and_then(|t| {
                let back = t.header.tick * robot_period.as_nanos() as u64;
                tick_ns(t).map(|ns| ns.saturating_sub(back))
            });
            match first {
                Some(t0) => r.clock = Some(Ticker::new(t0 + phase.as_nanos() as u64, period)),
                None => return Ok(Flow::WakeIn(Duration::from_millis(1))),
            }
        }
        // Every exposure that is due, each with the pose of its own time (a camera exposes on
        // its clock however late this process runs; it then delivers late), a few per pass.
        // Only those due now, and no more than `burst`: a camera slower than its clock
        // skips to the present exposure, as a sensor drops frames, and still gets back to its
        // control port. A skipped exposure is a number its publisher never sends: a gap to every
        // subscriber (and the probe).
        let skip = |n: u64| {
            if let Some(p) = &frames {
                p.skip(n);
            }
            if let Some(p) = &observed {
                p.skip(n);
            }
        };
        let now = monotonic_ns();
        if let Some(clock) = r.clock.as_mut() {
            let skipped = clock.drop_behind(now, burst);
            if skipped > 0 {
                skip_log.skipped(skipped);
                skip(skipped);
            }
        }
        // An exposure with no pose of its time (the truths of a stall longer than their queue)
        // is skipped too, never dropped unseen.
        let mut poseless = 0;
        let mut taken = 0;
        while let Some(mut clock) = r.clock
            && taken < EXPOSURES_PER_PASS
        {
            taken += 1;
            let exposure = clock.due_ns();
            if clock.take(now).is_none() {
                break;
            }
            r.clock = Some(clock);
            let pose = r
                .poses
                .iter()
                .rev()
                .find(|t| tick_ns(t).is_some_and(|ns| ns <= exposure))
                .copied();
            if let Some(t) = pose {
                tracing::debug!(
                    exposure,
                    tick = t.header.tick,
                    tick_ns = tick_ns(&t),
                    newest = r.poses.back().map(|p| p.header.tick),
                    now = monotonic_ns(),
                    "exposure"
                );
                capture(
                    r.run,
                    r.seed,
                    &mut misses,
                    &mut r.eye,
                    r.ahead.take(),
                    &t,
                    exposure,
                )?;
                if matches!(r.eye, Eye::Image(_)) {
                    r.ahead_ns = Some(exposure + period.as_nanos() as u64 / 2);
                }
                // Nothing moves after the run's last tick.
                if t.header.tick + 1 >= steps {
                    r.going = false;
                    r.clock = None;
                    r.ahead_ns = None;
                }
            } else {
                // Its number, in its place among the exposures sent.
                skip(1);
                poseless += 1;
            }
        }
        if poseless > 0 {
            tracing::warn!(
                poseless,
                "camera: no pose for an exposure, exposures skipped"
            );
        }
        if let (Eye::Image(cam), Some(at)) = (&mut r.eye, r.ahead_ns)
            && monotonic_ns() >= at
        {
            r.ahead = draw_ahead(cam)?;
            r.ahead_ns = None;
        }
        let now = monotonic_ns();
        let ahead = r
            .ahead_ns
            .map(|at| Duration::from_nanos(at.saturating_sub(now)));
        Ok(match (r.clock.map(|c| c.wait(now)), ahead) {
            (Some(a), Some(b)) => Flow::WakeIn(a.min(b)),
            (Some(a), None) | (None, Some(a)) => Flow::WakeIn(a),
            (None, None) => Flow::Continue,
        })
    })
}
