//! End to end through the supervisor: `uvs run` starts the six services under an
//! isolated prefix, and its steps.csv is byte-identical to `uvs sim` with the same seeds; a
//! service that dies stops the run with its name, and nothing is left behind either way.

mod common;

use common::{CONFIG, tmp, uvs};

use std::path::Path;
use std::process::Command;

fn compare(extra: &[&str], prefix: &str) {
    let (sim, run) = (tmp(&format!("sim-{prefix}")), tmp(&format!("run-{prefix}")));
    let mut common = vec![
        CONFIG,
        "--seeds",
        "2",
        "--method",
        "traditional",
        "--method",
        "paper",
    ];
    common.extend_from_slice(extra);
    let mut s = vec!["sim"];
    s.extend(common.iter().filter(|a| **a != "--service-binaries"));
    s.extend_from_slice(&["--out", sim.to_str().expect("utf-8")]);
    let o = uvs(&s);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut r = vec!["run"];
    r.extend_from_slice(&common);
    r.extend_from_slice(&["--prefix", prefix, "--out", run.to_str().expect("utf-8")]);
    let o = uvs(&r);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("started ")).count(),
        6,
        "{stdout}"
    );
    let read = |d: &Path| std::fs::read(d.join("steps.csv")).expect("steps.csv");
    let (a, b) = (read(&sim), read(&run));
    assert_eq!(a.len(), b.len());
    assert!(a == b, "uvs run's steps.csv differs from uvs sim's");
    assert!(
        uvs_bus::run_files(prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(prefix)
    );
    for d in [&sim, &run] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn the_pipeline_matches_the_simulator_bit_for_bit_on_direct_features() {
    compare(&[], &format!("e2ed{}", std::process::id()));
}

#[test]
fn the_pipeline_matches_the_simulator_bit_for_bit_on_rendered_frames() {
    // This one starts the standalone service binaries; the others `uvs service NAME`.
    compare(
        &[
            "--set",
            "run.features=\"image\"",
            "--set",
            "run.steps=30",
            "--set",
            "metrics.steady_to=29",
            "--service-binaries",
        ],
        &format!("e2ei{}", std::process::id()),
    );
}

#[test]
fn a_bad_config_stops_the_run_before_any_process_starts() {
    // The supervisor validates the config before it starts anything.
    let prefix = format!("e2ef{}", std::process::id());
    let out = tmp("fail");
    let o = uvs(&[
        "run",
        CONFIG,
        "--seeds",
        "1",
        "--method",
        "paper",
        "--prefix",
        &prefix,
        "--set",
        "run.steps=0",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("run.steps"));
    assert!(uvs_bus::run_files(&prefix).is_empty());
}

/// Starts a long run and returns the supervisor and the services' (name, pid).
fn long_run(prefix: &str, out: &Path) -> (std::process::Child, Vec<(String, i32)>) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args([
            "run",
            CONFIG,
            "--seeds",
            "1",
            "--method",
            "paper",
            "--prefix",
            prefix,
            "--set",
            "run.steps=1000000",
            "--out",
            out.to_str().expect("utf-8"),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("uvs runs");
    let stdout = child.stdout.take().expect("stdout");
    let mut pids = Vec::new();
    for line in BufReader::new(stdout).lines().map_while(Result::ok) {
        let words: Vec<&str> = line.split_whitespace().collect();
        if let ["started", name, "pid", pid] = words[..] {
            pids.push((name.to_owned(), pid.parse::<i32>().expect("pid")));
        }
        if pids.len() == 6 {
            break;
        }
    }
    assert_eq!(pids.len(), 6);
    std::thread::sleep(std::time::Duration::from_millis(500));
    (child, pids)
}

fn assert_all_gone(pids: &[(String, i32)], prefix: &str) {
    for (name, pid) in pids {
        let alive = nix::sys::signal::kill(nix::unistd::Pid::from_raw(*pid), None).is_ok();
        assert!(!alive, "{name} (pid {pid}) still runs");
    }
    assert!(
        uvs_bus::run_files(prefix).is_empty(),
        "left behind: {:?}",
        uvs_bus::run_files(prefix)
    );
}

#[test]
fn a_service_that_dies_stops_the_run_with_its_name_and_leaves_nothing() {
    let prefix = format!("e2ek{}", std::process::id());
    let (child, pids) = long_run(&prefix, &tmp("kill"));
    let (name, pid) = &pids[4];
    assert_eq!(name, "estimator");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(*pid),
        nix::sys::signal::Signal::SIGKILL,
    )
    .expect("kill");
    let o = child.wait_with_output().expect("supervisor exits");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("service estimator") && stderr.contains("signal: 9"),
        "{stderr}"
    );
    assert_all_gone(&pids, &prefix);
}

#[test]
fn ctrl_c_stops_everything_and_leaves_nothing() {
    let prefix = format!("e2ec{}", std::process::id());
    let (child, pids) = long_run(&prefix, &tmp("ctrlc"));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("SIGINT");
    let o = child.wait_with_output().expect("supervisor exits");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_all_gone(&pids, &prefix);
}

/// Two runs at once whose prefixes are `a` and `a_b`: each run's files are matched exactly, so
/// neither touches the other's; both finish with the results `uvs sim` gives, neither prints an
/// iceoryx2 line, and neither leaves a file.
#[test]
fn runs_whose_prefixes_extend_each_other_do_not_collide() {
    let a = format!("col{}", std::process::id());
    let a_b = format!("{a}_b");
    let sim = tmp("collide-sim");
    let o = uvs(&[
        "sim",
        CONFIG,
        "--seeds",
        "20",
        "--method",
        "paper",
        "--out",
        sim.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let start = |prefix: &str| {
        let out = tmp(&format!("collide-{prefix}"));
        let child = Command::new(env!("CARGO_BIN_EXE_uvs"))
            .args([
                "run", CONFIG, "--seeds", "20", "--method", "paper", "--prefix", prefix,
            ])
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("uvs run");
        (child, out)
    };
    // The longer prefix first, so the shorter one's start-up cleanup runs while it is live.
    let (long, long_out) = start(&a_b);
    let started = std::time::Instant::now();
    while uvs_bus::live_nodes(&a_b).expect("nodes").len() < 7 {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(30),
            "a_b never came up"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let (short, short_out) = start(&a);
    let want = std::fs::read(sim.join("steps.csv")).expect("sim steps.csv");
    let mut done = Vec::new();
    for (child, out, prefix) in [(long, &long_out, &a_b), (short, &short_out, &a)] {
        done.push((child.wait_with_output().expect("uvs run ends"), out, prefix));
    }
    for (o, out, prefix) in done {
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{prefix}: {stderr}");
        let noise: Vec<&str> = stderr
            .lines()
            .filter(|l| l.contains("WARN") || l.contains("iceoryx2"))
            .collect();
        assert!(noise.is_empty(), "{prefix}: {noise:?}");
        let got = std::fs::read(out.join("steps.csv")).expect("steps.csv");
        assert!(got == want, "{prefix}: steps.csv differs from uvs sim's");
        assert!(
            uvs_bus::run_files(prefix).is_empty(),
            "{prefix}: {:?}",
            uvs_bus::run_files(prefix)
        );
        let _ = std::fs::remove_dir_all(out);
    }
    let _ = std::fs::remove_dir_all(&sim);
}
