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

use crate::lockstep::{FrameDelay, RunRecord, StepInputs, record_step};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use uvs_bus::{Bus, Flow, Publisher, Subscriber, WaitMode, serve};
use uvs_config::{Link, Scenario};
use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_core::metrics::summarize;
use uvs_msg::{
    CONTROL_GO, CONTROL_START, CommandMsg, Control, EstimateMsg, Features, NO_TICK, Ready,
    Recorded, StageId, Truth, topic,
};

/// A pipeline failure that is the user's to fix (exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Bad input: a prefix in use, an invalid prefix.
    #[error("{0}")]
    Usage(String),
}

/// Lock-step: ticks the pipeline may run ahead of the recorder (its queues hold 64).
pub const RECORDER_WINDOW: u64 = 4;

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

/// The service processes of a run (stopped when dropped).
pub(crate) struct Children {
    procs: Vec<(String, Child)>,
}

impl Children {
    /// The first child that has exited, with its status.
    pub(crate) fn exited(&mut self) -> Option<String> {
        for (name, child) in &mut self.procs {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(format!(
                    "service {name} (pid {}) exited: {status}",
                    child.id()
                ));
            }
        }
        None
    }

    /// SIGTERM to every child, then SIGKILL to those still alive after `grace`.
    fn stop(&mut self, grace: Duration) {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        for (_, child) in &mut self.procs {
            if let Ok(None) = child.try_wait() {
                let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
            }
        }
        let deadline = Instant::now() + grace;
        for (name, child) in &mut self.procs {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        tracing::warn!(service = %name, "did not stop on SIGTERM; killing");
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                }
            }
        }
    }

    /// Waits up to `grace` for every child to exit by itself, then stops the rest.
    pub(crate) fn join(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if self
                .procs
                .iter_mut()
                .all(|(_, c)| matches!(c.try_wait(), Ok(Some(_))))
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.stop(grace);
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(2));
    }
}

struct Ports {
    control: Publisher<Control>,
    recorded: Publisher<Recorded>,
    ready: Subscriber<Ready>,
    truth: Subscriber<Truth>,
    features: Subscriber<Features>,
    estimate: Subscriber<EstimateMsg>,
    command: Subscriber<CommandMsg>,
}

/// The supervisor's view of one tick.
#[derive(Default, Clone, Copy)]
struct Partial {
    truth: Option<Truth>,
    features: Option<Features>,
    estimate: Option<EstimateMsg>,
    command: Option<CommandMsg>,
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
            let probe = ProbeChild(spawn_probe(launch, json)?);
            wait_probe(&ports, launch.ready_timeout);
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
            let mut rows = Vec::with_capacity(ticks.len());
            let mut errors = Vec::with_capacity(ticks.len());
            let mut frames = Vec::new();
            let mut last_seq = None;
            for (k, p) in ticks.iter().enumerate() {
                let (Some(t), Some(e), Some(c)) = (p.truth, p.estimate, p.command) else {
                    bail!("run {run}: tick {k} incomplete");
                };
                // Lock-step: the features of tick k. Real time: the frame the estimator took at
                // tick k, if it took a new one (features are filed under their frame's tick).
                let features = if scenario.realtime() {
                    let seq = e.header.frame().filter(|&s| Some(s) != last_seq);
                    last_seq = e.header.frame();
                    seq.and_then(|s| ticks.get(s as usize))
                        .and_then(|p| p.features)
                } else {
                    match p.features {
                        Some(f) => Some(f),
                        None => bail!("run {run}: tick {k} incomplete"),
                    }
                };
                let delivered = features.and_then(|f| f.to_frame());
                if let (Some(seq), Some(hop)) = (
                    delivered.as_ref().map(|d| d.seq),
                    e.header
                        .hops()
                        .iter()
                        .find(|h| h.stage == StageId::Estimator as u32),
                ) {
                    frames.push(FrameDelay {
                        lag_ticks: (k as u64).saturating_sub(seq),
                        age_ns: hop.recv_ns.saturating_sub(e.header.capture_ns),
                    });
                }
                let estimate = e.unpack();
                let (err, row) = record_step(
                    &camera,
                    StepInputs {
                        seed,
                        method,
                        tick: k as u64,
                        robot: Vec2::from(t.robot),
                        target: Vec2::from(t.target),
                        delivered: delivered.as_ref(),
                        estimate: &estimate,
                        command: Vec2::from(c.dp),
                    },
                );
                errors.push(err);
                rows.push(row);
            }
            let summary = summarize(&errors, &scenario.metrics);
            let end_to_end_ns = ticks
                .iter()
                .filter_map(|p| p.command)
                .filter_map(|c| uvs_probe::end_to_end(&c.header))
                .collect();
            records.push(RunRecord {
                frames,
                end_to_end_ns,
                method,
                seed,
                rows,
                errors,
                summary,
            });
            run += 1;
        }
    }
    ports.control.send(Control::exit(run))?;
    children.join(Duration::from_secs(3));
    Ok(records)
}

/// Waits until the probe says it has tapped the topics (or `timeout`: the run goes on without).
fn wait_probe(ports: &Ports, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        while let Ok(Some(r)) = ports.ready.receive() {
            if r.stage == StageId::Probe as u32 {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    tracing::warn!("the probe did not attach in {timeout:?}; running without waiting for it");
}

/// The probe started with a run; stopped when dropped.
struct ProbeChild(Child);

impl Drop for ProbeChild {
    fn drop(&mut self) {
        stop_probe(&mut self.0);
    }
}

/// Starts `uvs probe` on the run's prefix; it is no part of the pipeline (its exit is no
/// failure), so it is not one of the children that are watched.
fn spawn_probe(launch: &Launch, json: &Path) -> Result<Child> {
    let mut cmd = match &launch.services {
        ServiceExe::SelfExe(exe) => {
            let mut c = Command::new(exe);
            c.arg("probe");
            c
        }
        ServiceExe::Binaries(dir) => Command::new(dir.join("uvs-probe")),
    };
    let child = cmd
        .args(["--prefix", &launch.prefix, "--quiet", "--json"])
        .arg(json)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .process_group(0)
        .spawn()
        .context("cannot start the probe")?;
    println!("started {:<10} pid {}", "probe", child.id());
    Ok(child)
}

/// SIGINT to the probe (it then writes its JSON), SIGKILL if it has not exited after 2 s.
fn stop_probe(probe: &mut Child) {
    use nix::sys::signal::{Signal, kill};
    let _ = kill(
        nix::unistd::Pid::from_raw(probe.id() as i32),
        Signal::SIGINT,
    );
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = probe.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = probe.kill();
    let _ = probe.wait();
}

/// Starts the services of `specs` under the launch's prefix.
pub(crate) fn spawn(launch: &Launch, specs: &[ServiceSpec]) -> Result<Children> {
    let mut children = Children { procs: Vec::new() };
    for spec in specs {
        // A latency stage on a link is the latency binary with --link.
        let name = if spec.link.is_some() {
            "latency"
        } else {
            spec.name.as_str()
        };
        let mut cmd = match &launch.services {
            ServiceExe::SelfExe(exe) => {
                let mut c = Command::new(exe);
                c.args(["service", name]);
                c
            }
            ServiceExe::Binaries(dir) => {
                let exe = dir.join(format!("uvs-{name}"));
                if !exe.exists() {
                    return Err(PipelineError::Usage(format!(
                        "service binary {} not found: build the workspace first (cargo build --release --workspace)",
                        exe.display()
                    ))
                    .into());
                }
                Command::new(exe)
            }
        };
        cmd.arg("--config")
            .arg(&launch.config)
            .arg("--prefix")
            .arg(&launch.prefix)
            .stdin(Stdio::null())
            .process_group(0);
        for o in &launch.overrides {
            cmd.arg("--set").arg(o);
        }
        if let Some(link) = spec.link {
            cmd.args(["--link", link.name()]);
        }
        let name = &spec.name;
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start service {name}"))?;
        println!("started {name:<10} pid {}", child.id());
        children.procs.push((name.to_owned(), child));
    }
    Ok(children)
}

/// Waits until every service of `specs` says it is ready for `run` (fails if one exits or
/// `timeout` passes).
pub(crate) fn wait_ready(
    ready_port: &Subscriber<Ready>,
    children: &mut Children,
    specs: &[ServiceSpec],
    run: u64,
    timeout: Duration,
) -> Result<()> {
    let deadline = Instant::now() + timeout;
    let mut ready: BTreeMap<(u32, u32), bool> = specs
        .iter()
        .map(|s| ((s.stage as u32, s.instance), false))
        .collect();
    let mut failure = None;
    serve::<anyhow::Error>(
        &[ready_port.listener()],
        WaitMode::Block,
        Duration::from_millis(20),
        || {
            while let Some(r) = ready_port.receive()? {
                if r.run == run {
                    ready.insert((r.stage, r.instance), true);
                }
            }
            if ready.values().all(|&v| v) {
                return Ok(Flow::Stop);
            }
            if let Some(e) = children.exited() {
                failure = Some(e);
                return Ok(Flow::Stop);
            }
            if Instant::now() > deadline {
                let missing: Vec<&str> = specs
                    .iter()
                    .filter(|s| !ready[&(s.stage as u32, s.instance)])
                    .map(|s| s.name.as_str())
                    .collect();
                failure = Some(format!(
                    "services not ready after {timeout:?}: {}",
                    missing.join(", ")
                ));
                return Ok(Flow::Stop);
            }
            Ok(Flow::Continue)
        },
    )?;
    match failure {
        Some(f) => bail!(f),
        None => Ok(()),
    }
}

fn record_run(
    ports: &Ports,
    children: &mut Children,
    scenario: &Scenario,
    run: u64,
) -> Result<Vec<Partial>> {
    let steps = scenario.run.steps as usize;
    let realtime = scenario.realtime();
    let mut ticks = vec![Partial::default(); steps];
    let mut complete = 0usize;
    let mut failure = None;
    let stall = Duration::from_secs(10);
    let mut last_progress = Instant::now();
    // Lock-step: woken by every sample. Real time: nothing waits for the recorder, so it wakes
    // on a timer and drains its queues (64 samples deep) a few times a second.
    let (listeners, interval) = if realtime {
        let period = uvs_service::millis(scenario.pipeline.period_ms);
        (
            vec![],
            (period * 16).clamp(Duration::from_millis(1), Duration::from_millis(200)),
        )
    } else {
        (
            vec![
                ports.truth.listener(),
                ports.features.listener(),
                ports.estimate.listener(),
                ports.command.listener(),
            ],
            Duration::from_millis(100),
        )
    };
    let stopped = serve::<anyhow::Error>(&listeners, WaitMode::Block, interval, || {
        macro_rules! drain {
            ($sub:expr, $field:ident) => {
                while let Some(s) = $sub.receive()? {
                    let k = s.header.tick as usize;
                    if s.run == run && k < steps {
                        ticks[k].$field = Some(s);
                    }
                }
            };
        }
        drain!(ports.truth, truth);
        drain!(ports.features, features);
        drain!(ports.estimate, estimate);
        drain!(ports.command, command);
        let before = complete;
        while complete < steps && {
            let p = &ticks[complete];
            p.truth.is_some()
                && (realtime || p.features.is_some())
                && p.estimate.is_some()
                && p.command.is_some()
        } {
            complete += 1;
            last_progress = Instant::now();
        }
        if complete > before && !realtime {
            // Lock-step flow control: the odometry may run RECORDER_WINDOW ticks ahead.
            ports.recorded.send(Recorded {
                run,
                upto: complete as u64 - 1,
                window: RECORDER_WINDOW,
            })?;
        }
        if complete < steps && last_progress.elapsed() > stall {
            let p = &ticks[complete];
            failure = Some(format!(
                "run {run} stalled at tick {complete} for {stall:?}: truth {}, features {}, estimate {}, command {}",
                p.truth.is_some(),
                p.features.is_some(),
                p.estimate.is_some(),
                p.command.is_some()
            ));
            return Ok(Flow::Stop);
        }
        if complete == steps {
            return Ok(Flow::Stop);
        }
        if let Some(e) = children.exited() {
            failure = Some(e);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    })?;
    if stopped == uvs_bus::Stopped::Signal {
        bail!("interrupted");
    }
    if let Some(f) = failure {
        bail!(f);
    }
    Ok(ticks)
}

/// The running `uvs` executable and its directory (where cargo puts the service binaries too).
pub fn current_exe() -> Result<(PathBuf, PathBuf)> {
    let exe = std::env::current_exe().context("cannot find the uvs executable")?;
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((exe, dir))
}
