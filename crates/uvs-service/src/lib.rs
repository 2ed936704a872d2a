//! What every service binary shares, so each `main` stays a thin host of its stage.
//!
//! * [`ServiceArgs`]: `--config FILE --prefix P [--wait block|spin]`;
//! * [`start`]: logging, the config (a bad or missing one exits with one line and status 2),
//!   the bus node, and the run protocol's ports;
//! * [`Protocol`]: the run protocol with the supervisor: a service announces `Ready` once its
//!   ports are up, and again for each run after a `START` (when it has rebuilt its stage for the
//!   run's method and seed); the supervisor sends `GO` when all are ready and `EXIT` at the end.

pub mod observer;
pub mod resume;
pub mod routes;

pub use resume::{Resume, RobotState};

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
pub use uvs_bus::Flow;
use uvs_bus::{Bus, Publisher, Qos, Subscriber, WaitMode};
use uvs_config::{Link, Scenario};
use uvs_core::delay::Method;
use uvs_msg::{Control, Ready, StageId, topic};

/// The command line every service takes.
#[derive(Debug, Clone, Args)]
pub struct ServiceArgs {
    /// The pipeline config (each service reads its own sections).
    #[arg(long)]
    pub config: PathBuf,
    /// The run prefix (isolates this run's shared memory from every other).
    #[arg(long)]
    pub prefix: String,
    /// `block` on events or `spin` (for latency measurements); default: the config's
    /// `pipeline.wait`.
    #[arg(long)]
    pub wait: Option<String>,
    /// A config override, as for `uvs sim` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Latency stage only: the link it delays (features, odometry, estimate, command; default:
    /// the camera edge).
    #[arg(long)]
    pub link: Option<String>,
    /// Rejoin a running run from this resume file (written by the supervisor when it restarts
    /// the service).
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
}

/// A user error: printed as one line, exit status 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// A service's wait loop was ended by SIGINT or SIGTERM rather than by the supervisor's `EXIT`:
/// the service exits with status 143 (128 + SIGTERM), so that the supervisor can tell it from a
/// clean end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped by a signal")]
pub struct Interrupted;

/// The exit status of a service stopped by a signal.
pub const INTERRUPTED_STATUS: u8 = 143;

/// A started service: its config, bus node and protocol ports.
pub struct Service {
    /// The scenario.
    pub scenario: Scenario,
    /// The run protocol.
    pub protocol: Protocol,
    /// How to wait.
    pub wait: WaitMode,
    /// The run this (restarted) service rejoins, and its state.
    pub resume: Option<Resume>,
    /// The node (the last field: it drops after the protocol's ports).
    pub bus: Bus,
}

/// The odometry stage's ports: what the odometry service and a replay's stand-in for it
/// publish and take.
pub struct OdometryPorts {
    /// Ground truth (`uvs/truth`).
    pub truth: Publisher<uvs_msg::Truth>,
    /// The odometry (`uvs/odometry`).
    pub odometry: Publisher<uvs_msg::Odometry>,
    /// The controller's commands (through the command link's latency stage, if any).
    pub commands: Subscriber<uvs_msg::CommandMsg>,
    /// Lock-step: the supervisor's flow control.
    pub recorded: Subscriber<uvs_msg::Recorded>,
}

impl OdometryPorts {
    /// Opens the ports on the service's bus.
    pub fn open(svc: &Service) -> Result<Self> {
        let s = &svc.scenario;
        let qos = data_qos(s);
        Ok(Self {
            truth: svc.bus.publisher(topic::TRUTH, &qos)?,
            odometry: svc.bus.publisher(topic::ODOMETRY, &qos)?,
            commands: svc.bus.subscriber(input_topic(s, Link::Command), &qos)?,
            recorded: svc.bus.subscriber(topic::RECORDED, &control_qos())?,
        })
    }
}

/// What a camera publishes: a direct camera's projections (`uvs/observed`), or frames
/// (`uvs/frame`), as the config's `run.features` says.
pub struct CameraPorts {
    /// Projections (`features = "direct"`).
    pub observed: Option<Publisher<uvs_msg::Features>>,
    /// Frames of `frame_len` bytes (`features = "image"`).
    pub frames: Option<uvs_bus::FramePublisher>,
}

impl CameraPorts {
    /// Opens the port the config's features need.
    pub fn open(svc: &Service, frame_len: usize) -> Result<Self> {
        let s = &svc.scenario;
        Ok(match s.run.features {
            uvs_config::FeatureSource::Direct => Self {
                observed: Some(svc.bus.publisher(topic::OBSERVED, &data_qos(s))?),
                frames: None,
            },
            uvs_config::FeatureSource::Image => Self {
                observed: None,
                frames: Some(
                    svc.bus
                        .frame_publisher(topic::FRAME, frame_len, &frame_qos(s))?,
                ),
            },
        })
    }
}

/// Why a service's callback is called.
#[derive(Debug, Clone, Copy)]
pub enum Wake<'a> {
    /// A control event: `Start` (rebuild the stage; the service reports ready afterwards) or `Go`.
    Control(&'a RunEvent),
    /// An input may have arrived: drain the subscribers.
    Inputs,
}

/// The longest a blocked service sleeps without a wake-up (it then drains its inputs anyway).
pub const IDLE_WAKE: std::time::Duration = std::time::Duration::from_secs(1);

impl Service {
    /// The service's wait loop over the control topic and its `inputs`: control events and input
    /// wake-ups both go to `on`, which returns [`Flow::Continue`], or [`Flow::WakeIn`] to be
    /// called again after that long at the latest (a clocked stage's next tick); returns on
    /// `EXIT`, SIGINT/SIGTERM or an error.
    ///
    /// A restarted service ([`Service::resume`]) first sees the `Start` and `Go` of the run it
    /// rejoins, as if it had been there (its stage reads its state from the resume file on
    /// that `Start`), and then reports ready for the run.
    pub fn serve(
        &self,
        inputs: &[&uvs_bus::Wakeup],
        mut on: impl FnMut(Wake<'_>) -> Result<Flow>,
    ) -> Result<()> {
        if let Some(r) = &self.resume {
            let start = RunEvent::Start {
                run: r.run,
                method: r.method().context("resume: unknown method index")?,
                seed: r.seed,
            };
            on(Wake::Control(&start))?;
            self.protocol.ready(r.run)?;
            self.protocol.current.set(Some((r.run, true)));
            on(Wake::Control(&RunEvent::Go { run: r.run }))?;
        }
        let mut listeners = vec![self.protocol.control().listener()];
        listeners.extend_from_slice(inputs);
        let stopped = uvs_bus::serve::<anyhow::Error>(&listeners, self.wait, IDLE_WAKE, || {
            let mut stop = false;
            if self.protocol.poll(|event| {
                stop |= on(Wake::Control(event))? == Flow::Stop;
                Ok(())
            })? == Flow::Stop
                || stop
            {
                return Ok(Flow::Stop);
            }
            on(Wake::Inputs)
        })?;
        match stopped {
            uvs_bus::Stopped::Done => Ok(()),
            uvs_bus::Stopped::Signal => Err(Interrupted.into()),
        }
    }
}

/// A drift-free periodic clock for the real-time stages: tick i is due at `start + i × period`
/// (CLOCK_MONOTONIC ns). A late tick is taken at once; the schedule does not slip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ticker {
    start_ns: u64,
    period_ns: u64,
    next: u64,
}

impl Ticker {
    /// A clock whose tick 0 is due at `start_ns`.
    pub fn new(start_ns: u64, period: std::time::Duration) -> Self {
        Self {
            start_ns,
            period_ns: (period.as_nanos() as u64).max(1),
            next: 0,
        }
    }

    /// A clock whose tick 0 was due at `start_ns` and whose next tick is `next`: a restarted
    /// stage keeps its run's schedule.
    pub fn resume(start_ns: u64, period: std::time::Duration, next: u64) -> Self {
        Self {
            next,
            ..Self::new(start_ns, period)
        }
    }

    /// The index of the next tick.
    pub fn next(&self) -> u64 {
        self.next
    }

    /// When the next tick is due.
    pub fn due_ns(&self) -> u64 {
        self.start_ns + self.next * self.period_ns
    }

    /// If the next tick is due at `now_ns`, takes it and returns its index.
    pub fn take(&mut self, now_ns: u64) -> Option<u64> {
        (now_ns >= self.due_ns()).then(|| {
            self.next += 1;
            self.next - 1
        })
    }

    /// How long after `now_ns` the next tick is due (zero if it is late).
    pub fn wait(&self, now_ns: u64) -> std::time::Duration {
        std::time::Duration::from_nanos(self.due_ns().saturating_sub(now_ns))
    }

    /// Drops the oldest of the ticks due at `now_ns` so that at most `keep` (≥ 1) remain, and
    /// returns how many it dropped: a clocked stage that fell that far behind skips ticks
    /// instead of working off an ever longer backlog.
    pub fn drop_behind(&mut self, now_ns: u64, keep: u64) -> u64 {
        let Some(late) = now_ns.checked_sub(self.due_ns()) else {
            return 0;
        };
        let dropped = (late / self.period_ns + 1).saturating_sub(keep.max(1));
        self.next += dropped;
        dropped
    }

    /// [`Ticker::drop_behind`], but never past tick `last`: a clock that falls behind near the
    /// end of a run still takes the run's last tick (the one that ends it).
    pub fn drop_behind_within(&mut self, now_ns: u64, keep: u64, last: u64) -> u64 {
        let dropped = self.drop_behind(now_ns, keep);
        let past = self.next.saturating_sub(last).min(dropped);
        self.next -= past;
        dropped - past
    }
}

/// Real time: how far behind its clock the robot's clock may fall and still take every tick it
/// missed; further behind, it skips to the present. Whichever is longer of two periods and
/// [`MAX_BEHIND_MS`].
pub fn max_behind_ticks(period: std::time::Duration) -> u64 {
    let period_ms = period.as_secs_f64() * 1e3;
    ((MAX_BEHIND_MS / period_ms).ceil() as u64).max(2)
}

/// Real time: the longest the robot's clock works off ticks it missed, ms (a VM's usual
/// hiccup); see [`max_behind_ticks`].
pub const MAX_BEHIND_MS: f64 = 5.0;

/// Counts what a real-time stage skipped and says so at most once a second, so that a stage
/// that keeps falling behind at 1 kHz does not flood the log.
#[derive(Debug)]
pub struct SkipLog {
    what: &'static str,
    unlogged: u64,
    last: Option<std::time::Instant>,
}

impl SkipLog {
    /// A log of skipped `what` (e.g. "odometry: behind its clock, ticks skipped").
    pub fn new(what: &'static str) -> Self {
        Self {
            what,
            unlogged: 0,
            last: None,
        }
    }

    /// `n` more were skipped: a warning with the count since the last one, at most once a
    /// second.
    pub fn skipped(&mut self, n: u64) {
        self.unlogged += n;
        if self.unlogged > 0
            && self
                .last
                .is_none_or(|t| t.elapsed() >= std::time::Duration::from_secs(1))
        {
            tracing::warn!(skipped = self.unlogged, "{}", self.what);
            self.unlogged = 0;
            self.last = Some(std::time::Instant::now());
        }
    }
}

/// A duration in ms from the config, as a [`std::time::Duration`].
pub fn millis(ms: f64) -> std::time::Duration {
    std::time::Duration::from_secs_f64(ms.max(0.0) / 1000.0)
}

/// The log filter without `RUST_LOG`: uvs's warnings, and of Zenoh's (the bridge) only errors
/// (its warnings are about peers not up yet, which a bridge that starts first always sees), and
/// of ros2-client's only errors (it warns that ROS_DISTRO is not set: no ROS installed, as
/// meant).
pub const QUIET_LOGS: &str = "warn,zenoh=error,zenoh_transport=error,zenoh_link_tcp=error,zenoh_config=error,ros2_client=error";

/// Parses a binary's command line; a bad one is printed as one line (clap's message, without its
/// usage note and hint) and gives status 2, `--help` and `--version` status 0.
pub fn parse_args<C: clap::Parser>() -> Result<C, ExitCode> {
    C::try_parse().map_err(|e| {
        if !e.use_stderr() {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        eprintln!("{}", one_line(&e.to_string()));
        ExitCode::from(2)
    })
}

/// An error and its causes on one line, a cause left out where the message before already says
/// it (an error whose text includes its source's).
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !line.contains(&text) {
            if !line.is_empty() {
                line += ": ";
            }
            line += &text;
        }
    }
    line
}

/// The first paragraph of an error message, on one line.
fn one_line(message: &str) -> String {
    message
        .lines()
        .take_while(|l| !l.trim().is_empty())
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(" ")
}

/// Logging to stderr, filtered by `RUST_LOG` (default [`QUIET_LOGS`]); iceoryx2 logs errors
/// only, unless `IOX2_LOG_LEVEL` says otherwise ([`uvs_bus::quiet_iceoryx2`]).
pub fn init_logging() {
    uvs_bus::quiet_iceoryx2();
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(QUIET_LOGS)),
        )
        .with_writer(std::io::stderr)
        .try_init();
}

/// Pins the calling thread (and the threads it starts) to `cpus`, unless empty
/// (`pipeline.cpus`). Fails if none of them is one this process may run on.
pub fn pin_to(cpus: &[usize]) -> Result<(), String> {
    use nix::sched::{CpuSet, sched_setaffinity};
    if cpus.is_empty() {
        return Ok(());
    }
    let me = nix::unistd::Pid::from_raw(0);
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c)
            .map_err(|e| format!("pipeline.cpus: CPU {c}: {e}"))?;
    }
    sched_setaffinity(me, &set).map_err(|e| {
        format!(
            "pipeline.cpus {cpus:?}: cannot run there ({e}); this process may use {:?}",
            allowed_cpus()
        )
    })
}

/// The CPUs the calling thread may run on (empty if the kernel will not say).
pub fn allowed_cpus() -> Vec<usize> {
    use nix::sched::{CpuSet, sched_getaffinity};
    sched_getaffinity(nix::unistd::Pid::from_raw(0))
        .map(|a| {
            (0..CpuSet::count())
                .filter(|&c| a.is_set(c).unwrap_or(false))
                .collect()
        })
        .unwrap_or_default()
}

/// Has the calling thread (and the threads it starts afterwards, but no child process) scheduled
/// `SCHED_FIFO` at `priority` (1–99, `pipeline.fifo_priority`): it then runs whenever it is
/// ready, ahead of every normal thread. Fails without the privilege (`CAP_SYS_NICE`, or an
/// `RLIMIT_RTPRIO` of at least `priority`).
pub fn take_fifo_priority(priority: u8) -> Result<(), String> {
    use thread_priority::{
        Error, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let value = priority
        .try_into()
        .map_err(|e| format!("priority {priority}: {e}"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        other => other.to_string(),
    })
}

/// A real-time service's timer slack, ns: its timed waits may be this late by design.
pub const TIMER_SLACK_NS: std::ffi::c_ulong = 1;

/// Loads the config, pins the service to `pipeline.cpus` (if any), opens the node and the
/// protocol ports (and, in real time, sets the thread's timer slack to [`TIMER_SLACK_NS`]).
pub fn start(args: &ServiceArgs, stage: StageId, name: &str) -> Result<Service> {
    start_instance(args, stage, 0, name)
}

/// [`start`] for one of several services of a stage (a latency stage on a link).
pub fn start_instance(
    args: &ServiceArgs,
    stage: StageId,
    instance: u32,
    name: &str,
) -> Result<Service> {
    init_logging();
    die_with_parent(&args.prefix).with_context(|| name.to_owned())?;
    let scenario =
        Scenario::load(&args.config, &args.set).map_err(|e| UsageError(e.to_string()))?;
    pin_to(&scenario.pipeline.cpus).map_err(|e| UsageError(format!("{name}: {e}")))?;
    if scenario.realtime() {
        // Timed waits (a clock's next tick) wake on time: the kernel's default 50 µs timer slack
        // made them 90 µs late at the median on this machine, 40 µs without (`uvs bench wakeup`).
        let _ = nix::sys::prctl::set_timerslack(TIMER_SLACK_NS);
    }
    let wait = match args.wait.as_deref() {
        None => match scenario.pipeline.wait {
            uvs_config::WaitStrategy::Block => WaitMode::Block,
            uvs_config::WaitStrategy::Spin => WaitMode::Spin,
        },
        Some("block") => WaitMode::Block,
        Some("spin") => WaitMode::Spin,
        Some(other) => {
            return Err(UsageError(format!("--wait {other}: allowed block, spin")).into());
        }
    };
    if let Some(&priority) = scenario.pipeline.fifo_priority.get(name)
        && scenario.realtime()
    {
        // Not while spinning (the config refuses both; `--wait spin` overrides it): a spinning
        // SCHED_FIFO thread would starve every normal one on its core.
        if wait == WaitMode::Spin {
            tracing::warn!(
                "{name}: spins (--wait spin), so runs at normal priority, not SCHED_FIFO {priority}"
            );
        } else if let Err(e) = take_fifo_priority(priority) {
            tracing::warn!(
                "{name}: cannot take SCHED_FIFO priority {priority} ({e}; it needs CAP_SYS_NICE or an \
                 RLIMIT_RTPRIO of {priority}): runs at normal priority"
            );
        }
    }
    uvs_bus::check_prefix(&args.prefix).map_err(|e| UsageError(e.to_string()))?;
    let bus = match Bus::open(&args.prefix, name) {
        Ok(bus) => bus,
        Err(e @ uvs_bus::BusError::PrefixInUse { .. }) => {
            return Err(UsageError(e.to_string()).into());
        }
        Err(e) => return Err(anyhow::Error::new(e).context(format!("{name}: cannot open the bus"))),
    };
    let resume = match &args.resume {
        Some(path) => Some(Resume::read(path).map_err(|e| UsageError(format!("{name}: {e}")))?),
        None => None,
    };
    let protocol = Protocol::open(&bus, stage, instance)?;
    Ok(Service {
        scenario,
        bus,
        protocol,
        wait,
        resume,
    })
}

/// The run prefix this process serves ([`die_with_parent`]), for [`exit`].
static SERVED: std::sync::OnceLock<String> = std::sync::OnceLock::new();

/// Makes this process die with its parent (SIGTERM when the supervisor goes, so the wait loop
/// exits cleanly) and remembers the run prefix it serves: at [`exit`], with every port
/// dropped, the last process of the run removes what iceoryx2 leaves
/// ([`uvs_bus::close_if_last`]), also when the supervisor was killed first. Fails if the parent
/// is already gone.
pub fn die_with_parent(prefix: &str) -> Result<()> {
    let parent = nix::unistd::getppid();
    let _ = nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM);
    if nix::unistd::getppid() != parent {
        anyhow::bail!("the parent exited during start-up");
    }
    let _ = SERVED.set(prefix.to_owned());
    Ok(())
}

/// Runs a service's `main` body and maps its outcome to an exit status: 0, 2 for bad input
/// (one line on stderr), 1 otherwise. The last process of the run to end closes it
/// ([`die_with_parent`]).
pub fn exit(name: &str, result: Result<()>) -> ExitCode {
    if let Some(prefix) = SERVED.get() {
        uvs_bus::close_if_last(prefix);
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if e.downcast_ref::<Interrupted>().is_some() {
                tracing::info!("{name}: stopped by a signal");
                ExitCode::from(INTERRUPTED_STATUS)
            } else if let Some(u) = e.downcast_ref::<UsageError>() {
                eprintln!("{name}: error: {u}");
                ExitCode::from(2)
            } else {
                eprintln!("{name}: error: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

/// Queue sizes of the protocol topics.
pub fn control_qos() -> Qos {
    Qos {
        buffer: 16,
        borrowed: 2,
        history: 0,
        loans: 2,
        subscribers: 16,
        publishers: 16,
        overflow: false,
    }
}

/// Queue sizes of the clock-offset topic: the newest estimates only, never a publisher that
/// waits (a bridge must not stall on a reader that drains once a run).
pub fn clock_qos() -> Qos {
    Qos {
        buffer: 8,
        borrowed: 1,
        history: 1,
        loans: 2,
        subscribers: 4,
        publishers: 4,
        overflow: true,
    }
}

/// Queue sizes of the MCAP recorder's progress (`uvs/recorder_progress`): only the newest
/// matters, and the recorder must never wait on a supervisor that drains it once a tick.
pub fn progress_qos() -> Qos {
    Qos {
        buffer: 4,
        borrowed: 1,
        history: 0,
        loans: 2,
        subscribers: 2,
        publishers: 2,
        overflow: true,
    }
}

/// The run protocol's ports of one service.
pub struct Protocol {
    stage: StageId,
    instance: u32,
    control: Subscriber<Control>,
    ready: Publisher<Ready>,
    /// The run last started, and whether it has had its `GO`: a `START` sent again (over a
    /// network the supervisor repeats it until every service answers) only says ready again,
    /// and a repeated `GO` is ignored.
    current: std::cell::Cell<Option<(u64, bool)>>,
}

/// What a control message asks of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEvent {
    /// Rebuild the stage for this run, then call [`Protocol::ready`].
    Start {
        /// The run index.
        run: u64,
        /// The method.
        method: Method,
        /// The seed.
        seed: u64,
    },
    /// All services are ready for the run: begin (the odometry publishes tick 0).
    Go {
        /// The run index.
        run: u64,
    },
    /// The batch is over.
    Exit,
}

impl Protocol {
    /// Opens the control subscriber and the ready publisher, and announces the service.
    pub fn open(bus: &Bus, stage: StageId, instance: u32) -> Result<Self> {
        let qos = control_qos();
        let control = bus.subscriber::<Control>(topic::CONTROL, &qos)?;
        let ready = bus.publisher::<Ready>(topic::READY, &qos)?;
        let p = Self {
            stage,
            instance,
            control,
            ready,
            current: std::cell::Cell::new(None),
        };
        p.ready(u64::MAX)?;
        Ok(p)
    }

    /// The control subscriber (to wait on).
    pub fn control(&self) -> &Subscriber<Control> {
        &self.control
    }

    /// Announces that the service is ready for `run`.
    pub fn ready(&self, run: u64) -> Result<()> {
        self.ready.send(Ready {
            stage: self.stage as u32,
            instance: self.instance,
            run,
            ready_ns: uvs_msg::monotonic_ns(),
        })?;
        Ok(())
    }

    /// Handles every pending control event: `on_event` sees each `Start` (to rebuild the stage
    /// for the run, after which the service reports ready for it) and each `Go`. Returns
    /// [`uvs_bus::Flow::Stop`] on `Exit`.
    pub fn poll(&self, mut on_event: impl FnMut(&RunEvent) -> Result<()>) -> Result<uvs_bus::Flow> {
        while let Some(event) = self.next()? {
            match event {
                RunEvent::Start { run, .. } => {
                    if self.current.get().is_none_or(|(r, _)| r != run) {
                        on_event(&event)?;
                        self.current.set(Some((run, false)));
                    }
                    self.ready(run)?;
                }
                RunEvent::Go { run } => {
                    if self.current.get() != Some((run, true)) {
                        self.current.set(Some((run, true)));
                        on_event(&event)?;
                    }
                }
                RunEvent::Exit => return Ok(uvs_bus::Flow::Stop),
            }
        }
        Ok(uvs_bus::Flow::Continue)
    }

    /// The next control event, if any.
    pub fn next(&self) -> Result<Option<RunEvent>> {
        let Some(c) = self.control.receive()? else {
            return Ok(None);
        };
        Ok(Some(match c.command {
            uvs_msg::CONTROL_START => RunEvent::Start {
                run: c.run,
                method: *Method::ALL
                    .get(c.method as usize)
                    .context("control: unknown method index")?,
                seed: c.seed,
            },
            uvs_msg::CONTROL_GO => RunEvent::Go { run: c.run },
            _ => RunEvent::Exit,
        }))
    }
}

/// How long a real-time data topic's queue holds samples for a subscriber that is not
/// scheduled, ms.
pub const DATA_QUEUE_MS: f64 = 500.0;

/// Queue sizes of the pipeline's data topics, from the config. Every data topic drops its
/// oldest sample when a queue is full, so no subscriber (a stalled service, the probe, a killed
/// process) can hold a publisher back. Nothing is lost all the same: a lock-step stage queues at
/// most one sample per input, and the recorder's flow control ([`uvs_msg::Recorded`]) keeps the
/// pipeline within a few ticks of it; in real time the queues hold [`DATA_QUEUE_MS`] of ticks
/// (at least 64: over a second at 50 Hz), so that a subscriber that is not scheduled for that
/// long (the recorder, draining on its timer, on a loaded machine at 1 kHz) loses nothing; 64
/// also lets an observer draining every few ms (the probe) keep up with lock-step. A sample held
/// by the latency stage stays borrowed while it waits ([`Scenario::samples_in_flight`]).
pub fn data_qos(scenario: &Scenario) -> Qos {
    let h = scenario.samples_in_flight();
    let buffer = if scenario.realtime() {
        ((DATA_QUEUE_MS / scenario.pipeline.period_ms).ceil() as usize).max(64)
    } else {
        64
    };
    Qos {
        buffer,
        borrowed: h + 2,
        history: 0,
        loans: 2,
        // The consumers, the supervisor's recorder, the probe and the MCAP recorder.
        subscribers: 5,
        publishers: 2,
        overflow: true,
    }
}

/// The topics a latency stage on `link` reads and writes.
pub fn link_topics(link: Link) -> (&'static str, &'static str) {
    match link {
        Link::Features => (topic::FEATURES, topic::FEATURES_DELAYED),
        Link::Odometry => (topic::ODOMETRY, topic::ODOMETRY_DELAYED),
        Link::Estimate => (topic::ESTIMATE, topic::ESTIMATE_DELAYED),
        Link::Command => (topic::COMMAND, topic::COMMAND_DELAYED),
    }
}

/// The topic the consumer of `link` reads: the delayed one when the config puts a latency stage
/// on the link.
pub fn input_topic(scenario: &Scenario, link: Link) -> &'static str {
    let (direct, delayed) = link_topics(link);
    if scenario.pipeline.links.contains_key(&link) {
        delayed
    } else {
        direct
    }
}

/// Queue sizes of the frame topics, kept small because every sample is a whole frame: each
/// subscriber's queue holds `pipeline.frame_queue_ms` of frames in real time (default 250 ms,
/// at least 4: the probe drains on its own 2 ms clock, a loaded 2-core machine makes any stage
/// wait a few ms for a core, and this VM stands still for up to ~0.12 s now and then), and the
/// latency stage
/// holds its frames in flight borrowed while they wait. The shared memory of a frame topic is
/// (subscribers × (buffer + borrowed) + loans) frames; three subscribers: the stage, the probe
/// and the MCAP recorder.
pub fn frame_qos(scenario: &Scenario) -> Qos {
    let h = scenario.frames_in_flight();
    let buffer = if scenario.realtime() {
        ((scenario.pipeline.frame_queue_ms / scenario.pipeline.camera_period_ms).ceil() as usize)
            .max(4)
    } else {
        // Lock-step, a recorded run runs at most 1 tick ahead of the MCAP recorder
        // (`uvs_msg::Recorded::window`), so 4 frames are enough for it too.
        4
    };
    Qos {
        buffer,
        borrowed: h + 2,
        history: 0,
        loans: 2,
        subscribers: 3,
        publishers: 1,
        overflow: true,
    }
}

/// The shared memory the frame topics of `scenario` reserve, bytes (rendered frames only; 0
/// otherwise): each of the two frame topics (the camera's and the latency stage's) holds
/// (subscribers × (buffer + borrowed) + loans) frames of [`frame_qos`].
pub fn frame_memory_bytes(scenario: &Scenario) -> u64 {
    if scenario.run.features != uvs_config::FeatureSource::Image {
        return 0;
    }
    let q = frame_qos(scenario);
    let frames = q.subscribers * (q.buffer + q.borrowed) + q.loans + q.history;
    let frame = scenario.frame_geometry().byte_len().unwrap_or(usize::MAX) as u64;
    2u64.saturating_mul(frames as u64).saturating_mul(frame)
}

#[cfg(test)]
mod tests {
    use super::Ticker;
    use std::time::Duration;

    #[test]
    fn a_clap_error_is_its_first_paragraph_on_one_line() {
        let message = "error: the following required arguments were not provided:\n  --method <METHODS>\n\nUsage: uvs-replay reestimate --method <METHODS>\n\nFor more information, try '--help'.\n";
        assert_eq!(
            super::one_line(message),
            "error: the following required arguments were not provided: --method <METHODS>"
        );
        assert_eq!(super::one_line("error: bad\n"), "error: bad");
    }

    #[test]
    fn an_error_line_says_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(io).context("f.mcap: no such file");
        assert_eq!(super::error_line(&e), "f.mcap: no such file");
        let e = anyhow::anyhow!("disk full").context("cannot write f.mcap");
        assert_eq!(super::error_line(&e), "cannot write f.mcap: disk full");
    }

    #[test]
    fn a_ticker_keeps_its_schedule_and_drops_only_a_backlog() {
        let mut t = Ticker::new(1_000, Duration::from_nanos(100));
        assert_eq!(t.take(999), None);
        assert_eq!(t.wait(950), Duration::from_nanos(50));
        assert_eq!(t.take(1_000), Some(0));
        // Late: ticks 1..=5 are due at 1_550; keep 2 → ticks 1, 2, 3 dropped, 4 and 5 taken.
        assert_eq!(t.drop_behind(1_550, 2), 3);
        assert_eq!(t.due_ns(), 1_400);
        assert_eq!(t.take(1_550), Some(4));
        assert_eq!(t.take(1_550), Some(5));
        assert_eq!(t.take(1_550), None);
        // Nothing due, or no more due than kept: nothing dropped; keep 0 counts as 1.
        assert_eq!(t.drop_behind(1_550, 1), 0);
        assert_eq!(t.drop_behind(1_650, 1), 0);
        assert_eq!(t.drop_behind(1_850, 0), 2);
        assert_eq!(t.take(1_850), Some(8));
        assert_eq!(t.wait(1_850), Duration::from_nanos(50));
        // Within a run that ends at tick 12: at 2_650 ticks 9..=16 are due; kept 2 would take
        // 15 and 16, past the end, so 9, 10, 11 are dropped and the last tick, 12, is taken.
        assert_eq!(t.drop_behind_within(2_650, 2, 12), 3);
        assert_eq!(t.take(2_650), Some(12));
        // A clock already at its last tick drops nothing.
        let mut u = Ticker::resume(0, Duration::from_nanos(100), 12);
        assert_eq!(u.drop_behind_within(5_000, 1, 12), 0);
        assert_eq!(u.take(5_000), Some(12));
    }
}
