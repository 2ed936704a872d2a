//! `uvs-bridge-bench` (`uvs bench bridge`): a row per transport, place and payload, each from
//! the samples left after warm-up; the payloads are the frames as they cross (raw and JPEG);
//! JPEG's per-frame cost beside. Behaviour only: how fast the links are is the bench's to
//! report (docs/performance.md).

use std::process::Command;

#[test]
fn every_transport_place_and_payload_is_measured() {
    let dir = std::env::temp_dir().join(format!("uvs-bridge-bench-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("bridge.json");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/two-hosts.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_uvs-bridge-bench"))
        .args(["--samples", "10", "--config", config, "--json"])
        .arg(&json)
        .output()
        .expect("the bench runs");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    eprintln!("{text}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let rows = r["rows"].as_array().expect("rows");
    let mut places = vec![
        ("uvs-bus", "shared memory"),
        ("zenoh", "loopback"),
        ("tcp", "loopback"),
    ];
    match r["namespaces_skipped"].as_str() {
        None => places.extend([("zenoh", "namespaces"), ("tcp", "namespaces")]),
        Some(why) => eprintln!("SKIPPED (the namespace rows): {why}"),
    }
    let payloads = [
        ("64 B", Some(64)),
        ("640x480 raw", Some(640 * 480 * 3)),
        ("640x480 JPEG", None),
        ("1920x1080 raw", Some(1920 * 1080 * 3)),
        ("1920x1080 JPEG", None),
    ];
    assert_eq!(rows.len(), places.len() * payloads.len(), "{rows:?}");
    for (t, p) in &places {
        for (label, bytes) in payloads {
            let row = rows
                .iter()
                .find(|r| r["transport"] == *t && r["place"] == *p && r["payload"] == label)
                .unwrap_or_else(|| panic!("no row {t} {p} {label}"));
            assert_eq!(row["samples"], 10, "{row}");
            let (p50, p99) = (
                row["p50_us"].as_f64().unwrap(),
                row["p99_us"].as_f64().unwrap(),
            );
            assert!(0.0 < p50 && p50 <= p99, "{row}");
            let n = row["bytes"].as_u64().unwrap();
            match bytes {
                Some(b) => assert_eq!(n, b as u64, "{row}"),
                // A JPEG of the rendered scene at quality 90: far smaller than the raw frame.
                None => {
                    let raw = if label.starts_with("640") {
                        640 * 480 * 3
                    } else {
                        1920 * 1080 * 3
                    };
                    assert!(1_000 < n && n * 5 < raw, "{row}");
                }
            }
        }
    }
    let jpeg = r["jpeg"].as_array().expect("jpeg");
    assert_eq!(jpeg.len(), 2);
    for j in jpeg {
        assert!(j["encode_p50_us"].as_f64().unwrap() > 0.0, "{j}");
        assert!(j["decode_p50_us"].as_f64().unwrap() > 0.0, "{j}");
    }
}
