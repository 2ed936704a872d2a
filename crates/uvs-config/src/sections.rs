//! The sections of a scenario, as they are in the TOML file: every key, its type and its
//! default. Unknown keys are rejected.

use serde::{Deserialize, Serialize};
use uvs_core::control::ControllerConfig;
use uvs_core::delay::{AgeConfig, Alignment, FitConfig, Method, TargetConfig, TrackingConfig};
use uvs_core::image::{ExtractorConfig, PixelFormat};
use uvs_core::metrics::MetricsConfig;
use uvs_sim::numbering::FrameNumbering;
use uvs_sim::path::PathSpec;
use uvs_sim::plant::PlantSpec;
use uvs_sim::render::RenderConfig;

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
    /// Lock-step: the camera's delay changes to `delay_ticks` at `tick` (in tick order).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub delay_changes: Vec<DelayChange>,
    /// Rendered frames or directly projected features.
    pub features: FeatureSource,
    /// Methods to run, in report order.
    pub methods: Vec<Method>,
}

/// A change of the lock-step camera delay mid-run (`run.delay_changes`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelayChange {
    /// The first tick of the new delay.
    pub tick: u64,
    /// The new delay, ticks. A longer delay holds frames back (none arrives until the first
    /// frame of the new delay is due); a shorter one loses the frames it overtakes.
    pub delay_ticks: usize,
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
    /// Where the frames come from: the renderer (default), an MJPEG stream, a folder of
    /// images, or a V4L2 device.
    #[serde(default, skip_serializing_if = "CameraSource::is_render")]
    pub source: CameraSource,
    /// How the simulated camera numbers its frames: `"counted"` (default), or `"constant"` /
    /// `"scrambled"`, numbers no estimator can align by.
    #[serde(default, skip_serializing_if = "FrameNumbering::is_counted")]
    pub sequence: FrameNumbering,
}

/// `camera.source`: where the camera service's frames come from. Every source delivers frames
/// of `camera.width` × `camera.height` in `camera.format`; a frame of another size is counted and
/// skipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CameraSource {
    /// The simulated scene, rendered (the default).
    #[default]
    Render,
    /// An IP camera's `multipart/x-mixed-replace` JPEG stream over HTTP (real time only). Each
    /// frame is stamped with the camera's own `X-Timestamp` where the stream carries one, else
    /// on arrival, and numbered by the robot tick of that time.
    Mjpeg {
        /// `http://HOST:PORT/PATH`.
        url: String,
        /// The first wait before reconnecting after the stream is lost, ms; it doubles after
        /// each failed attempt up to `max_backoff_ms`. Default 100.
        #[serde(default = "default_reconnect_ms")]
        reconnect_ms: f64,
        /// The longest wait between reconnection attempts, ms. Default 2000.
        #[serde(default = "default_max_backoff_ms")]
        max_backoff_ms: f64,
        /// A stream silent this long is taken as lost, ms. Default 2000.
        #[serde(default = "default_stream_timeout_ms")]
        timeout_ms: f64,
        /// The largest part accepted, bytes; a larger one is skipped. Default 16 MiB.
        #[serde(default = "default_max_part_bytes")]
        max_part_bytes: u64,
    },
    /// A folder of PNG or JPEG frames, in name order (recorded data). Lock-step: image k is the
    /// frame of tick k. Real time: shown at `fps` on the camera's clock.
    Images {
        /// The folder.
        dir: std::path::PathBuf,
        /// Frames per second in real time. Default 20.
        #[serde(default = "default_fps")]
        fps: f64,
    },
    /// A local V4L2 camera (`uvs-camera` built with the `v4l2` feature).
    V4l2 {
        /// The device, e.g. `/dev/video0`.
        device: std::path::PathBuf,
        /// Frames per second asked of the device. Default 30.
        #[serde(default = "default_v4l2_fps")]
        fps: f64,
        /// The pixel format asked of the device: "YUYV" (default), "MJPG", "RGB3" or "GREY".
        #[serde(default = "default_fourcc")]
        fourcc: String,
    },
}

impl CameraSource {
    /// Whether this is the renderer (the default).
    pub fn is_render(&self) -> bool {
        matches!(self, CameraSource::Render)
    }

    /// Its `kind`, as in the config.
    pub fn kind(&self) -> &'static str {
        match self {
            CameraSource::Render => "render",
            CameraSource::Mjpeg { .. } => "mjpeg",
            CameraSource::Images { .. } => "images",
            CameraSource::V4l2 { .. } => "v4l2",
        }
    }
}

fn default_reconnect_ms() -> f64 {
    100.0
}

fn default_max_backoff_ms() -> f64 {
    2000.0
}

fn default_stream_timeout_ms() -> f64 {
    2000.0
}

fn default_max_part_bytes() -> u64 {
    16 << 20
}

fn default_fps() -> f64 {
    20.0
}

fn default_v4l2_fps() -> f64 {
    30.0
}

fn default_fourcc() -> String {
    "YUYV".into()
}

/// The V4L2 pixel formats the camera service decodes.
pub const V4L2_FOURCCS: [&str; 4] = ["YUYV", "MJPG", "RGB3", "GREY"];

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
    /// Real time: a command computed for a tick that began longer ago than this is never
    /// executed (the robot stands still instead), ms; the robot also stands still through any
    /// period in which no command arrived, unless it holds one (`hold_ms`). Default 100.
    #[serde(default = "default_command_timeout_ms")]
    pub command_timeout_ms: f64,
    /// Real time: through a period in which no command arrived, the robot goes on executing the
    /// one it executed last (a drive holding its velocity) while the tick that command was
    /// computed for began at most this long ago, ms (never longer than `command_timeout_ms`).
    /// Default 0: it stands still.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub hold_ms: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn default_command_timeout_ms() -> f64 {
    100.0
}

/// What the supervisor does when a service exits before the batch is over
/// (`pipeline.restart`, `pipeline.service_restart`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: the run ends with status `failed` (what it recorded is written).
    #[default]
    Never,
    /// When it exits with an error or is killed by a signal.
    OnFailure,
    /// Whenever it exits before the batch is over.
    Always,
}

impl std::fmt::Display for RestartPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RestartPolicy::Never => "never",
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
        })
    }
}

impl RestartPolicy {
    /// Does this policy restart a service that exited this way (`success`: status 0)?
    pub fn restarts(self, success: bool) -> bool {
        match self {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => !success,
            RestartPolicy::Always => true,
        }
    }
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
    /// A constant offset of the target marker's centroid from the projection of its centre,
    /// (u, v) px (`features = "direct"`; default none): what a rendered or printed marker's
    /// shading, a lens or a JPEG's chroma subsampling makes of it, which no estimator can see.
    #[serde(default)]
    pub target_offset_px: [f64; 2],
}

/// Parameters of the three base estimators; `kind` chooses one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorSection {
    /// `broyden`, `rls` or `kalman`.
    pub kind: String,
    /// Updates with ‖Δp‖ below this are skipped, mm.
    pub min_step_mm: f64,
    /// Motion below `min_step_mm` adds up: a frame too close to the last one used is compared
    /// with the same one again at the next frame, until the robot has moved enough (default
    /// false: each pair of frames is one update or none, as in the paper). At a high rate each
    /// tick moves far less than a frame's noise shows.
    #[serde(default)]
    pub accumulate: bool,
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
    /// Two orthogonal exploratory moves (along x, then y) of `step_mm` each, once a frame has
    /// shown the robot; Ĵ₀ = ΔF·ΔP⁻¹ (or the least squares of every pair the moves gave).
    Explore {
        /// Size of each move, mm.
        step_mm: f64,
        /// A move is commanded until the robot made half of it along its direction, or for
        /// this many ticks at most (`move_s`: in seconds).
        #[serde(default = "default_move_ticks")]
        move_ticks: u64,
        /// The run fails if it does not servo by this tick (`max_s`: in seconds).
        #[serde(default = "default_max_ticks")]
        max_ticks: u64,
    },
    /// A given initial Ĵ, rows in px/mm, used once a frame has shown the robot.
    Guess {
        /// [[j11, j12], [j21, j22]].
        jacobian: [[f64; 2]; 2],
        /// The run fails if no frame has shown the robot by this tick (`max_s`: in seconds).
        #[serde(default = "default_max_ticks")]
        max_ticks: u64,
    },
}

fn default_move_ticks() -> u64 {
    uvs_core::delay::StartLimits::default().move_ticks
}

fn default_max_ticks() -> u64 {
    uvs_core::delay::StartLimits::default().max_ticks
}

impl InitSection {
    /// The bounds of the start it sets.
    pub fn start_limits(&self) -> uvs_core::delay::StartLimits {
        match *self {
            InitSection::Explore {
                move_ticks,
                max_ticks,
                ..
            } => uvs_core::delay::StartLimits {
                move_ticks,
                max_ticks,
            },
            InitSection::Guess { max_ticks, .. } => uvs_core::delay::StartLimits {
                max_ticks,
                ..Default::default()
            },
        }
    }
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
    /// The `tracking` method's parts and noise (defaults: every part on).
    #[serde(default)]
    pub tracking: TrackingConfig,
    /// Largest delay odometry is kept for, ticks.
    pub max_delay_ticks: usize,
    /// How frames are matched with the odometry of their capture: by their sequence number
    /// (default) or by an age estimated from the image motion and the odometry.
    #[serde(default, skip_serializing_if = "Alignment::is_sequence")]
    pub alignment: Alignment,
    /// The frame-age estimator (`alignment = "estimated"`).
    #[serde(default, skip_serializing_if = "AgeConfig::is_default")]
    pub age: AgeConfig,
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
/// `drop`. Jitter and drops are drawn from the run's seed. `changes` change the delay mid-run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LatencySection {
    /// Delay from capture to release, ms.
    pub delay_ms: f64,
    /// Half-width of the uniform jitter, ms (≤ `delay_ms`).
    pub jitter_ms: f64,
    /// Probability that a frame is lost, 0 ≤ drop < 1.
    pub drop: f64,
    /// The delay changes mid-run, in time order (real time's `run.delay_changes`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub changes: Vec<LatencyChange>,
}

impl Default for LatencySection {
    fn default() -> Self {
        Self {
            delay_ms: 40.0,
            jitter_ms: 0.0,
            drop: 0.0,
            changes: Vec::new(),
        }
    }
}

impl LatencySection {
    /// The longest delay of the run, ms: the first or a changed one.
    pub fn longest_delay_ms(&self) -> f64 {
        self.changes
            .iter()
            .map(|c| c.delay_ms)
            .fold(self.delay_ms, f64::max)
    }

    /// The latest a sample can be released after it was produced, ms: the longest delay and
    /// the jitter.
    pub fn worst_ms(&self) -> f64 {
        self.longest_delay_ms() + self.jitter_ms
    }
}

/// A change of a real-time delay mid-run (`pipeline.latency.changes`, or a link's): the
/// samples of the ticks from `at_s` on (a frame's tick is the robot's tick it shows) take
/// `delay_ms`. Samples keep their order: a shorter delay releases the samples it would
/// overtake with the first of its own, a longer one leaves a gap (a network camera that falls
/// behind).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatencyChange {
    /// When the new delay begins, s from the run's first tick.
    pub at_s: f64,
    /// The new delay, ms (the jitter and drops stay).
    pub delay_ms: f64,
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
    /// Real time: the `SCHED_FIFO` priority (1–99) each named service takes at start, by
    /// service name, e.g. `fifo_priority = { odometry = 40, camera = 40, estimator = 30 }`;
    /// services not named, and every service in lock-step, keep the normal scheduler. A
    /// priority the process may not take (no `CAP_SYS_NICE`, `RLIMIT_RTPRIO` below it) is
    /// warned about and the service runs on at normal priority. On a 2-core VM beside two busy
    /// loops, 1 kHz runs skipped robot ticks in 6 of 18 seeds at normal priority, in none with
    /// the priorities of `paper-ring-realtime.toml` (README, "Rates").
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub fifo_priority: std::collections::BTreeMap<String, u8>,
    /// Real time: how long each subscriber's frame queue holds frames, ms (default 250; at
    /// least 4 frames): how long a stall of a consumer (a stage, the probe) the pipeline rides
    /// out without losing a frame. The camera itself never works off a backlog: behind its
    /// clock, it skips to the present exposure (the skipped ones are gaps). Each frame topic
    /// reserves shared memory for about 2 × `frame_queue_ms` / `camera_period_ms` frames; only
    /// what a stall fills is touched.
    pub frame_queue_ms: f64,
    /// What to do when a service exits before the batch is over: `never` (default: the run
    /// ends, `failed`), `on-failure` or `always`. A restarted service rejoins the running run
    /// at its current tick (real time) or has the run start again from tick 0 (lock-step: the
    /// replay is the very run, checked so against the ticks recorded before).
    pub restart: RestartPolicy,
    /// Per-service overrides of `restart`, by service name, e.g.
    /// `service_restart = { camera = "always", controller = "never" }`.
    pub service_restart: std::collections::BTreeMap<String, RestartPolicy>,
    /// The most restarts of one service over a whole `uvs run` (default 3).
    pub max_restarts: u32,
    /// A service's first restart is at once; the wait before its second, ms, which doubles
    /// with each further restart of the same service, up to 2 s (default 20).
    pub restart_backoff_ms: f64,
    /// A run in which no tick completes for this long ends with status `failed` and the reason
    /// (what it recorded is written), ms (default 10000).
    pub stall_ms: f64,
    /// Real time: the controller never turns an estimate for a tick that began longer ago than
    /// this into a command, ms (default 100).
    pub estimate_max_age_ms: f64,
    /// After a restart or a gap in the estimates, the controller's first commands are scaled
    /// by 1/n, 2/n, …, 1 over this many ticks, so that the robot does not jump at an error that
    /// grew while the loop was open (default 3; 0: off).
    pub restart_ramp_ticks: u32,
    /// Which host of `[hosts]` each service runs on, by service name, e.g.
    /// `hosts = { supervisor = "main", camera = "cam" }`. The supervisor's host (the key
    /// `supervisor`, required with any other) runs every service not named. Empty (default):
    /// the whole pipeline on one host.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub hosts: std::collections::BTreeMap<String, String>,
}

/// `[hosts.NAME]`: one host a pipeline spans; its bridge links its iceoryx2 bus to the other
/// hosts' over Zenoh (peer mode, explicit endpoints).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSection {
    /// Where this host's bridge listens for the others: a Zenoh endpoint `tcp/ADDRESS:PORT`,
    /// e.g. `tcp/10.0.0.2:7447` (the other bridges connect to it).
    pub endpoint: String,
    /// Zenoh's multicast scouting (default false: the bridges know each other by their
    /// endpoints alone, and find nothing else on the network).
    #[serde(default)]
    pub scouting: bool,
    /// How the frames this host sends cross: `raw` (default) or `jpeg` (encoded here, decoded
    /// on the receiving host, straight into its frame buffer).
    #[serde(default)]
    pub frames: FrameCodec,
    /// `frames = "jpeg"`: the quality, 1–100 (default 90: from 90 up the encoder keeps every
    /// colour sample, and the markers' centroids stay within 0.05 px).
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: u8,
}

fn default_jpeg_quality() -> u8 {
    90
}

/// How frames cross the link between hosts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameCodec {
    /// As they are.
    #[default]
    Raw,
    /// As JPEG.
    Jpeg,
}

impl PipelineSection {
    /// The restart policy of the service named `name` (its override, or `restart`).
    pub fn restart_policy(&self, name: &str) -> RestartPolicy {
        self.service_restart
            .get(name)
            .copied()
            .unwrap_or(self.restart)
    }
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
            fifo_priority: Default::default(),
            frame_queue_ms: 250.0,
            restart: RestartPolicy::Never,
            service_restart: Default::default(),
            max_restarts: 3,
            restart_backoff_ms: 20.0,
            stall_ms: 10_000.0,
            estimate_max_age_ms: 100.0,
            restart_ramp_ticks: 3,
            hosts: Default::default(),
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
    /// `[hosts]` (optional): the hosts a pipeline spans, by name (`pipeline.hosts` places the
    /// services on them).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub hosts: std::collections::BTreeMap<String, HostSection>,
}
