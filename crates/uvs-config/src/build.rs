//! What a validated scenario gives the stages: the camera model, the estimator and compensator
//! settings, the plant's start and noise, the target path, and the sizes the real-time pipeline
//! derives from its periods and delays. The in-process runner and the service binaries build
//! their stages through these, so both build them the same way.

use crate::error::range;
use crate::{ConfigError, InitSection, LatencySection, Link, PipelineMode, Scenario};
use uvs_core::Vec2;
use uvs_core::camera::{Camera, Distortion, Intrinsics, Pose};
use uvs_core::delay::{Compensation, CompensatorConfig, InitialJacobian, Method};
use uvs_core::estimator::EstimatorSpec;
use uvs_core::image::FrameGeometry;
use uvs_core::nalgebra::Matrix2;
use uvs_sim::path::TargetPath;

/// The stage services of every pipeline, in start order.
pub const STAGE_SERVICES: [&str; 6] = [
    "odometry",
    "camera",
    "latency",
    "features",
    "estimator",
    "controller",
];

/// What a run's errors can be measured against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Measures {
    /// The robot's and the target's true positions reach the recorder (a simulated plant, or
    /// a robot's ground-truth topic). Without: the robot's is its odometry and the target's
    /// the config's path, and neither is the truth.
    pub truth: bool,
    /// The frames are the config's own camera's (rendered): its projection and Jacobian are
    /// the camera's truth.
    pub camera_known: bool,
}

impl Scenario {
    /// Real time: the most ticks a frame can be behind the robot when it is used (delay and
    /// jitter, one camera period of exposure phase, one tick of waiting for the next estimate).
    pub fn realtime_delay_ticks(&self) -> usize {
        let p = &self.pipeline;
        let link = |l: Link| p.links.get(&l).map_or(0.0, LatencySection::worst_ms);
        let worst_ms = p.latency.worst_ms() + p.camera_period_ms + link(Link::Features);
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
            (l.worst_ms() / period).ceil() as usize + 1
        });
        links.fold(self.frames_in_flight(), usize::max)
    }

    /// Frames in flight in the latency stage at once (sizes its shared memory): lock-step h,
    /// real time the frames captured within the longest delay.
    pub fn frames_in_flight(&self) -> usize {
        match self.pipeline.mode {
            PipelineMode::Lockstep => self.max_delay(),
            PipelineMode::Realtime => {
                let p = &self.pipeline;
                (p.latency.worst_ms() / p.camera_period_ms).ceil() as usize + 1
            }
        }
    }

    /// The names of the pipeline's service processes, in start order: the six stages, then a
    /// `latency-LINK` for each of `pipeline.links` (what `pipeline.service_restart` and
    /// `uvs run --fault` name).
    pub fn service_names(&self) -> Vec<String> {
        STAGE_SERVICES
            .iter()
            .map(|s| (*s).to_owned())
            .chain(
                self.pipeline
                    .links
                    .keys()
                    .map(|l| format!("latency-{}", l.name())),
            )
            .collect()
    }

    /// The host the service `name` runs on (`None`: the pipeline runs on one host). Services
    /// not placed by `pipeline.hosts` run on the supervisor's host.
    pub fn host_of(&self, name: &str) -> Option<&str> {
        let placed = &self.pipeline.hosts;
        placed
            .get(name)
            .or_else(|| placed.get(crate::SUPERVISOR))
            .map(String::as_str)
    }

    /// True in real-time mode.
    pub fn realtime(&self) -> bool {
        self.pipeline.mode == PipelineMode::Realtime
    }

    /// What a run's errors can be measured against.
    pub fn measures(&self) -> Measures {
        let truth = match &self.robot.plant {
            uvs_sim::plant::PlantSpec::Ros2(link) => link.truth.is_some(),
            _ => true,
        };
        Measures {
            truth,
            camera_known: matches!(self.camera.source, crate::CameraSource::Render),
        }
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

    /// The delay h in ticks (validated ≥ 0): the run's first (see `run.delay_changes`).
    pub fn delay(&self) -> usize {
        self.run.delay_ticks.max(0) as usize
    }

    /// The lock-step delay's changes mid-run, as (first tick, delay) in tick order.
    pub fn delay_changes(&self) -> Vec<(u64, usize)> {
        self.run
            .delay_changes
            .iter()
            .map(|c| (c.tick, c.delay_ticks))
            .collect()
    }

    /// A real-time delay's changes mid-run, as (first tick, delay ms) in tick order: `at_s`
    /// on the robot's tick clock (`pipeline.period_ms`), rounded to the nearest tick (validated
    /// in time order).
    pub fn latency_changes(&self, latency: &LatencySection) -> Vec<(u64, f64)> {
        latency
            .changes
            .iter()
            .map(|c| {
                let tick = (c.at_s * 1000.0 / self.pipeline.period_ms).round();
                (tick.max(0.0) as u64, c.delay_ms)
            })
            .collect()
    }

    /// The longest lock-step delay of the run, ticks.
    pub fn max_delay(&self) -> usize {
        self.run
            .delay_changes
            .iter()
            .map(|c| c.delay_ticks)
            .fold(self.delay(), usize::max)
    }

    /// The compensator configuration for `method`.
    pub fn compensator(&self, method: Method) -> Result<CompensatorConfig<2, 2>, ConfigError> {
        let e = &self.estimator;
        let init = match e.init {
            InitSection::Guess { jacobian: g, .. } => {
                InitialJacobian::Guess(Matrix2::new(g[0][0], g[0][1], g[1][0], g[1][1]))
            }
            InitSection::Explore { step_mm, .. } => {
                InitialJacobian::Explore(Matrix2::identity() * step_mm)
            }
        };
        Ok(CompensatorConfig {
            method,
            compensation: method.compensation(),
            estimator: self.estimator_spec()?,
            fit: self.compensation.fit,
            target: self.compensation.target,
            tracking: self.compensation.tracking,
            init,
            start: e.init.start_limits(),
            min_step_mm: e.min_step_mm,
            accumulate: e.accumulate,
            max_delay_ticks: self.compensation.max_delay_ticks,
            alignment: self.compensation.alignment,
            age: self.compensation.age,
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
