//! The in-process lock-step simulator: the very stages the pipeline hosts, composed in one loop.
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
use uvs_camera::{DirectCamera, ImageCamera};
use uvs_config::{ConfigError, FeatureSource, Scenario};
use uvs_controller::ControllerStage;
use uvs_core::camera::Camera;
use uvs_core::delay::{CompensatorError, Estimate, FrameFeatures, Method, OdometryReading};
use uvs_core::image::FrameGeometry;
use uvs_core::metrics::{RunSummary, StepErrors, summarize};
use uvs_core::{Mat2, Vec2};
use uvs_estimator::EstimatorStage;
use uvs_features::FeatureExtractor;
use uvs_latency::DelayLine;
use uvs_odometry::OdometryStage;
use uvs_report::StepRow;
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
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    /// The method.
    pub method: Method,
    /// The seed.
    pub seed: u64,
    /// Per-step rows (empty unless recorded).
    pub rows: Vec<StepRow>,
    /// Per-step errors.
    pub errors: Vec<StepErrors>,
    /// The run's figures.
    pub summary: RunSummary,
    /// Each frame the estimator took, as measured on the bus (empty for `uvs sim`).
    pub frames: Vec<FrameDelay>,
    /// Capture → command, ns, of every command that derives from a frame, from the recorder's
    /// copy of the commands (empty for `uvs sim`): what `uvs bench pipeline` compares with and
    /// without the probe.
    pub end_to_end_ns: Vec<u64>,
}

/// How old a frame was when the estimator took it, measured from the samples' stamps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameDelay {
    /// The tick that took it minus the frame's own tick.
    pub lag_ticks: u64,
    /// From its capture to the estimator's receipt of the tick that took it, ns.
    pub age_ns: u64,
}

enum Eye {
    Direct(Box<DirectCamera>),
    Image {
        camera: Box<ImageCamera>,
        extractor: FeatureExtractor,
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
                let seen = camera
                    .capture(robot, target, frame)
                    .ok()
                    .and_then(|()| extractor.extract(geometry, frame).ok());
                FrameFeatures {
                    seq: k,
                    robot: seen.and_then(|d| d.robot.ok()).map(|d| d.centroid),
                    target: seen.and_then(|d| d.target.ok()).map(|d| d.centroid),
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

fn arr(v: Vec2) -> [f64; 2] {
    [v.x, v.y]
}

fn row_major(j: &Mat2) -> [f64; 4] {
    [j[(0, 0)], j[(0, 1)], j[(1, 0)], j[(1, 1)]]
}

/// What one step of a run consists of, as the recorder sees it.
#[derive(Debug, Clone, Copy)]
pub struct StepInputs<'a> {
    /// The run's seed.
    pub seed: u64,
    /// The run's method.
    pub method: Method,
    /// The tick.
    pub tick: u64,
    /// True robot position, mm.
    pub robot: Vec2,
    /// True target position, mm.
    pub target: Vec2,
    /// The features delivered to the estimator this tick (`None`: no frame yet).
    pub delivered: Option<&'a FrameFeatures<2>>,
    /// The estimate.
    pub estimate: &'a Estimate<2, 2>,
    /// The command.
    pub command: Vec2,
}

/// Turns one step into its errors and its `steps.csv` row, measuring with the true camera.
/// `uvs sim` and the pipeline's recorder both use this, so their files agree bit for bit.
pub fn record_step(camera: &Camera, s: StepInputs<'_>) -> (StepErrors, StepRow) {
    let true_j = camera.plane_jacobian(&s.robot);
    let robot_px = camera.project_plane(&s.robot);
    let target_px = camera.project_plane(&s.target);
    let image_px = match (robot_px, target_px) {
        (Some(a), Some(b)) => (a - b).norm(),
        _ => f64::NAN,
    };
    let est = s.estimate;
    let jacobian_rel = true_j
        .map(|j| (est.jacobian - j).norm() / j.norm())
        .unwrap_or(f64::NAN);
    let e = StepErrors {
        image_px,
        workspace_mm: (s.robot - s.target).norm(),
        jacobian_rel,
    };
    let row = StepRow {
        seed: s.seed,
        method: s.method.name(),
        step: s.tick,
        frame_seq: est.frame_seq,
        robot: arr(s.robot),
        target: arr(s.target),
        robot_px: robot_px.map(arr),
        target_px: target_px.map(arr),
        observed_robot_px: s.delivered.and_then(|f| f.robot).map(arr),
        observed_target_px: s.delivered.and_then(|f| f.target).map(arr),
        predicted_robot_px: arr(est.robot),
        predicted_target_px: arr(est.target),
        jacobian: row_major(&est.jacobian),
        true_jacobian: true_j.as_ref().map(row_major),
        command: arr(s.command),
        image_err_px: e.image_px,
        workspace_err_mm: e.workspace_mm,
        jacobian_rel_err: e.jacobian_rel,
    };
    (e, row)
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
    let plant: AnyPlant = scenario.robot.plant.build(scenario.robot_start());
    let mut odometry = OdometryStage::new(plant, scenario.odometry_noise(), seed);
    let delay = if method.is_oracle() {
        0
    } else {
        scenario.delay()
    };
    let mut latency = DelayLine::new(delay);
    let mut estimator = EstimatorStage::new(scenario.compensator(method)?)?;
    let controller = ControllerStage::new(scenario.controller);
    let geometry = scenario.frame_geometry();
    let mut eye = match scenario.run.features {
        FeatureSource::Direct => Eye::Direct(Box::new(DirectCamera::new(
            camera.clone(),
            scenario.camera.width,
            scenario.camera.height,
            scenario.noise.pixel_sigma_px,
            seed,
        ))),
        FeatureSource::Image => Eye::Image {
            camera: Box::new(ImageCamera::new(
                camera.clone(),
                geometry,
                scenario.render,
                seed,
            )),
            extractor: FeatureExtractor::new(scenario.features),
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
    for k in 0..steps {
        let robot = odometry.truth().position;
        let target = path.position(k);
        let seen = eye.see(k, &robot, &target);
        let delivered = latency.push(seen);
        let reading = odometry.reading();
        let true_j = method
            .is_oracle()
            .then(|| camera.plane_jacobian(&robot))
            .flatten();
        let est = estimator.step(delivered.as_ref(), &reading, true_j.as_ref());
        let command = controller.step(&est);
        on_tick(TickTrace {
            tick: k,
            robot: odometry.truth(),
            target,
            seen: &seen,
            frame: eye.frame(),
            delivered: delivered.as_ref(),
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
                estimate: &est,
                command: command.dp,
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
