//! `uvs run`: the scenario as a multi-process pipeline over iceoryx2.
//!
//! The supervisor creates the run's prefix (cleaning what a crashed earlier run with the same
//! prefix left), opens its own ports (run control, ready, and the recorder's subscribers), spawns
//! each service as a child in its own process group (each dies with the supervisor through
//! `PR_SET_PDEATHSIG`), waits until every service is ready, and then, for each (method, seed),
//! starts a run, waits for every service to be ready for it, says `GO`, and records every tick
//! from the samples that actually crossed the bus. A child that exits stops everything with a
//! message naming it and its status. At the end it sends `EXIT`, waits for the children
//! (SIGTERM, then SIGKILL after a timeout) and removes the prefix's files.

pub mod children;
pub mod recorder;

pub use children::{Children, spawn, wait_ready};
pub use recorder::RECORDER_WINDOW;

use anyhow::{Context, Result};
use recorder::{Ports, record_run, to_record};
use std::path::{Path, PathBuf};
use std::time::Duration;
use uvs_bus::Bus;
use uvs_config::{Link, Scenario};
use uvs_core::delay::Method;
use uvs_msg::{
    CONTROL_GO, CONTROL_START, CommandMsg, Control, EstimateMsg, Features, NO_TICK, Ready,
    Recorded, StageId, Truth, topic,
};
use uvs_report::RunRecord;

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

/// Runs every (method, seed) of `scenario` through the pipeline; prints the processes it starts.
pub fn run_pipeline(
    scenario: &Scenario,
    methods: &[Method],
    launch: &Launch,
) -> Result<Vec<RunRecord>> {
    uvs_bus::check_prefix(&launch.prefix).map_err(|e| PipelineError::Usage(e.to_string()))?;
    let live = uvs_bus::live_nodes(&launch.prefix)?;
    if let Some((name, pid)) = live.first() {
        return Err(PipelineError::Usage(format!(
            "run prefix {:?} is in use: a live process (pid {pid}) is its {name}",
            launch.prefix
        ))
        .into());
    }
    let removed = uvs_bus::remove_run_files(&launch.prefix).unwrap_or(0);
    if removed > 0 {
        tracing::info!(removed, prefix = %launch.prefix, "removed files an earlier run left");
    }
    let result = supervise(scenario, methods, launch);
    // Whatever happened, nothing of this run stays behind.
    let _ = uvs_bus::remove_run_files(&launch.prefix);
    result
}

fn supervise(scenario: &Scenario, methods: &[Method], launch: &Launch) -> Result<Vec<RunRecord>> {
    let bus = Bus::open(&launch.prefix, "supervisor")?;
    bus.cleanup_dead_nodes();
    let qos = uvs_service::control_qos();
    let data = uvs_service::data_qos(scenario);
    let ports = Ports {
        control: bus.publisher::<Control>(topic::CONTROL, &qos)?,
        recorded: bus.publisher::<Recorded>(topic::RECORDED, &qos)?,
        ready: bus.subscriber::<Ready>(topic::READY, &qos)?,
        truth: bus.subscriber::<Truth>(topic::TRUTH, &data)?,
        features: bus.subscriber::<Features>(topic::FEATURES, &data)?,
        estimate: bus.subscriber::<EstimateMsg>(topic::ESTIMATE, &data)?,
        command: bus.subscriber::<CommandMsg>(topic::COMMAND, &data)?,
    };
    let specs = services(scenario);
    let mut children = spawn(launch, &specs)?;
    wait_ready(
        &ports.ready,
        &mut children,
        &specs,
        u64::MAX,
        launch.ready_timeout,
    )?;
    // Stopped (SIGINT: it writes its JSON) when this returns, however it returns.
    let _probe = match &launch.probe {
        Some(json) => {
            let probe = children::ProbeChild::spawn(launch, json)?;
            children::wait_probe(&ports.ready, launch.ready_timeout);
            Some(probe)
        }
        None => None,
    };
    let camera = scenario.camera_model()?;
    let mut records = Vec::new();
    let mut run = 0u64;
    for &method in methods {
        for i in 0..scenario.run.seeds {
            let seed = scenario.run.seed + i;
            let method_index = Method::ALL.iter().position(|&m| m == method).unwrap_or(0) as u32;
            ports.control.send(Control {
                command: CONTROL_START,
                method: method_index,
                run,
                seed,
            })?;
            wait_ready(
                &ports.ready,
                &mut children,
                &specs,
                run,
                launch.ready_timeout,
            )?;
            if !scenario.realtime() {
                ports.recorded.send(Recorded {
                    run,
                    upto: NO_TICK,
                    window: RECORDER_WINDOW,
                })?;
            }
            ports.control.send(Control {
                command: CONTROL_GO,
                method: method_index,
                run,
                seed,
            })?;
            let ticks = record_run(&ports, &mut children, scenario, run)?;
            records.push(to_record(&ticks, scenario, &camera, run, method, seed)?);
            run += 1;
        }
    }
    ports.control.send(Control::exit(run))?;
    children.join(Duration::from_secs(3));
    Ok(records)
}

/// The running `uvs` executable and its directory (where cargo puts the service binaries too).
pub fn current_exe() -> Result<(PathBuf, PathBuf)> {
    let exe = std::env::current_exe().context("cannot find the uvs executable")?;
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((exe, dir))
}
