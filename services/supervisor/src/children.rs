//! The service processes of a run: starting them (each in its own process group, each with
//! the run's config, prefix and overrides), waiting until they are ready, noticing one that
//! exited, starting it again (with a resume file, to rejoin a running run), signalling one (a
//! fault injection), and stopping them (SIGTERM, then SIGKILL after a grace period). Also the
//! probe a run may start beside them, which is no part of the pipeline.

use crate::launch::{Launch, PipelineError, ServiceExe, ServiceSpec};
use anyhow::{Context, Result};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::BTreeMap;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use uvs_bus::{Flow, Stopped, Subscriber, WaitMode, serve};
use uvs_msg::{Ready, StageId};

/// One service process and how often it was started again.
struct Slot {
    spec: ServiceSpec,
    child: Option<Child>,
    pid: u32,
    restarts: u32,
}

/// The service processes of a run (stopped when dropped).
pub struct Children {
    slots: Vec<Slot>,
}

/// A service that exited.
#[derive(Debug, Clone)]
pub struct Exit {
    /// Its index among the run's services.
    pub index: usize,
    /// Its name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// How it exited.
    pub status: ExitStatus,
}

impl Exit {
    /// One line: which service, which pid, how.
    pub fn describe(&self) -> String {
        format!(
            "service {} (pid {}) exited: {}",
            self.name,
            self.pid,
            describe_status(&self.status)
        )
    }
}

/// An exit status in words (`status 1`, `signal: 9 (SIGKILL)`).
pub fn describe_status(status: &ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("status {c}"),
        (None, Some(s)) => {
            let name = Signal::try_from(s).map(|s| s.as_str()).unwrap_or("?");
            format!("signal: {s} ({name})")
        }
        _ => status.to_string(),
    }
}

impl Children {
    /// Every child that has exited since the last call, with its status (each is reported
    /// once; it stays down until [`Children::restart`]).
    pub fn exits(&mut self) -> Vec<Exit> {
        let mut out = Vec::new();
        for (index, slot) in self.slots.iter_mut().enumerate() {
            if let Some(child) = slot.child.as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                out.push(Exit {
                    index,
                    name: slot.spec.name.clone(),
                    pid: slot.pid,
                    status,
                });
                slot.child = None;
            }
        }
        out
    }

    /// The first child that has exited, in one line (it is then down).
    pub fn exited(&mut self) -> Option<String> {
        self.exits().first().map(Exit::describe)
    }

    /// How often the service at `index` was started again.
    pub fn restarts(&self, index: usize) -> u32 {
        self.slots.get(index).map_or(0, |s| s.restarts)
    }

    /// The service at `index`.
    pub fn spec(&self, index: usize) -> Option<&ServiceSpec> {
        self.slots.get(index).map(|s| &s.spec)
    }

    /// The index of the service named `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.slots.iter().position(|s| s.spec.name == name)
    }

    /// The index of the service of stage code `stage`, instance `instance` (as in `Ready`).
    pub fn index_of_stage(&self, stage: u32, instance: u32) -> Option<usize> {
        self.slots
            .iter()
            .position(|s| s.spec.stage as u32 == stage && s.spec.instance == instance)
    }

    /// Starts the (exited) service at `index` again, rejoining a run from `resume` if given.
    pub fn restart(&mut self, launch: &Launch, index: usize, resume: Option<&Path>) -> Result<()> {
        let slot = &mut self.slots[index];
        let mut cmd = command(launch, &slot.spec)?;
        if let Some(path) = resume {
            cmd.arg("--resume").arg(path);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot restart service {}", slot.spec.name))?;
        slot.restarts += 1;
        slot.pid = child.id();
        println!(
            "restarted {:<8} pid {} (restart {})",
            slot.spec.name, slot.pid, slot.restarts
        );
        slot.child = Some(child);
        Ok(())
    }

    /// Sends `signal` to the running service at `index` (false: it is not running).
    pub fn signal(&self, index: usize, signal: Signal) -> bool {
        match self.slots.get(index) {
            Some(Slot {
                child: Some(_),
                pid,
                ..
            }) => kill(Pid::from_raw(*pid as i32), signal).is_ok(),
            _ => false,
        }
    }

    /// SIGTERM to every child, then SIGKILL to those still alive after `grace`. A stopped
    /// child (SIGSTOP) is continued first, so that it can exit.
    fn stop(&mut self, grace: Duration) {
        for slot in &mut self.slots {
            if let Some(child) = slot.child.as_mut()
                && let Ok(None) = child.try_wait()
            {
                let pid = Pid::from_raw(child.id() as i32);
                let _ = kill(pid, Signal::SIGTERM);
                let _ = kill(pid, Signal::SIGCONT);
            }
        }
        let deadline = Instant::now() + grace;
        for slot in &mut self.slots {
            let Some(child) = slot.child.as_mut() else {
                continue;
            };
            loop {
                match child.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(10))
                    }
                    _ => {
                        tracing::warn!(service = %slot.spec.name, "did not stop on SIGTERM; killing");
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                }
            }
            slot.child = None;
        }
    }

    /// Waits up to `grace` for every child to exit by itself, then stops the rest.
    pub fn join(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if self
                .slots
                .iter_mut()
                .filter_map(|s| s.child.as_mut())
                .all(|c| matches!(c.try_wait(), Ok(Some(_))))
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
        self.stop(Duration::from_secs(1));
    }
}

/// The command that starts the service `spec` under the launch's prefix.
fn command(launch: &Launch, spec: &ServiceSpec) -> Result<Command> {
    // A latency stage on a link is the latency binary with --link.
    let name = if spec.link.is_some() {
        "latency"
    } else {
        spec.name.as_str()
    };
    let mut cmd = if spec.stage == StageId::Bridge {
        bridge_command(launch)?
    } else if let Some(replay) = launch.replay.as_ref().filter(|_| {
        spec.link.is_none() && matches!(spec.stage, StageId::Odometry | StageId::Camera)
    }) {
        let mut cmd = Command::new(replay_exe(launch)?);
        cmd.args(["serve", name, "--recording"])
            .arg(&replay.file)
            .arg("--rate")
            .arg(replay.rate.to_string());
        cmd
    } else if let Some(binary) = spec.binary {
        Command::new(beside_uvs(
            launch,
            binary,
            &format!("a ROS 2 robot needs its bridge (cargo build --release -p {binary})"),
        )?)
    } else {
        match &launch.services {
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
    Ok(cmd)
}

/// The bridge of this host: `uvs-bridge --host HOST` beside the `uvs` executable (its own
/// binary, so that `uvs` never builds Zenoh).
fn bridge_command(launch: &Launch) -> Result<Command> {
    let exe = beside_uvs(
        launch,
        "uvs-bridge",
        "a pipeline across hosts needs the bridge (cargo build --release -p uvs-bridge)",
    )?;
    let mut cmd = Command::new(exe);
    cmd.args(["--host", launch.host.as_deref().unwrap_or_default()]);
    Ok(cmd)
}

/// The binary `name` beside the `uvs` executable (or in the binaries' directory), or a usage
/// error that says `why` it is needed and how to build it.
fn beside_uvs(launch: &Launch, name: &str, why: &str) -> Result<PathBuf> {
    let dir = match &launch.services {
        ServiceExe::SelfExe(exe) => exe.parent().map(Path::to_path_buf).unwrap_or_default(),
        ServiceExe::Binaries(dir) => dir.clone(),
    };
    let exe = dir.join(name);
    if !exe.exists() {
        return Err(PipelineError::Usage(format!("{} not found: {why}", exe.display())).into());
    }
    Ok(exe)
}

/// Starts the services of `specs` under the launch's prefix.
pub fn spawn(launch: &Launch, specs: &[ServiceSpec]) -> Result<Children> {
    let mut children = Children { slots: Vec::new() };
    for spec in specs {
        let name = &spec.name;
        let child = command(launch, spec)?
            .spawn()
            .with_context(|| format!("cannot start service {name}"))?;
        println!("started {name:<10} pid {}", child.id());
        children.slots.push(Slot {
            spec: spec.clone(),
            pid: child.id(),
            child: Some(child),
            restarts: 0,
        });
    }
    Ok(children)
}

/// Why [`wait_ready`] returned before every service was ready.
#[derive(Debug)]
pub enum NotReady {
    /// A service exited (it is down now).
    Exited(Exit),
    /// `timeout` passed; the services not ready, by name.
    Timeout(String),
    /// SIGINT or SIGTERM.
    Interrupted,
}

impl std::fmt::Display for NotReady {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotReady::Exited(e) => f.write_str(&e.describe()),
            NotReady::Timeout(why) => f.write_str(why),
            NotReady::Interrupted => f.write_str("interrupted"),
        }
    }
}

impl std::error::Error for NotReady {}

/// Waits until every service of `specs` says it is ready for `run` (`timeout`: the longest
/// wait).
pub fn wait_ready(
    ready_port: &Subscriber<Ready>,
    children: &mut Children,
    specs: &[ServiceSpec],
    run: u64,
    timeout: Duration,
) -> Result<Result<(), NotReady>> {
    wait_ready_asking(ready_port, children, specs, run, timeout, None)
}

/// [`wait_ready`], asking again (`ask`) every `every` of the wait: over a network a `START`
/// can be lost, and a service answers a repeated one by saying ready again.
pub fn wait_ready_asking(
    ready_port: &Subscriber<Ready>,
    children: &mut Children,
    specs: &[ServiceSpec],
    run: u64,
    timeout: Duration,
    mut ask: Option<(Duration, &mut dyn FnMut() -> Result<()>)>,
) -> Result<Result<(), NotReady>> {
    let deadline = Instant::now() + timeout;
    let mut asked = Instant::now();
    let mut ready: BTreeMap<(u32, u32), bool> = specs
        .iter()
        .map(|s| ((s.stage as u32, s.instance), false))
        .collect();
    let mut failure = None;
    let stopped = serve::<anyhow::Error>(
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
            if let Some((every, ask)) = ask.as_mut()
                && asked.elapsed() >= *every
            {
                asked = Instant::now();
                ask()?;
            }
            if let Some(e) = children.exits().into_iter().next() {
                failure = Some(NotReady::Exited(e));
                return Ok(Flow::Stop);
            }
            if Instant::now() > deadline {
                let missing: Vec<&str> = specs
                    .iter()
                    .filter(|s| !ready[&(s.stage as u32, s.instance)])
                    .map(|s| s.name.as_str())
                    .collect();
                failure = Some(NotReady::Timeout(format!(
                    "services not ready after {timeout:?}: {}",
                    missing.join(", ")
                )));
                return Ok(Flow::Stop);
            }
            Ok(Flow::Continue)
        },
    )?;
    if stopped == Stopped::Signal {
        return Ok(Err(NotReady::Interrupted));
    }
    Ok(match failure {
        Some(f) => Err(f),
        None => Ok(()),
    })
}

/// Waits until an observer (the probe, the recorder) says it has tapped the topics (or
/// `timeout`: the run goes on without).
pub(crate) fn wait_observer(ready: &Subscriber<Ready>, stage: StageId, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        while let Ok(Some(r)) = ready.receive() {
            if r.stage == stage as u32 {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    tracing::warn!(
        "the {} did not attach in {timeout:?}; running without waiting for it",
        stage.name()
    );
}

/// An observer started with a run (the probe, the recorder); stopped when dropped.
pub(crate) struct ObserverChild(Child);

impl Drop for ObserverChild {
    fn drop(&mut self) {
        stop_observer(&mut self.0);
    }
}

impl ObserverChild {
    /// Starts `uvs probe` on the run's prefix, writing its figures to `json`.
    pub(crate) fn probe(launch: &Launch, json: &Path) -> Result<Self> {
        let mut cmd = match &launch.services {
            ServiceExe::SelfExe(exe) => {
                let mut c = Command::new(exe);
                c.arg("probe");
                c
            }
            ServiceExe::Binaries(dir) => Command::new(dir.join("uvs-probe")),
        };
        cmd.args(["--quiet", "--json"]).arg(json);
        spawn_observer(cmd, launch, "probe").map(Self)
    }

    /// Starts `uvs-recorder record` on the run's prefix, writing the recording to `mcap`.
    pub(crate) fn recorder(launch: &Launch, mcap: &Path) -> Result<Self> {
        let mut cmd = Command::new(recorder_exe(launch)?);
        cmd.args(["record", "--quiet", "--from-start", "--out"])
            .arg(mcap);
        // The run's config: the true camera for the view's markers and errors, kept in the file.
        cmd.arg("--config").arg(&launch.config);
        for o in &launch.overrides {
            cmd.arg("--set").arg(o);
        }
        spawn_observer(cmd, launch, "recorder").map(Self)
    }
}

/// The replay's binary beside `uvs` (its own, so that `uvs` never builds MCAP and zstd).
pub(crate) fn replay_exe(launch: &Launch) -> Result<PathBuf> {
    beside_uvs(
        launch,
        crate::launch::REPLAY_BINARY,
        "replaying needs it (cargo build --release -p uvs-replay)",
    )
}

/// The recorder's binary beside `uvs` (its own, so that `uvs` never builds MCAP and zstd).
pub(crate) fn recorder_exe(launch: &Launch) -> Result<PathBuf> {
    beside_uvs(
        launch,
        "uvs-recorder",
        "recording needs the recorder (cargo build --release -p uvs-recorder)",
    )
}

/// Starts an observer (`uvs probe` or the binary `uvs-probe`, the recorder) with `--prefix P`
/// and its arguments; it is no part of the pipeline (its exit is no failure), so it is not one
/// of the children watched.
fn spawn_observer(mut cmd: Command, launch: &Launch, name: &str) -> Result<Child> {
    let child = cmd
        .args(["--prefix", &launch.prefix])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .process_group(0)
        .spawn()
        .with_context(|| format!("cannot start the {name}"))?;
    println!("started {name:<10} pid {}", child.id());
    Ok(child)
}

/// SIGINT to an observer (it then writes its file), SIGKILL if it has not exited after
/// [`OBSERVER_EXIT`].
fn stop_observer(child: &mut Child) {
    let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
    let deadline = Instant::now() + OBSERVER_EXIT;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!("an observer did not exit within {OBSERVER_EXIT:?} of SIGINT; killed");
    let _ = child.kill();
    let _ = child.wait();
}

/// How long an observer may take to write its file after SIGINT (a recorder compresses and
/// writes its last chunk and the summary).
const OBSERVER_EXIT: Duration = Duration::from_secs(10);
