//! `uvs bench ros2` (binary `uvs-robot-ros2-bench`): the DDS round trip between the robot
//! bridge's DDS side ([`DdsRobot`]: ros2-client on RustDDS) and an independent peer
//! (`scripts/fake_robot.py echo`: Cyclone DDS's Python binding), both inside a network
//! namespace whose only network is its loopback. Each Twist (one a period, as the bridge sends
//! them) is answered at once by an Odometry that carries it back; per Twist: bridge → robot
//! (written → taken by the peer), robot → bridge (taken by the peer → taken by the bridge's
//! reader thread, the peer's Python included) and the round trip. One host, one
//! CLOCK_MONOTONIC: the one-way figures need no clock offset.

use crate::dds::DdsRobot;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::Stdio;
use std::time::Duration;
use uvs_msg::monotonic_ns;
use uvs_ros::link::RobotLink;
use uvs_ros::msg::{Twist, Vector3};

/// Twists sent before the measured ones (discovery done, both ends warm).
pub const WARMUP: usize = 20;

/// One row: a leg of the trip.
#[derive(Debug, Clone, Serialize)]
pub struct LegRow {
    /// Which leg.
    pub leg: &'static str,
    /// Twists measured.
    pub samples: usize,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Largest, µs.
    pub max_us: f64,
}

/// What the bench measured.
#[derive(Debug, Clone, Serialize)]
pub struct Ros2Report {
    /// Twists sent (after warm-up).
    pub sent: usize,
    /// Those answered within a second.
    pub answered: usize,
    /// Their period, ms.
    pub pace_ms: f64,
    /// The legs.
    pub legs: Vec<LegRow>,
}

/// The link the bench uses: ROS 2's defaults (reliable, keep last 10, domain 0).
fn bench_link() -> RobotLink {
    RobotLink {
        cmd_vel: "/cmd_vel".into(),
        odom: "/odom".into(),
        truth: None,
        domain_id: 0,
        reliability: Default::default(),
        depth: 10,
        base: Default::default(),
        max_speed_mm: 1.0,
        max_turn_deg: 45.0,
        accel_mm: None,
        turn_accel_deg: None,
        steer_gain: 1.0,
        origin_mm: [0.0; 2],
        yaw_deg: 0.0,
    }
}

/// The bridge's end (inside the namespace): sends `WARMUP + samples` Twists, one every
/// `pace`, Twist i with `linear.x = i`, and prints `i sent_ns back_ns` for each whose echo
/// came back within a second.
pub fn bridge_end(samples: usize, pace: Duration) -> Result<()> {
    let robot = DdsRobot::open(&bench_link())?;
    let twist = |i: usize| Twist {
        linear: Vector3 {
            x: i as f64,
            y: 0.0,
            z: 0.0,
        },
        angular: Vector3::default(),
    };
    // Discovery: until a first echo comes back.
    let deadline = std::time::Instant::now() + Duration::from_secs(15);
    loop {
        robot.send(twist(0))?;
        if robot
            .wait_odometry_after(0, Duration::from_millis(200))
            .is_some()
        {
            break;
        }
        if std::time::Instant::now() > deadline {
            bail!("no echo from the peer within 15 s");
        }
    }
    for i in 1..=WARMUP + samples {
        let count = robot.odometry().map_or(0, |a| a.count);
        let sent = monotonic_ns();
        robot.send(twist(i))?;
        let deadline = std::time::Instant::now() + Duration::from_secs(1);
        let (mut seen, mut back) = (count, None);
        while back.is_none() {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let Some(a) = robot
                .wait_odometry_after(seen, left)
                .filter(|_| !left.is_zero())
            else {
                break;
            };
            seen = a.count;
            back = (a.msg.twist.twist.linear.x == i as f64).then_some(a);
        }
        if let Some(a) = back {
            println!("{i} {sent} {}", a.recv_ns);
        }
        let next = sent + pace.as_nanos() as u64;
        std::thread::sleep(Duration::from_nanos(next.saturating_sub(monotonic_ns())));
    }
    Ok(())
}

/// The `q` quantile of `v` (sorted), µs.
fn quantile_us(v: &[u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i] as f64 / 1e3
}

fn leg(leg: &'static str, mut v: Vec<u64>) -> LegRow {
    v.sort_unstable();
    LegRow {
        leg,
        samples: v.len(),
        p50_us: quantile_us(&v, 0.5),
        p99_us: quantile_us(&v, 0.99),
        max_us: v.last().map_or(f64::NAN, |&m| m as f64 / 1e3),
    }
}

/// Runs the bench: a namespace, the peer (`python script echo`) and this executable's bridge
/// end (`exe bridge-end`) inside it.
pub fn run(
    exe: &Path,
    python: &str,
    script: &Path,
    samples: usize,
    pace: Duration,
) -> Result<Ros2Report> {
    let ns = uvs_netns::Netns::create("rb").map_err(|e| {
        anyhow::anyhow!("cannot create a network namespace here ({e}): DDS must not leave one")
    })?;
    let mut peer = ns
        .command(python)
        .arg(script)
        .args(["echo", "--seconds", "600"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start {python} {}", script.display()))?;
    let peer_out = peer.stdout.take().context("the peer's stdout")?;
    let mut peer_lines = BufReader::new(peer_out).lines();
    match peer_lines.next() {
        Some(Ok(l)) if l.contains("ready") => {}
        other => {
            let _ = peer.kill();
            bail!("the Cyclone DDS peer did not start: {other:?} (pip install cyclonedds)");
        }
    }
    let arrivals = std::thread::spawn(move || {
        let mut at: HashMap<u64, u64> = HashMap::new();
        for line in peer_lines.map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                && let (Some(t), Some(vx)) = (v["t"].as_f64(), v["vx"].as_f64())
            {
                at.entry(vx as u64).or_insert((t * 1e9) as u64);
            }
        }
        at
    });
    let out = ns
        .command(&exe.to_string_lossy())
        .args(["bridge-end", "--samples", &samples.to_string()])
        .args(["--pace-ms", &pace.as_millis().to_string()])
        .stderr(Stdio::inherit())
        .output()
        .context("cannot run the bridge's end")?;
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(peer.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = peer.wait();
    let at = arrivals
        .join()
        .map_err(|_| anyhow::anyhow!("the peer's reader"))?;
    drop(ns);
    if !out.status.success() {
        bail!("the bridge's end failed: {}", out.status);
    }
    let (mut out_leg, mut back_leg, mut round) = (Vec::new(), Vec::new(), Vec::new());
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let f: Vec<u64> = line.split(' ').filter_map(|x| x.parse().ok()).collect();
        let [i, sent, back] = f[..] else { continue };
        if i as usize <= WARMUP {
            continue;
        }
        round.push(back.saturating_sub(sent));
        if let Some(&arrived) = at.get(&i) {
            out_leg.push(arrived.saturating_sub(sent));
            back_leg.push(back.saturating_sub(arrived));
        }
    }
    Ok(Ros2Report {
        sent: samples,
        answered: round.len(),
        pace_ms: pace.as_secs_f64() * 1e3,
        legs: vec![
            leg("bridge → robot (Twist)", out_leg),
            leg("robot → bridge (Odometry)", back_leg),
            leg("round trip", round),
        ],
    })
}

/// The report as a table.
pub fn table(r: &Ros2Report) -> String {
    let mut s = format!(
        "DDS round trip, ros2-client (RustDDS) ↔ Cyclone DDS (Python), one host, a Twist every {} ms: {} of {} answered\n{:<28}{:>10}{:>10}{:>10}\n",
        r.pace_ms, r.answered, r.sent, "leg", "p50 µs", "p99 µs", "max µs"
    );
    for l in &r.legs {
        s.push_str(&format!(
            "{:<28}{:>10.0}{:>10.0}{:>10.0}\n",
            l.leg, l.p50_us, l.p99_us, l.max_us
        ));
    }
    s
}
