//! The service processes of a run: starting them (each in its own process group, each with
//! the run's config, prefix and overrides), waiting until they are ready, noticing one that
//! exited, and stopping them (SIGTERM, then SIGKILL after a grace period). Also the probe a run
//! may start beside them, which is no part of the pipeline.

use crate::launch::{Launch, PipelineError, ServiceExe, ServiceSpec};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use uvs_bus::{Flow, Subscriber, WaitMode, serve};
use uvs_msg::{Ready, StageId};

/// The service processes of a run (stopped when dropped).
pub struct Children {
    procs: Vec<(String, Child)>,
}

impl Children {
    /// The first child that has exited, with its status.
    pub fn exited(&mut self) -> Option<String> {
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
    pub fn join(&mut self, grace: Duration) {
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

/// Starts the services of `specs` under the launch's prefix.
pub fn spawn(launch: &Launch, specs: &[ServiceSpec]) -> Result<Children> {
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
pub fn wait_ready(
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

/// Waits until the probe says it has tapped the topics (or `timeout`: the run goes on without).
pub(crate) fn wait_probe(ready: &Subscriber<Ready>, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        while let Ok(Some(r)) = ready.receive() {
            if r.stage == StageId::Probe as u32 {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    tracing::warn!("the probe did not attach in {timeout:?}; running without waiting for it");
}

/// The probe started with a run; stopped when dropped.
pub(crate) struct ProbeChild(Child);

impl Drop for ProbeChild {
    fn drop(&mut self) {
        stop_probe(&mut self.0);
    }
}

impl ProbeChild {
    /// Starts `uvs probe` on the run's prefix, writing its figures to `json`.
    pub(crate) fn spawn(launch: &Launch, json: &Path) -> Result<Self> {
        spawn_probe(launch, json).map(Self)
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
