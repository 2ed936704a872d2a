//! The scenario configuration of uvs.
//!
//! A scenario is one TOML file (see `configs/paper-ring.toml`, every key commented there). It is
//! read in three steps, each with one-line errors that name the key and what is allowed:
//!
//! 1. parse the TOML and apply `--set key=value` overrides (dotted keys, TOML values);
//! 2. deserialize with unknown keys rejected ([`serde_path_to_error`] names the full key);
//! 3. [`Scenario::validate`] checks every range.
//!
//! The builders (`Scenario::camera`, `Scenario::compensator`, …) turn a validated scenario into
//! the stages, so the in-process simulator and the service binaries build them the same way.

use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;
use uvs_core::Vec2;
use uvs_core::camera::{Camera, Distortion, Intrinsics, Pose};
use uvs_core::control::ControllerConfig;
use uvs_core::delay::{
    Compensation, CompensatorConfig, FitConfig, InitialJacobian, Method, TargetConfig,
};
use uvs_core::estimator::EstimatorSpec;
use uvs_core::image::{ExtractorConfig, FrameGeometry, PixelFormat};
use uvs_core::metrics::MetricsConfig;
use uvs_core::nalgebra::Matrix2;
use uvs_core::polyfit::{MAX_DEGREE, MAX_WINDOW};
use uvs_sim::path::{PathSpec, TargetPath};
use uvs_sim::plant::PlantSpec;
use uvs_sim::render::RenderConfig;

/// A configuration error: one line naming the key and the allowed values.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {reason}")]
    Read {
        /// The path given.
        path: String,
        /// Why.
        reason: String,
    },
    /// The file is not valid TOML.
    #[error("config is not valid TOML: {0}")]
    Syntax(String),
    /// A key is unknown, missing or of the wrong type.
    #[error("config key {key}: {reason}")]
    Key {
        /// The full dotted key.
        key: String,
        /// What is wrong and what is expected.
        reason: String,
    },
    /// A value is out of range.
    #[error("config key {key} = {value} is out of range: allowed {allowed}")]
    Range {
        /// The full dotted key.
        key: String,
        /// The value given.
        value: String,
        /// The allowed values.
        allowed: String,
    },
    /// A `--set` override is malformed.
    #[error("--set {0}: expected key=value with a dotted key, e.g. controller.gain=0.5")]
    Override(String),
}

fn range(key: &str, value: impl ToString, allowed: &str) -> ConfigError {
    ConfigError::Range {
        key: key.to_owned(),
        value: value.to_string(),
        allowed: allowed.to_owned(),
    }
}

/// How features reach the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureSource {
    /// Render frames and extract the markers.
    Image,
    /// Project the markers and add pixel noise (fast, for sweeps).
    Direct,
}

/// `[run]`: length, seeds, delay, methods.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Ticks per run.
    pub steps: u64,
    /// First seed; seed i of a multi-seed run is `seed + i`.
    pub seed: u64,
    /// Number of seeds.
    pub seeds: u64,
    /// Camera delay h, ticks.
    pub delay_ticks: i64,
    /// Rendered frames or directly projected features.
    pub features: FeatureSource,
    /// Methods to run, in report order.
    pub methods: Vec<Method>,
}

/// `[camera]`: OpenCV intrinsics and distortion, image size, pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Pixel format of rendered frames.
    pub format: PixelFormat,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Radial distortion r².
    #[serde(default)]
    pub k1: f64,
    /// Radial distortion r⁴.
    #[serde(default)]
    pub k2: f64,
    /// Tangential distortion 1.
    #[serde(default)]
    pub p1: f64,
    /// Tangential distortion 2.
    #[serde(default)]
    pub p2: f64,
    /// Radial distortion r⁶.
    #[serde(default)]
    pub k3: f64,
    /// Optical centre, world mm.
    pub position: [f64; 3],
    /// Point looked at, world mm.
    pub look_at: [f64; 3],
}

/// `[robot]`: plant, start and odometry noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Start position, mm.
    pub start: [f64; 2],
    /// The plant.
    pub plant: PlantSpec,
    /// Odometry noise σ per axis and tick, mm.
    #[serde(default)]
    pub odometry_noise_mm: f64,
    /// Odometry noise σ per mm moved.
    #[serde(default)]
    pub odometry_noise_frac: f64,
}

/// `[target]`: the target's path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSection {
    /// The path.
    pub path: PathSpec,
}

/// `[noise]`: pixel noise of directly projected features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// σ of the pixel noise per coordinate, px (`features = "direct"`).
    pub pixel_sigma_px: f64,
}

/// Parameters of the three base estimators; `kind` chooses one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorSection {
    /// `broyden`, `rls` or `kalman`.
    pub kind: String,
    /// Updates with ‖Δp‖ below this are skipped, mm.
    pub min_step_mm: f64,
    /// Where the initial Ĵ comes from.
    pub init: InitSection,
    /// Broyden's step α ∈ (0, 1].
    pub broyden: BroydenSection,
    /// RLS: forgetting factor λ ∈ (0, 1] and P₀.
    pub rls: RlsSection,
    /// Kalman: q, r, P₀.
    pub kalman: KalmanSection,
}

/// `estimator.init`: exploratory moves or a given guess.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InitSection {
    /// Two orthogonal exploratory moves (along x, then y) of `step_mm` each; Ĵ₀ = ΔF·ΔP⁻¹.
    Explore {
        /// Size of each move, mm.
        step_mm: f64,
    },
    /// A given initial Ĵ, rows in px/mm.
    Guess {
        /// [[j11, j12], [j21, j22]].
        jacobian: [[f64; 2]; 2],
    },
}

/// `[estimator.broyden]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BroydenSection {
    /// Step α ∈ (0, 1].
    pub alpha: f64,
}

/// `[estimator.rls]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RlsSection {
    /// Forgetting factor λ ∈ (0, 1].
    pub lambda: f64,
    /// P₀ = p0·I, mm⁻².
    pub p0: f64,
}

/// `[estimator.kalman]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KalmanSection {
    /// Process noise per update, (px/mm)².
    pub q: f64,
    /// Measurement noise of Δf, px².
    pub r: f64,
    /// Initial covariance, (px/mm)².
    pub p0: f64,
}

/// `[compensation]`: the fit, the target predictor and the odometry history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompensationSection {
    /// The polynomial fit of Ĵ.
    pub fit: FitConfig,
    /// The target predictor.
    pub target: TargetConfig,
    /// Largest delay odometry is kept for, ticks.
    pub max_delay_ticks: usize,
}

/// How the pipeline runs (`uvs run`; `uvs sim` is always lock-step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PipelineMode {
    /// Every stage emits one sample per tick; the run is deterministic and matches `uvs sim`
    /// bit for bit, however loaded the machine is.
    #[default]
    Lockstep,
    /// The robot ticks on `period_ms`, the camera on `camera_period_ms`, the latency stage
    /// delays by a duration: what a robot on a network camera lives with.
    Realtime,
}

/// How a service waits for its inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WaitStrategy {
    /// Sleep on iceoryx2 events (a WaitSet): no CPU while idle.
    #[default]
    Block,
    /// Poll without sleeping: one core per service, for latency measurements only.
    Spin,
}

/// Real time: what makes the estimator compute an estimate (and so the controller a command).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EstimateOn {
    /// Every robot tick, with the frames that arrived since the last (the paper's sampled
    /// loop): a frame waits for the next tick.
    #[default]
    Tick,
    /// The first frame to arrive in a tick, at once, with the tick's odometry; a tick that
    /// gets no frame is estimated when the next begins (and the run's last tick when it
    /// begins). At most one estimate per tick, so the compensator still sees every tick's
    /// odometry once, in order; the command then waits only for the robot's next tick.
    Frame,
}

/// The real-time network camera's delay: each frame is released `delay_ms` after its capture,
/// plus a uniform jitter in ±`jitter_ms`, in capture order; a frame is lost with probability
/// `drop`. Jitter and drops are drawn from the run's seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencySection {
    /// Delay from capture to release, ms.
    pub delay_ms: f64,
    /// Half-width of the uniform jitter, ms (≤ `delay_ms`).
    pub jitter_ms: f64,
    /// Probability that a frame is lost, 0 ≤ drop < 1.
    pub drop: f64,
}

impl Default for LatencySection {
    fn default() -> Self {
        Self {
            delay_ms: 40.0,
            jitter_ms: 0.0,
            drop: 0.0,
        }
    }
}

/// An edge of the pipeline a further latency stage can be injected on (real time). The camera
/// edge's is `pipeline.latency`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Link {
    /// Features → estimator.
    Features,
    /// Odometry → estimator (a robot reporting over a network).
    Odometry,
    /// Estimator → controller.
    Estimate,
    /// Controller → robot (commands over a network).
    Command,
}

impl Link {
    /// Every link, in pipeline order.
    pub const ALL: [Link; 4] = [
        Link::Features,
        Link::Odometry,
        Link::Estimate,
        Link::Command,
    ];

    /// The link's name in the config and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Link::Features => "features",
            Link::Odometry => "odometry",
            Link::Estimate => "estimate",
            Link::Command => "command",
        }
    }

    /// A small code ≥ 1 that tells the link's latency stage apart from the camera edge's (0).
    pub fn code(self) -> u32 {
        self as u32 + 1
    }
}

impl std::str::FromStr for Link {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Link::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| format!("{s}: allowed features, odometry, estimate, command"))
    }
}

/// `[pipeline]`: how `uvs run` runs the scenario. Optional; the defaults are lock-step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// `lockstep` or `realtime`.
    pub mode: PipelineMode,
    /// Real time: the robot's sample period (one tick), ms. A run lasts `run.steps` ticks.
    pub period_ms: f64,
    /// Real time: the camera's frame period, ms (its own clock).
    pub camera_period_ms: f64,
    /// Real time: the camera's first exposure, ms after the robot's first tick.
    pub camera_phase_ms: f64,
    /// Real time: the camera edge's delay (lock-step uses `run.delay_ticks`).
    pub latency: LatencySection,
    /// How every service waits: `block` (default) or `spin`.
    pub wait: WaitStrategy,
    /// Real time: `tick` (default: the estimator runs on each robot tick) or `frame` (on the
    /// first frame of each tick, at once).
    pub estimate_on: EstimateOn,
    /// Real time: further latency stages, one per edge, e.g.
    /// `links = { odometry = { delay_ms = 5.0 }, command = { delay_ms = 3.0, jitter_ms = 1.0 } }`.
    pub links: std::collections::BTreeMap<Link, LatencySection>,
    /// The CPUs the pipeline's services run on (each service pins itself at start; empty, the
    /// default: wherever the scheduler puts them). On a VM, where waking an idle vCPU costs
    /// tens of µs, one core for a whole moderate-rate pipeline keeps every hop's wake-up local.
    pub cpus: Vec<usize>,
    /// Real time: how long each subscriber's frame queue holds frames, ms (default 250; at
    /// least 4 frames): how long a stall (of the machine, of a stage) the pipeline rides out
    /// without losing a frame. A camera further behind its clock than this skips the older
    /// exposures. Each frame topic reserves shared memory for about
    /// 2 × `frame_queue_ms` / `camera_period_ms` frames; only what a stall fills is touched.
    pub frame_queue_ms: f64,
}

/// The most CPUs `pipeline.cpus` may name (Linux's `cpu_set_t`).
pub const MAX_CPUS: usize = 1024;

impl Default for PipelineSection {
    fn default() -> Self {
        Self {
            mode: PipelineMode::Lockstep,
            period_ms: 20.0,
            camera_period_ms: 20.0,
            camera_phase_ms: 1.0,
            latency: LatencySection::default(),
            wait: WaitStrategy::Block,
            estimate_on: EstimateOn::Tick,
            links: Default::default(),
            cpus: Vec::new(),
            frame_queue_ms: 250.0,
        }
    }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// `[run]`.
    pub run: RunConfig,
    /// `[camera]`.
    pub camera: CameraConfig,
    /// `[robot]`.
    pub robot: RobotConfig,
    /// `[target]`.
    pub target: TargetSection,
    /// `[noise]`.
    pub noise: NoiseConfig,
    /// `[render]`.
    pub render: RenderConfig,
    /// `[features]`.
    pub features: ExtractorConfig,
    /// `[estimator]`.
    pub estimator: EstimatorSection,
    /// `[compensation]`.
    pub compensation: CompensationSection,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[metrics]`.
    pub metrics: MetricsConfig,
    /// `[pipeline]` (optional).
    #[serde(default)]
    pub pipeline: PipelineSection,
}

/// Sets `key` (dotted) in a TOML table to `value`, parsed as a TOML value when it is one and as
/// a string otherwise.
pub fn apply_override(root: &mut toml::Table, assignment: &str) -> Result<(), ConfigError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| ConfigError::Override(assignment.to_owned()))?;
    let key = key.trim();
    let raw = raw.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(ConfigError::Override(assignment.to_owned()));
    }
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()));
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut table = root;
    for part in parts {
        let entry = table
            .entry(part.to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry.as_table_mut().ok_or_else(|| ConfigError::Key {
            key: key.to_owned(),
            reason: format!("{part} is not a table"),
        })?;
    }
    table.insert(last.to_owned(), value);
    Ok(())
}

impl Scenario {
    /// Reads, overrides, deserializes and validates a scenario file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_toml(&text, overrides)
    }

    /// Parses, overrides, deserializes and validates scenario text.
    pub fn from_toml(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            ConfigError::Syntax(e.to_string().lines().next().unwrap_or_default().to_owned())
        })?;
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        let scenario: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigError::Key {
                key: e.path().to_string(),
                reason: e
                    .inner()
                    .to_string()
                    .lines()
                    .next()
                    .unwrap_or_default()
                    .to_owned(),
            })?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Checks every range; the first violation is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        if !(1..=1_000_000).contains(&r.steps) {
            return Err(range("run.steps", r.steps, "1 ≤ steps ≤ 1000000"));
        }
        if !(1..=10_000).contains(&r.seeds) {
            return Err(range("run.seeds", r.seeds, "1 ≤ seeds ≤ 10000"));
        }
        let max_delay = self.compensation.max_delay_ticks;
        if !(0..=max_delay as i64).contains(&r.delay_ticks) {
            return Err(range(
                "run.delay_ticks",
                r.delay_ticks,
                &format!("0 ≤ delay_ticks ≤ compensation.max_delay_ticks = {max_delay}"),
            ));
        }
        if !(1..=1024).contains(&max_delay) {
            return Err(range(
                "compensation.max_delay_ticks",
                max_delay,
                "1 ≤ max_delay_ticks ≤ 1024",
            ));
        }
        if r.methods.is_empty() {
            return Err(range(
                "run.methods",
                "[]",
                "a non-empty list of traditional, aligned, smith, paper, oracle",
            ));
        }
        let c = &self.camera;
        if !(1..=16384).contains(&c.width) {
            return Err(range("camera.width", c.width, "1 ≤ width ≤ 16384"));
        }
        if !(1..=16384).contains(&c.height) {
            return Err(range("camera.height", c.height, "1 ≤ height ≤ 16384"));
        }
        self.camera_model()?;
        let finite_pos = |key: &str, v: f64| -> Result<(), ConfigError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(range(key, v, "a finite number ≥ 0"))
            }
        };
        finite_pos("robot.odometry_noise_mm", self.robot.odometry_noise_mm)?;
        finite_pos("robot.odometry_noise_frac", self.robot.odometry_noise_frac)?;
        finite_pos("noise.pixel_sigma_px", self.noise.pixel_sigma_px)?;
        finite_pos("render.noise_sigma", self.render.noise_sigma)?;
        if !self.robot.start.iter().all(|v| v.is_finite()) {
            return Err(range(
                "robot.start",
                format!("{:?}", self.robot.start),
                "finite mm",
            ));
        }
        if let PlantSpec::Unicycle {
            max_speed_mm,
            max_turn_deg,
            heading_deg,
        } = self.robot.plant
        {
            if !(max_speed_mm > 0.0 && max_speed_mm.is_finite()) {
                return Err(range("robot.plant.max_speed_mm", max_speed_mm, "> 0"));
            }
            if !(max_turn_deg > 0.0 && max_turn_deg <= 180.0) {
                return Err(range(
                    "robot.plant.max_turn_deg",
                    max_turn_deg,
                    "0 < max_turn_deg ≤ 180",
                ));
            }
            if !heading_deg.is_finite() {
                return Err(range(
                    "robot.plant.heading_deg",
                    heading_deg,
                    "finite degrees",
                ));
            }
        }
        self.validate_path()?;
        self.validate_pipeline()?;
        self.validate_image()?;
        self.validate_estimator()?;
        let ctl = &self.controller;
        if !(ctl.gain > 0.0 && ctl.gain <= 2.0) {
            return Err(range("controller.gain", ctl.gain, "0 < gain ≤ 2"));
        }
        if !(ctl.max_step_mm > 0.0 && ctl.max_step_mm.is_finite()) {
            return Err(range(
                "controller.max_step_mm",
                ctl.max_step_mm,
                "a finite number > 0",
            ));
        }
        finite_pos("controller.sigma_floor", ctl.sigma_floor)?;
        let m = &self.metrics;
        if m.steady_from > m.steady_to {
            return Err(range(
                "metrics.steady_from",
                m.steady_from,
                &format!("≤ metrics.steady_to = {}", m.steady_to),
            ));
        }
        for (key, v) in [
            ("metrics.reach_mm", m.reach_mm),
            ("metrics.settle_px", m.settle_px),
            ("metrics.diverge_mm", m.diverge_mm),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(range(key, v, "a finite number > 0"));
            }
        }
        Ok(())
    }

    fn validate_pipeline(&self) -> Result<(), ConfigError> {
        fn validate_latency(key: &str, l: &LatencySection) -> Result<(), ConfigError> {
            if !(0.0..=10_000.0).contains(&l.delay_ms) {
                return Err(range(
                    &format!("{key}.delay_ms"),
                    l.delay_ms,
                    "0 ≤ ms ≤ 10000",
                ));
            }
            if !(0.0..=l.delay_ms).contains(&l.jitter_ms) {
                return Err(range(
                    &format!("{key}.jitter_ms"),
                    l.jitter_ms,
                    &format!("0 ≤ ms ≤ delay_ms = {}", l.delay_ms),
                ));
            }
            if !(0.0..1.0).contains(&l.drop) {
                return Err(range(&format!("{key}.drop"), l.drop, "0 ≤ drop < 1"));
            }
            Ok(())
        }
        let p = &self.pipeline;
        for (key, v) in [
            ("pipeline.period_ms", p.period_ms),
            ("pipeline.camera_period_ms", p.camera_period_ms),
        ] {
            if !(0.1..=10_000.0).contains(&v) {
                return Err(range(key, v, "0.1 ≤ ms ≤ 10000"));
            }
        }
        if !(0.0..p.camera_period_ms).contains(&p.camera_phase_ms) {
            return Err(range(
                "pipeline.camera_phase_ms",
                p.camera_phase_ms,
                &format!("0 ≤ ms < camera_period_ms = {}", p.camera_period_ms),
            ));
        }
        if !(1.0..=1000.0).contains(&p.frame_queue_ms) {
            return Err(range(
                "pipeline.frame_queue_ms",
                p.frame_queue_ms,
                "1 ≤ ms ≤ 1000",
            ));
        }
        if let Some(&cpu) = p.cpus.iter().find(|&&c| c >= MAX_CPUS) {
            return Err(range(
                "pipeline.cpus",
                cpu,
                &format!("CPU numbers < {MAX_CPUS}"),
            ));
        }
        validate_latency("pipeline.latency", &p.latency)?;
        for (link, l) in &p.links {
            validate_latency(&format!("pipeline.links.{}", link.name()), l)?;
        }
        if !p.links.is_empty() && p.mode != PipelineMode::Realtime {
            return Err(range(
                "pipeline.links",
                format!("{} link(s)", p.links.len()),
                "only with mode = \"realtime\" (lock-step delays the camera edge by run.delay_ticks)",
            ));
        }
        if p.mode == PipelineMode::Realtime {
            let need = self.realtime_delay_ticks();
            let max_delay = self.compensation.max_delay_ticks;
            if need > max_delay {
                return Err(range(
                    "compensation.max_delay_ticks",
                    max_delay,
                    &format!(
                        "≥ {need}: frames may be that many ticks old with pipeline.latency (delay + jitter + camera period)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Real time: the most ticks a frame can be behind the robot when it is used (delay and
    /// jitter, one camera period of exposure phase, one tick of waiting for the next estimate).
    pub fn realtime_delay_ticks(&self) -> usize {
        let p = &self.pipeline;
        let link = |l: Link| p.links.get(&l).map_or(0.0, |l| l.delay_ms + l.jitter_ms);
        let worst_ms =
            p.latency.delay_ms + p.latency.jitter_ms + p.camera_period_ms + link(Link::Features);
        (worst_ms / p.period_ms).ceil() as usize + 1
    }

    /// Samples held by any latency stage at once (sizes the borrow limits): the camera edge's
    /// [`Scenario::frames_in_flight`], or a link's samples within its longest delay.
    pub fn samples_in_flight(&self) -> usize {
        let p = &self.pipeline;
        let links = p.links.iter().map(|(link, l)| {
            let period = match link {
                Link::Features => p.camera_period_ms,
                _ => p.period_ms,
            };
            ((l.delay_ms + l.jitter_ms) / period).ceil() as usize + 1
        });
        links.fold(self.frames_in_flight(), usize::max)
    }

    /// Frames in flight in the latency stage at once (sizes its shared memory): lock-step h,
    /// real time the frames captured within the longest delay.
    pub fn frames_in_flight(&self) -> usize {
        match self.pipeline.mode {
            PipelineMode::Lockstep => self.delay(),
            PipelineMode::Realtime => {
                let p = &self.pipeline;
                ((p.latency.delay_ms + p.latency.jitter_ms) / p.camera_period_ms).ceil() as usize
                    + 1
            }
        }
    }

    /// True in real-time mode.
    pub fn realtime(&self) -> bool {
        self.pipeline.mode == PipelineMode::Realtime
    }

    fn validate_path(&self) -> Result<(), ConfigError> {
        type Checks = Vec<(&'static str, f64)>;
        let (step, finite, lengths): (f64, Checks, Checks) = match self.target.path {
            PathSpec::Ring {
                start,
                length_mm,
                step_mm,
                heading_deg,
                ..
            } => (
                step_mm,
                vec![
                    ("target.path.start", start[0] + start[1]),
                    ("target.path.heading_deg", heading_deg),
                ],
                vec![("target.path.length_mm", length_mm)],
            ),
            PathSpec::Line {
                start,
                step_mm,
                heading_deg,
            } => (
                step_mm,
                vec![
                    ("target.path.start", start[0] + start[1]),
                    ("target.path.heading_deg", heading_deg),
                ],
                vec![],
            ),
            PathSpec::FigureEight {
                centre,
                width_mm,
                step_mm,
            } => (
                step_mm,
                vec![("target.path.centre", centre[0] + centre[1])],
                vec![("target.path.width_mm", width_mm)],
            ),
        };
        if !(step >= 0.0 && step.is_finite()) {
            return Err(range("target.path.step_mm", step, "a finite number ≥ 0"));
        }
        for (key, v) in finite {
            if !v.is_finite() {
                return Err(range(key, v, "finite numbers"));
            }
        }
        for (key, v) in lengths {
            if !(v > 0.0 && v.is_finite()) {
                return Err(range(key, v, "a finite length > 0 mm"));
            }
        }
        Ok(())
    }

    fn validate_image(&self) -> Result<(), ConfigError> {
        let ch = self.camera.format.channels();
        for (key, m) in [
            ("render.robot", &self.render.robot),
            ("render.target", &self.render.target),
        ] {
            if m.channel >= ch {
                return Err(range(
                    &format!("{key}.channel"),
                    m.channel,
                    &format!("< {ch} for camera.format = {:?}", self.camera.format),
                ));
            }
            if !(m.diameter_mm > 0.0 && m.diameter_mm.is_finite()) {
                return Err(range(&format!("{key}.diameter_mm"), m.diameter_mm, "> 0"));
            }
        }
        if !(1..=16).contains(&self.render.supersample) {
            return Err(range(
                "render.supersample",
                self.render.supersample,
                "1 ≤ supersample ≤ 16",
            ));
        }
        let f = &self.features;
        for (key, m) in [("features.robot", &f.robot), ("features.target", &f.target)] {
            if m.channel >= ch {
                return Err(range(
                    &format!("{key}.channel"),
                    m.channel,
                    &format!("< {ch} for camera.format = {:?}", self.camera.format),
                ));
            }
        }
        if !(1..=64).contains(&f.coarse_step) {
            return Err(range(
                "features.coarse_step",
                f.coarse_step,
                "1 ≤ coarse_step ≤ 64",
            ));
        }
        if f.min_area_px > f.max_area_px {
            return Err(range(
                "features.min_area_px",
                f.min_area_px,
                "≤ features.max_area_px",
            ));
        }
        Ok(())
    }

    fn validate_estimator(&self) -> Result<(), ConfigError> {
        let e = &self.estimator;
        self.estimator_spec()?;
        if !(e.min_step_mm >= 0.0 && e.min_step_mm.is_finite()) {
            return Err(range(
                "estimator.min_step_mm",
                e.min_step_mm,
                "a finite number ≥ 0",
            ));
        }
        match e.init {
            InitSection::Explore { step_mm } if !(step_mm > 0.0 && step_mm.is_finite()) => {
                return Err(range(
                    "estimator.init.step_mm",
                    step_mm,
                    "a finite number > 0",
                ));
            }
            InitSection::Guess { jacobian }
                if !jacobian.iter().flatten().all(|v| v.is_finite()) =>
            {
                return Err(range(
                    "estimator.init.jacobian",
                    format!("{jacobian:?}"),
                    "finite px/mm",
                ));
            }
            _ => {}
        }
        let b = e.broyden.alpha;
        if !(b > 0.0 && b <= 1.0) {
            return Err(range("estimator.broyden.alpha", b, "0 < alpha ≤ 1"));
        }
        let rls = e.rls;
        if !(rls.lambda > 0.0 && rls.lambda <= 1.0) {
            return Err(range("estimator.rls.lambda", rls.lambda, "0 < lambda ≤ 1"));
        }
        if !(rls.p0 > 0.0 && rls.p0.is_finite()) {
            return Err(range("estimator.rls.p0", rls.p0, "a finite number > 0"));
        }
        let k = e.kalman;
        if !(k.q >= 0.0 && k.q.is_finite()) {
            return Err(range("estimator.kalman.q", k.q, "a finite number ≥ 0"));
        }
        if !(k.r > 0.0 && k.r.is_finite()) {
            return Err(range("estimator.kalman.r", k.r, "a finite number > 0"));
        }
        if !(k.p0 > 0.0 && k.p0.is_finite()) {
            return Err(range("estimator.kalman.p0", k.p0, "a finite number > 0"));
        }
        let fit = &self.compensation.fit;
        if !(1..=MAX_WINDOW).contains(&fit.window) {
            return Err(range(
                "compensation.fit.window",
                fit.window,
                &format!("1 ≤ window ≤ {MAX_WINDOW}"),
            ));
        }
        if fit.degree >= fit.window || fit.degree > MAX_DEGREE {
            return Err(range(
                "compensation.fit.degree",
                fit.degree,
                &format!(
                    "0 ≤ degree < compensation.fit.window = {} and degree ≤ {MAX_DEGREE}",
                    fit.window
                ),
            ));
        }
        if !(fit.weight_decay > 0.0 && fit.weight_decay <= 1.0) {
            return Err(range(
                "compensation.fit.weight_decay",
                fit.weight_decay,
                "0 < weight_decay ≤ 1",
            ));
        }
        if !(fit.min_spread_mm >= 0.0 && fit.min_spread_mm.is_finite()) {
            return Err(range(
                "compensation.fit.min_spread_mm",
                fit.min_spread_mm,
                "a finite number ≥ 0",
            ));
        }
        if !(fit.max_extrapolation >= 1.0 && fit.max_extrapolation.is_finite()) {
            return Err(range(
                "compensation.fit.max_extrapolation",
                fit.max_extrapolation,
                "a finite number ≥ 1 (half-spreads of the window)",
            ));
        }
        let t = &self.compensation.target;
        let need = match t.model {
            uvs_core::delay::TargetModel::None => 1,
            uvs_core::delay::TargetModel::ConstantVelocity => 2,
            uvs_core::delay::TargetModel::ConstantAcceleration => 3,
        };
        if !(need..=MAX_WINDOW).contains(&t.window) {
            return Err(range(
                "compensation.target.window",
                t.window,
                &format!("{need} ≤ window ≤ {MAX_WINDOW} for model {:?}", t.model),
            ));
        }
        Ok(())
    }

    /// The camera model.
    pub fn camera_model(&self) -> Result<Camera, ConfigError> {
        let c = &self.camera;
        Camera::new(
            Intrinsics {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
            },
            Distortion {
                k1: c.k1,
                k2: c.k2,
                p1: c.p1,
                p2: c.p2,
                k3: c.k3,
            },
            Pose {
                position: c.position,
                look_at: c.look_at,
            },
        )
        .map_err(|e| match e {
            uvs_core::camera::CameraError::Invalid {
                field,
                value,
                allowed,
            } => range(&format!("camera.{field}"), value, allowed),
            uvs_core::camera::CameraError::Degenerate(why) => range(
                "camera.position",
                format!("{:?} looking at {:?}", c.position, c.look_at),
                why,
            ),
        })
    }

    /// The frame geometry (tightly packed).
    pub fn frame_geometry(&self) -> FrameGeometry {
        FrameGeometry::packed(self.camera.width, self.camera.height, self.camera.format)
    }

    /// The chosen base estimator.
    pub fn estimator_spec(&self) -> Result<EstimatorSpec, ConfigError> {
        let e = &self.estimator;
        Ok(match e.kind.as_str() {
            "broyden" => EstimatorSpec::Broyden {
                alpha: e.broyden.alpha,
            },
            "rls" => EstimatorSpec::Rls {
                lambda: e.rls.lambda,
                p0: e.rls.p0,
            },
            "kalman" => EstimatorSpec::Kalman {
                q: e.kalman.q,
                r: e.kalman.r,
                p0: e.kalman.p0,
            },
            other => {
                return Err(range(
                    "estimator.kind",
                    format!("{other:?}"),
                    "broyden, rls, kalman",
                ));
            }
        })
    }

    /// The delay h in ticks (validated ≥ 0).
    pub fn delay(&self) -> usize {
        self.run.delay_ticks.max(0) as usize
    }

    /// The compensator configuration for `method`.
    pub fn compensator(&self, method: Method) -> Result<CompensatorConfig<2, 2>, ConfigError> {
        let e = &self.estimator;
        let init = match e.init {
            InitSection::Guess { jacobian: g } => {
                InitialJacobian::Guess(Matrix2::new(g[0][0], g[0][1], g[1][0], g[1][1]))
            }
            InitSection::Explore { step_mm } => {
                InitialJacobian::Explore(Matrix2::identity() * step_mm)
            }
        };
        Ok(CompensatorConfig {
            method,
            compensation: method.compensation(),
            estimator: self.estimator_spec()?,
            fit: self.compensation.fit,
            target: self.compensation.target,
            init,
            min_step_mm: e.min_step_mm,
            max_delay_ticks: self.compensation.max_delay_ticks,
        })
    }

    /// The switches of `method` (for reports).
    pub fn compensation_of(method: Method) -> Compensation {
        method.compensation()
    }

    /// The robot's start position.
    pub fn robot_start(&self) -> Vec2 {
        Vec2::from(self.robot.start)
    }

    /// The target's path.
    pub fn target_path(&self) -> TargetPath {
        TargetPath::new(self.target.path)
    }

    /// The odometry noise.
    pub fn odometry_noise(&self) -> uvs_sim::plant::OdometryNoise {
        uvs_sim::plant::OdometryNoise {
            noise_mm: self.robot.odometry_noise_mm,
            noise_frac: self.robot.odometry_noise_frac,
        }
    }

    /// The whole scenario as a TOML value (for `summary.json`).
    pub fn to_toml_value(&self) -> toml::Value {
        toml::Value::try_from(self).unwrap_or(toml::Value::Table(toml::Table::new()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

    fn err(overrides: &[&str]) -> String {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        Scenario::from_toml(PAPER, &o).unwrap_err().to_string()
    }

    #[test]
    fn the_paper_config_loads() {
        let s = Scenario::from_toml(PAPER, &[]).unwrap();
        assert_eq!(s.run.delay_ticks, 2);
        assert_eq!(s.compensation.fit.degree, 2);
        assert_eq!(s.compensation.fit.window, 6);
        assert!(s.compensator(Method::Paper).is_ok());
    }

    #[test]
    fn overrides_set_dotted_keys() {
        let s = Scenario::from_toml(
            PAPER,
            &[
                "controller.gain=0.5".into(),
                "camera.k1 = -0.2".into(),
                "estimator.kind=kalman".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.controller.gain, 0.5);
        assert_eq!(s.camera.k1, -0.2);
        assert_eq!(s.estimator_spec().unwrap().name(), "kalman");
        assert!(err(&["nonsense"]).starts_with("--set nonsense"));
    }

    #[test]
    fn bad_values_name_the_key_and_the_allowed_range() {
        let e = err(&["controller.gian=0.5"]);
        assert!(
            e.contains("controller") && e.contains("gian") && e.contains("gain"),
            "{e}"
        );
        let e = err(&["compensation.fit.degree=6"]);
        assert!(
            e.contains("compensation.fit.degree = 6") && e.contains("< compensation.fit.window"),
            "{e}"
        );
        let e = err(&["estimator.rls.lambda=1.5"]);
        assert!(
            e.contains("estimator.rls.lambda = 1.5") && e.contains("0 < lambda ≤ 1"),
            "{e}"
        );
        let e = err(&["estimator.rls.lambda=0"]);
        assert!(e.contains("estimator.rls.lambda"), "{e}");
        let e = err(&["run.delay_ticks=-1"]);
        assert!(
            e.contains("run.delay_ticks = -1") && e.contains("0 ≤ delay_ticks"),
            "{e}"
        );
        let e = err(&["estimator.kind=magic"]);
        assert!(
            e.contains("estimator.kind") && e.contains("broyden, rls, kalman"),
            "{e}"
        );
        let e = err(&["run.methods=[\"fastest\"]"]);
        assert!(
            e.contains("run.methods") && e.contains("traditional"),
            "{e}"
        );
        let e = err(&["camera.fx=-3"]);
        assert!(e.contains("camera.fx"), "{e}");
        for bad in [
            "controller.gian=0.5",
            "compensation.fit.degree=6",
            "run.delay_ticks=-1",
            "camera.look_at=[0.0,0.0,5000.0]",
            "target.path.kind=\"spiral\"",
        ] {
            let e = err(&[bad]);
            assert_eq!(e.lines().count(), 1, "{bad}: {e}");
        }
    }

    #[test]
    fn the_pipeline_section_is_optional_and_checked() {
        let s = Scenario::from_toml(PAPER, &[]).unwrap();
        assert_eq!(s.pipeline, PipelineSection::default());
        assert!(!s.realtime());
        assert_eq!(s.frames_in_flight(), 2, "lock-step holds h frames");
        let rt = include_str!("../../../configs/paper-ring-realtime.toml");
        let s = Scenario::from_toml(rt, &[]).unwrap();
        assert!(s.realtime());
        assert_eq!(s.pipeline.latency.delay_ms, 40.0);
        // 40 ms at a 20 ms camera period: 2 frames wait, plus the one arriving.
        assert_eq!(s.frames_in_flight(), 3);
        // (40 + 0 + 20) / 20 + 1 ticks at most between a frame's tick and its use.
        assert_eq!(s.realtime_delay_ticks(), 4);
        for (o, want) in [
            ("pipeline.mode=\"fast\"", "pipeline.mode"),
            ("pipeline.period_ms=0", "pipeline.period_ms = 0"),
            (
                "pipeline.camera_phase_ms=20",
                "pipeline.camera_phase_ms = 20",
            ),
            ("pipeline.latency.drop=1", "pipeline.latency.drop = 1"),
            (
                "pipeline.latency.jitter_ms=50",
                "jitter_ms = 50 is out of range: allowed 0 ≤ ms ≤ delay_ms = 40",
            ),
            ("pipeline.wait=\"poll\"", "pipeline.wait"),
            ("pipeline.cpus=[1, 4096]", "pipeline.cpus = 4096"),
            ("pipeline.cpus=[-1]", "pipeline.cpus"),
            (
                "pipeline.frame_queue_ms=0.5",
                "pipeline.frame_queue_ms = 0.5 is out of range: allowed 1 ≤ ms ≤ 1000",
            ),
            (
                "pipeline.frame_queue_ms=2000",
                "pipeline.frame_queue_ms = 2000",
            ),
            ("pipeline.latency.delays_ms=3", "pipeline.latency"),
        ] {
            let e = err(&[o]);
            assert!(e.contains(want), "{o}: {e}");
        }
        let e = err(&["pipeline.links={odometry={delay_ms=5.0}}"]);
        assert!(
            e.contains("pipeline.links") && e.contains("realtime"),
            "{e}"
        );
        let links = |o: &str| Scenario::from_toml(rt, &[o.to_owned()]);
        let s = links("pipeline.links={odometry={delay_ms=5.0},command={delay_ms=45.0}}").unwrap();
        assert_eq!(s.pipeline.links[&Link::Odometry].delay_ms, 5.0);
        assert_eq!(
            s.samples_in_flight(),
            4,
            "45 ms of 20 ms commands: 3 held + 1"
        );
        for (o, want) in [
            ("pipeline.links={wheel={delay_ms=1.0}}", "pipeline.links"),
            (
                "pipeline.links={command={delay_ms=1.0,drop=2.0}}",
                "pipeline.links.command.drop = 2",
            ),
        ] {
            let e = links(o).unwrap_err().to_string();
            assert!(e.contains(want), "{o}: {e}");
        }
        let e = Scenario::from_toml(rt, &["pipeline.latency.delay_ms=400".to_owned()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("compensation.max_delay_ticks = 16") && e.contains("≥ 22"),
            "{e}"
        );
    }

    #[test]
    fn a_missing_file_is_a_read_error() {
        let e = Scenario::load(Path::new("/nonexistent/x.toml"), &[]).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }));
        assert!(e.to_string().contains("/nonexistent/x.toml"));
    }

    #[test]
    fn syntax_errors_are_one_line() {
        let e = Scenario::from_toml("[run\nsteps = 3", &[])
            .unwrap_err()
            .to_string();
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

#[cfg(test)]
mod properties {
    use super::*;
    use proptest::prelude::*;

    const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

    proptest! {
        /// Any text is either a scenario or one line of error; never a panic.
        #[test]
        fn any_text_gives_a_scenario_or_one_error_line(text in "\\PC{0,200}") {
            if let Err(e) = Scenario::from_toml(&text, &[]) {
                prop_assert_eq!(e.to_string().lines().count(), 1);
            }
        }

        /// Any override of any key either validates or names a problem in one line.
        #[test]
        fn any_override_gives_a_scenario_or_one_error_line(
            key in "(run|camera|robot|estimator|compensation|controller|metrics)(\\.[a-z_0-9]{1,12}){0,2}",
            value in "[-+0-9.e\"a-z\\[\\],{}= ]{0,24}",
        ) {
            match Scenario::from_toml(PAPER, &[format!("{key}={value}")]) {
                Ok(s) => prop_assert!(s.validate().is_ok()),
                Err(e) => prop_assert_eq!(e.to_string().lines().count(), 1),
            }
        }

        /// Numeric overrides of ranged keys are accepted exactly when in range.
        #[test]
        fn lambda_is_accepted_exactly_in_its_range(lambda in -2.0f64..3.0) {
            let r = Scenario::from_toml(PAPER, &[format!("estimator.rls.lambda={lambda:?}")]);
            prop_assert_eq!(r.is_ok(), lambda > 0.0 && lambda <= 1.0);
        }
    }
}
