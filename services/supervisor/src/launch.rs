//! What a pipeline is launched from: its services (the six stages and a latency stage per link),
//! the executables they run as, the run's prefix, config and overrides, and the user's errors.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;
use uvs_config::{Link, Scenario};
use uvs_msg::StageId;

/// A pipeline failure that is the user's to fix (exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Bad input: a prefix in use, an invalid prefix.
    #[error("{0}")]
    Usage(String),
}

/// The services of a pipeline, in start order.
pub const SERVICES: [(&str, StageId); 6] = [
    ("odometry", StageId::Odometry),
    ("camera", StageId::Camera),
    ("latency", StageId::Latency),
    ("features", StageId::Features),
    ("estimator", StageId::Estimator),
    ("controller", StageId::Controller),
];

/// One service process of a pipeline.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceSpec {
    /// Its name: the stage's, or `latency-LINK` for a latency stage on a link.
    pub name: String,
    /// Its stage.
    pub stage: StageId,
    /// 0, or the link's code for a latency stage on a link.
    pub instance: u32,
    /// The link it delays (a further latency stage).
    pub link: Option<Link>,
}

/// The services `scenario` runs, in start order: the six stages, then a latency stage for each
/// of `pipeline.links`.
pub fn services(scenario: &Scenario) -> Vec<ServiceSpec> {
    let mut v: Vec<ServiceSpec> = SERVICES
        .iter()
        .map(|&(name, stage)| ServiceSpec {
            name: name.to_owned(),
            stage,
            instance: 0,
            link: None,
        })
        .collect();
    v.extend(scenario.pipeline.links.keys().map(|&link| ServiceSpec {
        name: format!("latency-{}", link.name()),
        stage: StageId::Latency,
        instance: link.code(),
        link: Some(link),
    }));
    v
}

/// Which executables the services run as.
#[derive(Debug, Clone)]
pub enum ServiceExe {
    /// `uvs service NAME` of this very executable: always the same build as the supervisor.
    SelfExe(PathBuf),
    /// The standalone binaries `uvs-NAME` in this directory.
    Binaries(PathBuf),
}

/// How to launch a pipeline.
#[derive(Debug, Clone)]
pub struct Launch {
    /// The config file the services read.
    pub config: PathBuf,
    /// The overrides given to `uvs run`, passed on to every service.
    pub overrides: Vec<String>,
    /// The run prefix.
    pub prefix: String,
    /// How to start the services.
    pub services: ServiceExe,
    /// How long a service may take to become ready.
    pub ready_timeout: Duration,
    /// Start the latency probe with the run, writing its figures here as JSON.
    pub probe: Option<PathBuf>,
}

/// The running `uvs` executable and its directory (where cargo puts the service binaries too).
pub fn current_exe() -> Result<(PathBuf, PathBuf)> {
    let exe = std::env::current_exe().context("cannot find the uvs executable")?;
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((exe, dir))
}
