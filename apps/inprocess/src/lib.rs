//! The in-process runner of uvs: the very stages the pipeline hosts, composed in one loop, in
//! lock-step (`uvs sim`, `uvs sweep`, and the recording `uvs bench stage` replays).
//!
//! Tick k:
//! 1. the camera sees the scene of tick k (true robot pose from odometry, target on its path):
//!    a rendered frame and its extracted markers, or projected markers plus pixel noise;
//! 2. the latency stage delays it by h ticks ("no frame yet" for the first h);
//! 3. the odometry stage reports p_k;
//! 4. the estimator turns the delivered frame and p_k into an estimate;
//! 5. the controller turns the estimate into Δp_k, which the odometry stage's plant executes.
//!
//! The `oracle` method gets undelayed frames and the true Jacobian.

use thiserror::Error;
use uvs_camera::{DirectCamera, FrameSource};
use uvs_config::{ConfigError, FeatureSource, Scenario};
use uvs_controller::ControllerStage;
use uvs_core::Vec2;
use uvs_core::delay::{CompensatorError, Estimate, FrameFeatures, Method, OdometryReading};
use uvs_core::image::FrameGeometry;
use uvs_core::metrics::summarize;
use uvs_estimator::EstimatorStage;
use uvs_features::FeatureExtractor;
use uvs_latency::DelayLine;
use uvs_odometry::OdometryStage;
use uvs_report::{RunRecord, StepInputs, record_step};
use uvs_sim::plant::{AnyPlant, Pose2};

/// Why a run could not start.
#[derive(Debug, Error)]
pub enum SimError {
    /// The scenario is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The compensator rejected its settings.
    #[error(transparent)]
    Compensator(#[from] CompensatorError),
    /// The camera source cannot run in process, or cannot be opened.
    #[error("camera.source: {0}")]
    Source(String),
    /// The robot is a real one, which only a real-time pipeline (`uvs run`) drives.
    #[error(
        "robot.plant: kind = \"ros2\" is a real robot: `uvs run` with pipeline.mode = \"realtime\" drives it, `uvs sim` cannot"
    )]
    RealRobot,
}

enum Eye {
    Direct(Box<DirectCamera>),
    Image {
        camera: FrameSource,
        extractor: Box<FeatureExtractor>,
        geometry: FrameGeometry,
        frame: Vec<u8>,
    },
}

impl Eye {
    fn see(&mut self, k: u64, robot: &Vec2, target: &Vec2) -> FrameFeatures<2> {
        match self {
            Eye::Direct(cam) => cam.observe(k, robot, target),
            Eye::Image {
                camera,
                extractor,
                geometry,
                frame,
            } => {
                // A recorded frame that cannot be read is black: nothing is found in it, as in
                // the pipeline.
                let captured = match camera.capture(k, robot, target, frame) {
                    Ok(()) => true,
                    Err(uvs_camera::CaptureError::Folder(_)) => true,
                    Err(uvs_camera::CaptureError::Frame(_)) => false,
                };
                let seen = captured
                    .then(|| extractor.extract(geometry, frame).ok())
                    .flatten();
                FrameFeatures {
                    seq: k,
                    robot: seen.and_then(|d| d.robot.ok()).map(|d| d.centroid),
                    target: seen.and_then(|d| d.target.ok()).map(|d| d.centroid),
                    arrival: None,
                }
            }
        }
    }
}

impl Eye {
    /// The frame just rendered, if the eye renders.
    fn frame(&self) -> Option<&[u8]> {
        match self {
            Eye::Direct(_) => None,
            Eye::Image { frame, .. } => Some(frame),
        }
    }
}

/// Everything one tick of an in-process run computed, as the stages saw it: what
/// `uvs bench stage` replays to a single service.
#[derive(Debug, Clone, Copy)]
pub struct TickTrace<'a> {
    /// The tick.
    pub tick: u64,
    /// The true robot pose.
    pub robot: Pose2,
    /// The true target position, mm.
    pub target: Vec2,
    /// What the camera saw (before the delay).
    pub seen: &'a FrameFeatures<2>,
    /// The rendered frame (rendered features only).
    pub frame: Option<&'a [u8]>,
    /// What the latency stage delivered.
    pub delivered: Option<&'a FrameFeatures<2>>,
    /// The tick the delivered frame was captured at (ground truth: its `seq` may be
    /// `camera.sequence`'s useless number).
    pub captured: Option<u64>,
    /// The odometry reading.
    pub reading: &'a OdometryReading<2>,
    /// The estimate.
    pub estimate: &'a Estimate<2, 2>,
    /// The command, mm.
    pub command: Vec2,
}

/// Runs one (method, seed) of a scenario in lock-step; records per-step rows if asked.
pub fn run_lockstep(
    scenario: &Scenario,
    method: Method,
    seed: u64,
    record_rows: bool,
) -> Result<RunRecord, SimError> {
    run_lockstep_traced(scenario, method, seed, record_rows, &mut |_| {})
}

/// [`run_lockstep`], showing every tick to `on_tick`.
pub fn run_lockstep_traced(
    scenario: &Scenario,
    method: Method,
    seed: u64,
    record_rows: bool,
    on_tick: &mut dyn FnMut(TickTrace<'_>),
) -> Result<RunRecord, SimError> {
    let camera = scenario.camera_model()?;
    let path = scenario.target_path();
    let plant: AnyPlant = scenario
        .robot
        .plant
        .build(scenario.robot_start())
        .ok_or(SimError::RealRobot)?;
    let mut odometry = OdometryStage::new(plant, scenario.odometry_noise(), seed);
    // The latency stage carries each frame with the tick it was captured at, for the trace.
    let mut latency: DelayLine<(u64, FrameFeatures<2>)> = if method.sees_undelayed_frames() {
        DelayLine::new(0)
    } else {
        DelayLine::with_changes(scenario.delay(), scenario.delay_changes())
    };
    let numbering = scenario.camera.sequence;
    let mut estimator = EstimatorStage::new(scenario.compensator(method)?)?;
    let controller = ControllerStage::new(scenario.controller);
    let geometry = scenario.frame_geometry();
    let mut eye = match scenario.run.features {
        FeatureSource::Direct => Eye::Direct(Box::new(
            DirectCamera::new(
                camera.clone(),
                scenario.camera.width,
                scenario.camera.height,
                scenario.noise.pixel_sigma_px,
                seed,
            )
            .with_target_offset(scenario.noise.target_offset_px),
        )),
        FeatureSource::Image => Eye::Image {
            camera: FrameSource::of(scenario, camera.clone(), geometry, seed)
                .ok_or_else(|| {
                    SimError::Source(format!(
                        "kind = \"{}\" runs in the pipeline only (uvs run)",
                        scenario.camera.source.kind()
                    ))
                })?
                .map_err(|e| SimError::Source(e.to_string()))?,
            extractor: Box::new(FeatureExtractor::new(scenario.features)),
            frame: vec![
                0;
                geometry.byte_len().map_err(|e| ConfigError::Range {
                    key: "camera.width".into(),
                    value: format!("{}x{}", geometry.width, geometry.height),
                    allowed: e.to_string(),
                })?
            ],
            geometry,
        },
    };
    let steps = scenario.run.steps;
    let mut rows = Vec::with_capacity(if record_rows { steps as usize } else { 0 });
    let mut errors = Vec::with_capacity(steps as usize);
    let mut start = uvs_report::StartRecord::default();
    for k in 0..steps {
        let robot = odometry.truth().position;
        let target = path.position(k);
        let seen = FrameFeatures {
            seq: numbering.number(k, seed),
            ..eye.see(k, &robot, &target)
        };
        let (captured, delivered) = latency.push((k, seen)).unzip();
        let reading = odometry.reading();
        let true_j = method
            .is_oracle()
            .then(|| camera.plane_jacobian(&robot))
            .flatten();
        let est = estimator.step(delivered.as_ref(), &reading, true_j.as_ref());
        let command = controller.step(&est);
        start.observe(k, Some(&est.phase));
        on_tick(TickTrace {
            tick: k,
            robot: odometry.truth(),
            target,
            seen: &seen,
            frame: eye.frame(),
            delivered: delivered.as_ref(),
            captured,
            reading: &reading,
            estimate: &est,
            command: command.dp,
        });
        let (e, row) = record_step(
            &camera,
            StepInputs {
                seed,
                method,
                tick: k,
                robot,
                target,
                delivered: delivered.as_ref(),
                estimate: Some(&est),
                command: Some(command.dp),
                executed: StepInputs::fresh(command.dp),
            },
        );
        errors.push(e);
        if record_rows {
            rows.push(row);
        }
        odometry.apply(&command.dp);
    }
    let summary = summarize(&errors, &scenario.metrics);
    Ok(RunRecord {
        frames: Vec::new(),
        end_to_end_ns: Vec::new(),
        method,
        seed,
        rows,
        errors,
        summary,
        complete: true,
        gaps: Default::default(),
        steal_ms: None,
        start,
        sighted: Vec::new(),
    })
}

/// Runs every (method, seed) on up to `threads` threads; results come back in (method, seed)
/// order whatever the scheduling, so outputs are deterministic.
pub fn run_batch(
    scenario: &Scenario,
    methods: &[Method],
    record_rows: bool,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<RunRecord>, SimError> {
    let jobs: Vec<(Method, u64)> = methods
        .iter()
        .flat_map(|&m| (0..scenario.run.seeds).map(move |i| (m, scenario.run.seed + i)))
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let threads = threads.clamp(1, jobs.len().max(1));
    let results: Vec<Vec<(usize, Result<RunRecord, SimError>)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(m, seed)) = jobs.get(i) else { break };
                        out.push((i, run_lockstep(scenario, m, seed, record_rows)));
                        progress();
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut flat: Vec<(usize, Result<RunRecord, SimError>)> =
        results.into_iter().flatten().collect();
    flat.sort_by_key(|(i, _)| *i);
    flat.into_iter().map(|(_, r)| r).collect()
}
