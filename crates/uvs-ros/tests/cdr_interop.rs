//! The messages' CDR bytes, byte for byte against those of an independent implementation:
//! Eclipse Cyclone DDS's Python binding (`scripts/fake_robot.py encode`, the same known
//! messages declared there from the ROS 2 `.msg` definitions), encoded here with the CDR
//! encoder RustDDS itself uses. Both ways: our bytes equal Cyclone's, and Cyclone's decode to
//! our messages.
//!
//! Needs Python 3 with `cyclonedds` (`UVS_PYTHON`, which scripts/test sets to the interpreter
//! it installed it for; else `python3`); without it the test prints SKIPPED and why.

use byteorder::LittleEndian;
use std::process::Command;
use uvs_ros::msg::{
    Header, Odometry, Point, Pose, PoseWithCovariance, Quaternion, Time, Twist,
    TwistWithCovariance, Vector3,
};

/// ROS 2's encapsulation header for plain little-endian CDR (XCDR1, what ROS 2 writes).
const CDR_LE: [u8; 4] = [0, 1, 0, 0];

fn known_twist() -> Twist {
    Twist {
        linear: Vector3 {
            x: 0.25,
            y: -0.5,
            z: 0.125,
        },
        angular: Vector3 {
            x: 1.0,
            y: -2.0,
            z: 1.5,
        },
    }
}

fn known_odometry() -> Odometry {
    Odometry {
        header: Header {
            stamp: Time {
                sec: 1234,
                nanosec: 567_890_123,
            },
            frame_id: "odom".into(),
        },
        child_frame_id: "base_link".into(),
        pose: PoseWithCovariance {
            pose: Pose {
                position: Point {
                    x: 1.5,
                    y: -2.25,
                    z: 0.0,
                },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.6,
                    w: 0.8,
                },
            },
            covariance: std::array::from_fn(|i| i as f64 * 0.5),
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: Vector3 {
                    x: 0.3,
                    y: 0.0,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: -0.2,
                },
            },
            covariance: std::array::from_fn(|i| i as f64 * 0.25),
        },
    }
}

fn encode<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    let mut bytes = CDR_LE.to_vec();
    bytes.extend(cdr_encoding::to_vec::<T, LittleEndian>(msg).expect("CDR"));
    bytes
}

fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> T {
    assert_eq!(bytes[..4], CDR_LE, "Cyclone's encapsulation");
    cdr_encoding::from_bytes::<T, LittleEndian>(&bytes[4..])
        .expect("Cyclone's bytes decode")
        .0
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

/// The two lines of `fake_robot.py encode`, or why there are none.
fn cyclone_bytes() -> Result<(String, String), String> {
    let python = std::env::var("UVS_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/fake_robot.py");
    let out = Command::new(&python)
        .args([script, "encode"])
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{python} {script} encode: {} ({})",
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let mut lines = text.lines().map(str::to_owned);
    match (lines.next(), lines.next()) {
        (Some(t), Some(o)) => Ok((t, o)),
        _ => Err(format!("two lines expected, got {text:?}")),
    }
}

#[test]
fn twist_and_odometry_encode_as_cyclone_dds_does() {
    let (twist, odometry) = match cyclone_bytes() {
        Ok(lines) => lines,
        Err(why) => {
            println!("SKIPPED: no Cyclone DDS peer: {why} (scripts/test installs it)");
            return;
        }
    };
    assert_eq!(hex(&encode(&known_twist())), twist, "Twist");
    assert_eq!(hex(&encode(&known_odometry())), odometry, "Odometry");
    // 4 + 6 × 8 bytes: nothing but the six doubles.
    assert_eq!(twist.len(), 2 * 52);
    assert_eq!(decode::<Twist>(&unhex(&twist)), known_twist());
    assert_eq!(decode::<Odometry>(&unhex(&odometry)), known_odometry());
}
