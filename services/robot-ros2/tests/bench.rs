//! `uvs-robot-ros2-bench` (`uvs bench ros2`): every Twist of a short run comes back from the
//! Cyclone DDS peer, and the legs add up (each one-way leg shorter than the round trip, all
//! positive). Skipped, with the reason, without Python's cyclonedds or a network namespace.

use std::process::Command;

#[test]
fn every_twist_comes_back_and_the_legs_add_up() {
    let Ok(python) = std::env::var("UVS_PYTHON") else {
        eprintln!("SKIPPED: UVS_PYTHON is not set (scripts/test installs cyclonedds and sets it)");
        return;
    };
    let dir = std::env::temp_dir().join(format!("uvs-ros2-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let json = dir.join("report.json");
    let o = Command::new(env!("CARGO_BIN_EXE_uvs-robot-ros2-bench"))
        .args(["--samples", "40", "--python", &python, "--script"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../scripts/fake_robot.py"
        ))
        .arg("--json")
        .arg(&json)
        .output()
        .expect("the bench runs");
    let stderr = String::from_utf8_lossy(&o.stderr);
    if stderr.contains("cannot create a network namespace") {
        eprintln!("SKIPPED: {}", stderr.trim());
        let _ = std::fs::remove_dir_all(&dir);
        return;
    }
    assert!(o.status.success(), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("valid");
    let _ = std::fs::remove_dir_all(&dir);
    print!("{}", String::from_utf8_lossy(&o.stdout));
    assert_eq!(report["sent"], 40);
    assert_eq!(report["answered"], 40, "every Twist answered: {report}");
    let legs = report["legs"].as_array().expect("legs");
    let p50 = |i: usize| legs[i]["p50_us"].as_f64().expect("p50");
    let (out, back, round) = (p50(0), p50(1), p50(2));
    assert!(out > 0.0 && back > 0.0, "{report}");
    assert!(out < round && back < round, "{report}");
    for l in legs {
        assert_eq!(l["samples"], 40, "{l}");
    }
}
