//! `uvs bench idle CONFIG`: how much CPU a running real-time pipeline uses, and how much when its
//! camera is paused. It starts `uvs run` on the config in real time, reads every process's CPU
//! time (`/proc/PID/schedstat`, ns) over a window while the pipeline runs, pauses the camera
//! process with SIGSTOP and measures again (the robot's 50 Hz loop of odometry, estimator and
//! controller still runs), then pauses the odometry too (nothing has a reason to wake) and
//! measures once more, resumes both, and stops the run with SIGINT (the supervisor's clean
//! Ctrl-C path).

use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// CPU use of one process of the pipeline, in % of one core.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessCpu {
    /// `supervisor` or the service's name.
    pub name: String,
    /// Its pid.
    pub pid: u32,
    /// While the pipeline runs.
    pub running_pct: f64,
    /// While the camera is paused.
    pub camera_paused_pct: f64,
    /// While the camera and the robot's clock (the odometry process) are both paused.
    pub all_clocks_paused_pct: f64,
}

/// The outcome of `uvs bench idle`.
#[derive(Debug, Clone, Serialize)]
pub struct IdleReport {
    /// Length of each measuring window, s.
    pub window_s: f64,
    /// Per process.
    pub processes: Vec<ProcessCpu>,
    /// All processes while running, % of one core.
    pub running_total_pct: f64,
    /// All processes while the camera is paused, % of one core.
    pub camera_paused_total_pct: f64,
    /// All processes while the camera and the odometry are paused, % of one core.
    pub all_clocks_paused_total_pct: f64,
}

/// CPU time a process has used so far, ns (`/proc/PID/schedstat`, first field).
fn cpu_ns(pid: u32) -> Result<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/schedstat"))
        .with_context(|| format!("cannot read /proc/{pid}/schedstat"))?;
    text.split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .with_context(|| format!("/proc/{pid}/schedstat: unexpected {text:?}"))
}

/// The children of `parent` with their service names (`uvs service NAME` or `uvs-NAME`).
fn services_of(parent: u32) -> Result<Vec<(String, u32)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc")? {
        let Ok(pid) = entry?.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // Fields after the command name: state, ppid, ...
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid != Some(parent) {
            continue;
        }
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let name = match args.iter().position(|a| a == "service") {
            Some(i) => args.get(i + 1).cloned(),
            None => args.first().and_then(|a| {
                Path::new(a)
                    .file_name()
                    .and_then(|f| f.to_str())
                    .and_then(|f| f.strip_prefix("uvs-"))
                    .map(str::to_owned)
            }),
        };
        if let Some(name) = name {
            out.push((name, pid));
        }
    }
    out.sort();
    Ok(out)
}

fn window(pids: &[u32], length: Duration) -> Result<Vec<f64>> {
    let before: Vec<u64> = pids.iter().map(|&p| cpu_ns(p)).collect::<Result<_>>()?;
    let t = Instant::now();
    std::thread::sleep(length);
    let after: Vec<u64> = pids.iter().map(|&p| cpu_ns(p)).collect::<Result<_>>()?;
    let wall = t.elapsed().as_nanos() as f64;
    Ok(before
        .iter()
        .zip(&after)
        .map(|(a, b)| (b - a) as f64 / wall * 100.0)
        .collect())
}

/// Runs the measurement: `uvs` is this executable, `config` the pipeline, `overrides` extra
/// `--set`s, each window `length` long.
pub fn run(
    uvs: &Path,
    config: &Path,
    overrides: &[String],
    length: Duration,
) -> Result<IdleReport> {
    let scenario = uvs_config::Scenario::load(config, overrides)?;
    let period_s = scenario.pipeline.period_ms / 1000.0;
    // Long enough for start-up, two windows and the pause, with room to spare.
    let steps = ((2.0 * length.as_secs_f64() + 10.0) / period_s).ceil() as u64;
    let prefix = format!("idle{}", std::process::id());
    let out: PathBuf = std::env::temp_dir().join(format!("uvs-bench-idle-{}", std::process::id()));
    let mut cmd = Command::new(uvs);
    cmd.arg("run")
        .arg(config)
        .args(["--prefix", &prefix, "--seeds", "1", "--method", "paper"])
        .arg("--out")
        .arg(&out)
        .args(["--set", "pipeline.mode=\"realtime\""])
        .args(["--set", &format!("run.steps={steps}")]);
    for o in overrides {
        cmd.args(["--set", o]);
    }
    let mut sup = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("cannot start uvs run")?;
    let sup_pid = sup.id();
    let stdout = sup.stdout.take().context("no stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    let mut started = 0;
    while started < 6 {
        match lines.next() {
            Some(line) => {
                if line?.starts_with("started ") {
                    started += 1;
                }
            }
            None => bail!("uvs run ended before its services started"),
        }
    }
    // Let every service get ready and the run get going.
    std::thread::sleep(Duration::from_secs(2));
    let mut procs = vec![("supervisor".to_owned(), sup_pid)];
    procs.extend(services_of(sup_pid)?);
    let pids: Vec<u32> = procs.iter().map(|&(_, p)| p).collect();
    let running = window(&pids, length)?;
    let pid_of = |name: &str| {
        procs
            .iter()
            .find(|(n, _)| n == name)
            .map(|&(_, p)| nix::unistd::Pid::from_raw(p as i32))
    };
    let (cam, odo) = (
        pid_of("camera").context("no camera process found")?,
        pid_of("odometry").context("no odometry process found")?,
    );
    use nix::sys::signal::{Signal, kill};
    kill(cam, Signal::SIGSTOP)?;
    std::thread::sleep(Duration::from_millis(500));
    let paused = window(&pids, length);
    // Then the robot's clock too: nothing in the pipeline has a reason to wake. (Shorter than
    // the supervisor's 10 s stall limit.)
    let all = paused.as_ref().ok().map(|_| {
        let _ = kill(odo, Signal::SIGSTOP);
        std::thread::sleep(Duration::from_millis(500));
        let w = window(&pids, length.min(Duration::from_secs(5)));
        let _ = kill(odo, Signal::SIGCONT);
        w
    });
    kill(cam, Signal::SIGCONT)?;
    let paused = paused?;
    let all = all.context("no window")??;
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(sup_pid as i32),
        nix::sys::signal::Signal::SIGINT,
    )?;
    for _ in lines.by_ref() {}
    let _ = sup.wait();
    let _ = std::fs::remove_dir_all(&out);
    let processes: Vec<ProcessCpu> = procs
        .iter()
        .zip(running.iter().zip(&paused).zip(&all))
        .map(|((name, pid), ((&r, &p), &a))| ProcessCpu {
            name: name.clone(),
            pid: *pid,
            running_pct: r,
            camera_paused_pct: p,
            all_clocks_paused_pct: a,
        })
        .collect();
    Ok(IdleReport {
        window_s: length.as_secs_f64(),
        running_total_pct: running.iter().sum(),
        camera_paused_total_pct: paused.iter().sum(),
        all_clocks_paused_total_pct: all.iter().sum(),
        processes,
    })
}

impl IdleReport {
    /// The report as a table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "CPU, % of one core, over {:.0} s windows\n{:<12} {:>8} {:>9} {:>14} {:>14}\n",
            self.window_s, "process", "pid", "running", "camera paused", "+ robot paused"
        );
        for p in &self.processes {
            s += &format!(
                "{:<12} {:>8} {:>8.2}% {:>13.2}% {:>13.2}%\n",
                p.name, p.pid, p.running_pct, p.camera_paused_pct, p.all_clocks_paused_pct
            );
        }
        s += &format!(
            "{:<12} {:>8} {:>8.2}% {:>13.2}% {:>13.2}%\n",
            "total",
            "",
            self.running_total_pct,
            self.camera_paused_total_pct,
            self.all_clocks_paused_total_pct
        );
        s
    }
}
