//! Real camera sources behind `camera.source`:
//!
//! * `images`: the rendered PNGs of a run (`uvs sim --frames`) replayed give the live run's
//!   features, in process and through the pipeline in lock-step; JPEG files of them give
//!   features within the codec's error;
//! * `mjpeg`: `uvs camera-server` (the stand-in IP camera) feeding a real-time pipeline
//!   servos as the renderer does; the stream dropped and restored mid-run is reconnected, its
//!   gap counted, and the run completes; a stream full of garbage (truncated JPEGs, a wrong
//!   boundary, a 50 MB part, parts that are not JPEGs or not of the frame's size) is counted and
//!   skipped with warnings, never a crash (no part shows a marker: the robot never moves and
//!   the run fails for its start).

mod common;

use common::{CONFIG, REALTIME, late, off_band, tmp, uvs};
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The per-step rows of a steps.csv, as maps from column to text.
fn rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).expect("steps.csv");
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(str::to_owned))
                .collect()
        })
        .collect()
}

fn num(row: &std::collections::HashMap<String, String>, key: &str) -> Option<f64> {
    row.get(key).and_then(|v| v.parse().ok())
}

/// The largest difference between the observed features of two runs' rows (px), and how many
/// rows had features in both.
fn feature_difference(a: &Path, b: &Path) -> (f64, usize) {
    let (a, b) = (rows(a), rows(b));
    assert_eq!(a.len(), b.len());
    let mut worst: f64 = 0.0;
    let mut both = 0;
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x["frame_seq"], y["frame_seq"], "step {}", x["step"]);
        for key in ["obs_robot_u", "obs_robot_v", "obs_target_u", "obs_target_v"] {
            match (num(x, key), num(y, key)) {
                (Some(p), Some(q)) => {
                    worst = worst.max((p - q).abs());
                    both += 1;
                }
                (None, None) => {}
                (p, q) => panic!("step {}: {key} {p:?} against {q:?}", x["step"]),
            }
        }
    }
    (worst, both)
}

#[test]
fn a_folder_of_a_runs_rendered_frames_replayed_gives_its_features() {
    let dir = tmp("images");
    let frames = dir.join("frames");
    let live = dir.join("live");
    let common = [
        "--seeds",
        "1",
        "--method",
        "paper",
        "--set",
        "run.features=\"image\"",
    ];
    let mut args = vec!["sim", CONFIG];
    args.extend(common);
    args.extend([
        "--out",
        live.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    let o = uvs(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let folder = frames.join("paper-seed1");
    let pngs = std::fs::read_dir(&folder).expect("frames").count();
    assert_eq!(pngs, 100, "one PNG a tick");
    let source = format!(
        "camera.source={{kind=\"images\",dir=\"{}\"}}",
        folder.display()
    );
    // In process, and through the pipeline in lock-step.
    for (cmd, name) in [("sim", "replayed"), ("run", "piped")] {
        let out = dir.join(name);
        let mut args = vec![cmd, CONFIG];
        args.extend(common);
        args.extend(["--set", &source, "--out", out.to_str().unwrap()]);
        let o = uvs(&args);
        assert!(
            o.status.success(),
            "{cmd}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let (worst, both) = feature_difference(&live.join("steps.csv"), &out.join("steps.csv"));
        assert!(both > 300, "{both} features compared");
        assert!(
            worst <= 0.05,
            "{cmd}: features {worst} px from the live run's"
        );
        // PNG is lossless: the very run, byte for byte.
        assert_eq!(
            std::fs::read(live.join("steps.csv")).unwrap(),
            std::fs::read(out.join("steps.csv")).unwrap(),
            "{cmd}"
        );
    }
    // The same frames as JPEG files (quality 90): within the codec's error.
    let jpegs = dir.join("jpegs");
    std::fs::create_dir_all(&jpegs).unwrap();
    let geometry =
        uvs_core::image::FrameGeometry::packed(640, 480, uvs_core::image::PixelFormat::Rgb8);
    let mut pixels = vec![0u8; geometry.byte_len().unwrap()];
    let mut jpeg = Vec::new();
    for entry in std::fs::read_dir(&folder).unwrap() {
        let path = entry.unwrap().path();
        uvs_image_dir::read_file_into(
            &path,
            &geometry,
            &mut pixels,
            &mut Vec::new(),
            &mut Vec::new(),
        )
        .unwrap();
        uvs_jpeg::encode(&geometry, &pixels, 90, &mut jpeg).unwrap();
        let name = path.with_extension("jpg");
        std::fs::write(jpegs.join(name.file_name().unwrap()), &jpeg).unwrap();
    }
    let out = dir.join("from-jpeg");
    let source = format!(
        "camera.source={{kind=\"images\",dir=\"{}\"}}",
        jpegs.display()
    );
    let mut args = vec!["sim", CONFIG];
    args.extend(common);
    args.extend(["--set", &source, "--out", out.to_str().unwrap()]);
    let o = uvs(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The robot moves as the replayed features say, but the frames are the recorded ones:
    // compare each frame's features with the live run's.
    let (a, b) = (rows(&live.join("steps.csv")), rows(&out.join("steps.csv")));
    let mut worst: f64 = 0.0;
    let mut sum = 0.0;
    let mut n = 0;
    for (x, y) in a.iter().zip(&b) {
        for key in ["obs_robot_u", "obs_robot_v", "obs_target_u", "obs_target_v"] {
            if let (Some(p), Some(q)) = (num(x, key), num(y, key)) {
                worst = worst.max((p - q).abs());
                sum += (p - q).abs();
                n += 1;
            }
        }
    }
    assert!(n > 300, "{n}");
    eprintln!(
        "JPEG q90 frames: features {:.3} px from the live run's on average, {worst:.3} px at most ({n} coordinates)",
        sum / n as f64
    );
    assert!(sum / n as f64 <= 0.1, "mean {} px", sum / n as f64);
    assert!(worst <= 0.5, "worst {worst} px");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A free TCP port on loopback.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// A child process stopped (SIGINT, then SIGKILL) when dropped.
struct Stopped(Child);

impl Drop for Stopped {
    fn drop(&mut self) {
        let pid = nix::unistd::Pid::from_raw(self.0.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT);
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `uvs camera-server` for the pipeline under `prefix`, on `port`, once it serves.
fn camera_server(prefix: &str, port: u16) -> Stopped {
    let mut child = Command::new(env!("CARGO_BIN_EXE_uvs"))
        .args([
            "camera-server",
            REALTIME,
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--prefix",
            prefix,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("camera-server starts");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout"))
        .read_line(&mut line)
        .expect("camera-server says where it serves");
    assert!(line.starts_with("serving http://"), "{line}");
    Stopped(child)
}

/// `text` without its terminal colour codes.
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// What a real-time run on an MJPEG stream gave: summary.json, stderr, and its steps.csv.
struct StreamRun {
    summary: serde_json::Value,
    stderr: String,
    rows: Vec<std::collections::HashMap<String, String>>,
}

static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The run prefix of [`stream_run`]'s run `tag`.
fn stream_prefix(tag: &str) -> String {
    format!("mj{tag}{}", std::process::id())
}

/// `uvs run` (real time, rendered frames, `camera.source = mjpeg` on loopback `port`) with
/// `args`; `beside` runs while it does (it may start the stream's server).
fn stream_run(tag: &str, port: u16, args: &[&str], beside: impl FnOnce(&str)) -> StreamRun {
    stream_run_ending(tag, port, args, beside, 0)
}

/// [`stream_run`], `uvs run` ending with exit status `code`.
fn stream_run_ending(
    tag: &str,
    port: u16,
    args: &[&str],
    beside: impl FnOnce(&str),
    code: i32,
) -> StreamRun {
    // One real-time pipeline (and its camera) at a time: on 2 cores, more would each be late.
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = tmp(&format!("mjpeg-{tag}"));
    let prefix = stream_prefix(tag);
    let source = format!(
        "camera.source={{kind=\"mjpeg\",url=\"http://127.0.0.1:{port}/stream\",reconnect_ms=50,max_backoff_ms=400}}"
    );
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_uvs"));
    cmd.args([
        "run",
        REALTIME,
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
    ])
    .args(["--set", "run.features=\"image\"", "--set", &source])
    .args(args)
    .env("RUST_LOG", "info")
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    let mut run = cmd.spawn().expect("uvs run starts");
    let stderr = run.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut BufReader::new(stderr), &mut text);
        text
    });
    beside(&prefix);
    let status = run.wait().expect("uvs run ends");
    let stderr = strip_ansi(&reader.join().expect("stderr read"));
    assert_eq!(status.code(), Some(code), "uvs run: {status}\n{stderr}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    let rows = rows(&out.join("steps.csv"));
    let _ = std::fs::remove_dir_all(&out);
    StreamRun {
        summary,
        stderr,
        rows,
    }
}

#[test]
fn the_stand_in_ip_camera_servos_as_the_renderer_does() {
    let args = [
        "--seeds",
        "5",
        "--method",
        "traditional",
        "--method",
        "paper",
    ];
    let mut attempt = 1;
    let r = loop {
        let port = free_port();
        // The camera first, as an IP camera is: it attaches once the run is up.
        let tag = format!("servo{attempt}");
        let server = camera_server(&stream_prefix(&tag), port);
        let r = stream_run(&tag, port, &args, |_| {});
        drop(server);
        // The server outlived the run, looking for the next one: what it made under the
        // prefix goes.
        let _ = uvs_bus::remove_run_files(&stream_prefix(&tag));
        // A run off band is named and run again, as one that missed its ticks (`off_band`).
        match late(&r.summary).or_else(|| off_band(&r.summary)) {
            Some(why) if attempt < 3 => {
                eprintln!("this run does not count ({why}); once more");
                attempt += 1;
            }
            _ => break r,
        }
    };
    let steady = |m: &str| {
        r.summary["methods"][m]["steady_rms_mm"]
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    let (paper, traditional) = (steady("paper"), steady("traditional"));
    eprintln!("MJPEG stream: paper {paper:.2} mm, traditional {traditional:.1} mm");
    assert!(paper < 20.0, "paper {paper} mm\n{}", r.stderr);
    assert!(
        paper < traditional / 5.0,
        "paper {paper} mm, traditional {traditional} mm"
    );
    assert_eq!(r.summary["status"], "complete");
    assert!(r.stderr.contains("mjpeg stream 127.0.0.1"), "{}", r.stderr);
}

#[test]
fn a_stream_dropped_and_restored_mid_run_is_reconnected_and_the_run_completes() {
    let mut attempt = 1;
    let r = loop {
        let port = free_port();
        let r = stream_run(
            &format!("drop{attempt}"),
            port,
            &[
                "--seeds",
                "1",
                "--method",
                "paper",
                "--set",
                "run.steps=400",
            ],
            |prefix| {
                let server = camera_server(prefix, port);
                // Three seconds in (the run is 8 s), the camera goes away for one second.
                std::thread::sleep(Duration::from_secs(3));
                drop(server);
                std::thread::sleep(Duration::from_secs(1));
                let server = camera_server(prefix, port);
                // It stays until the run is over.
                std::thread::sleep(Duration::from_secs(6));
                drop(server);
                let _ = uvs_bus::remove_run_files(prefix);
            },
        );
        // The robot stands still through the stream's gap (no fresh frame, no fresh command):
        // only a tick the robot itself skipped makes the run not count.
        match skipped_ticks(&r.summary) {
            Some(why) if attempt < 3 => {
                eprintln!("this run does not count ({why}); once more");
                attempt += 1;
            }
            _ => break r,
        }
    };
    assert_eq!(r.summary["status"], "complete", "{}", r.stderr);
    assert!(r.stderr.contains("lost"), "{}", r.stderr);
    let back = r
        .stderr
        .lines()
        .find(|l| l.contains("back after"))
        .unwrap_or_else(|| panic!("no reconnection in the log:\n{}", r.stderr));
    eprintln!("{back}");
    // The gap is counted: the longest stretch of ticks that got no new frame.
    let seqs: Vec<Option<f64>> = r.rows.iter().map(|row| num(row, "frame_seq")).collect();
    let (mut longest, mut gap_end) = (0, 0);
    let mut run = 0;
    for (i, w) in seqs.windows(2).enumerate() {
        if w[1].is_some() && w[1] == w[0] {
            run += 1;
            if run > longest {
                (longest, gap_end) = (run, i + 1);
            }
        } else {
            run = 0;
        }
    }
    assert!(
        longest >= 40,
        "the stream's 1 s gap is {longest} ticks without a new frame"
    );
    // And the robot is back on the target after it: the gap left it hundreds of mm off (the
    // target moved on while it stood), the last 100 ticks are back within servoing error.
    let error = |row: &std::collections::HashMap<String, String>| {
        num(row, "workspace_err_mm").unwrap_or(f64::NAN)
    };
    let off = error(&r.rows[gap_end]);
    // A stall of the machine after the gap (CI once froze the stream for about 7 ticks, and the
    // robot stood 74 mm off for a moment) is the same thing on a small scale, so the tail is
    // judged by most of its ticks, not by its worst one.
    let mut tail: Vec<f64> = r.rows[r.rows.len() - 100..].iter().map(error).collect();
    tail.sort_by(f64::total_cmp);
    let (median, p80) = (tail[50], tail[80]);
    let series: Vec<String> = r
        .rows
        .iter()
        .step_by(10)
        .map(|row| {
            format!(
                "{}:{}:{:.1}",
                row["step"],
                row["frame_seq"],
                num(row, "workspace_err_mm").unwrap_or(f64::NAN)
            )
        })
        .collect();
    // Under two busy loops the tail's worst was 26 mm (its steady error 15–25 mm), 545 mm at
    // the gap's end.
    eprintln!(
        "error {off:.1} mm at the gap's end; in the last 100 ticks median {median:.1} mm, \
         80th percentile {p80:.1} mm, worst {:.1} mm",
        tail[99]
    );
    assert!(
        off > 200.0 && median < 25.0 && p80 < 40.0,
        "error {off} mm at the gap's end, last 100 ticks median {median} mm, 80th percentile \
         {p80} mm; step:frame:error {series:?}"
    );
}

/// Why a run did not keep its timing by its robot's own clock: a tick it skipped.
fn skipped_ticks(s: &serde_json::Value) -> Option<String> {
    s["runs"].as_array()?.iter().find_map(|r| {
        let truth = r["gaps"]["truth"].as_u64()?;
        (truth > 0).then(|| format!("seed {}: {truth} ticks skipped", r["seed"]))
    })
}

/// One part of a stream, stamped with its time of sending (`X-Timestamp`, as mjpg-streamer
/// does): the frames are numbered by when the camera sent them, not by when a reader that
/// stalled got to them.
fn part(out: &mut impl Write, boundary: &str, content_type: &str, body: &[u8], length: usize) {
    let _ = write!(
        out,
        "--{boundary}\r\nContent-Type: {content_type}\r\nContent-Length: {length}\r\nX-Timestamp: {}\r\n\r\n",
        uvs_mjpeg::format_timestamp(std::time::SystemTime::now())
    );
    let _ = out.write_all(body);
    let _ = out.write_all(b"\r\n");
}

/// A camera that serves a 640×480 grey JPEG at 50 Hz, and among those, every few frames, one
/// kind of garbage. Returns the server's thread; it ends when `stop` is set.
fn garbage_camera(
    port: u16,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", port)).expect("bind");
    listener.set_nonblocking(true).expect("nonblocking");
    std::thread::spawn(move || {
        use std::sync::atomic::Ordering;
        let g =
            uvs_core::image::FrameGeometry::packed(640, 480, uvs_core::image::PixelFormat::Rgb8);
        let mut good = Vec::new();
        uvs_jpeg::encode(&g, &vec![90u8; g.byte_len().unwrap()], 90, &mut good).unwrap();
        let small =
            uvs_core::image::FrameGeometry::packed(320, 240, uvs_core::image::PixelFormat::Rgb8);
        let mut wrong_size = Vec::new();
        uvs_jpeg::encode(
            &small,
            &vec![90u8; small.byte_len().unwrap()],
            90,
            &mut wrong_size,
        )
        .unwrap();
        let huge = vec![0xFFu8; 50 << 20];
        while !stop.load(Ordering::Relaxed) {
            let Ok((tcp, _)) = listener.accept() else {
                std::thread::sleep(Duration::from_millis(10));
                continue;
            };
            let _ = tcp.set_nonblocking(false);
            let mut out = std::io::BufWriter::new(tcp);
            let _ = write!(
                out,
                "HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=cam\r\n\r\n"
            );
            let mut i = 0u64;
            while !stop.load(Ordering::Relaxed) {
                i += 1;
                if i % 12 == 10 {
                    // A frame of the wrong size, alone and after two periods without one: the
                    // first of its tick, so it is decoded (and refused), not passed over as a
                    // second frame in a tick.
                    std::thread::sleep(Duration::from_millis(45));
                    part(&mut out, "cam", "image/jpeg", &wrong_size, wrong_size.len());
                } else {
                    part(&mut out, "cam", "image/jpeg", &good, good.len());
                }
                match i % 12 {
                    2 => part(
                        &mut out,
                        "cam",
                        "image/jpeg",
                        &good[..good.len() / 2],
                        good.len() / 2,
                    ),
                    4 => part(&mut out, "notcam", "image/jpeg", &good, good.len()),
                    6 if i < 20 => part(&mut out, "cam", "image/jpeg", &huge, huge.len()),
                    8 => part(&mut out, "cam", "text/html", b"<h1>login</h1>", 14),
                    _ => {}
                }
                if out.flush().is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    })
}

#[test]
fn garbage_on_the_stream_is_counted_and_skipped_never_a_crash() {
    let port = free_port();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let camera = garbage_camera(port, stop.clone());
    // No part shows a marker: the robot never moves, and the run fails for its start.
    let r = stream_run_ending(
        "garbage",
        port,
        &["--seeds", "1", "--method", "paper"],
        |_| {},
        1,
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    camera.join().expect("garbage camera");
    assert_eq!(r.summary["status"], "failed", "{}", r.stderr);
    assert!(
        r.summary["reason"]
            .as_str()
            .is_some_and(|w| w.contains("start did not complete")),
        "{}",
        r.summary["reason"]
    );
    assert_eq!(
        r.summary["faults"].as_array().map(Vec::len),
        Some(0),
        "the camera service did not fail: {}",
        r.summary["faults"]
    );
    for said in [
        "a JPEG cut short",
        "bytes that belong to no part",
        "a part over the size limit",
        "a part that is not a JPEG (Content-Type text/html)",
        "a frame skipped",
    ] {
        assert!(
            r.stderr.contains(said),
            "no {said:?} in the log:\n{}",
            r.stderr
        );
    }
    let counts = r
        .stderr
        .lines()
        .find(|l| l.contains("counts"))
        .unwrap_or_else(|| panic!("no counts:\n{}", r.stderr));
    eprintln!("{counts}");
    let field = |name: &str| -> u64 {
        counts
            .split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{name}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in {counts}"))
    };
    assert!(field("parts_skipped") >= 10, "{counts}");
    assert!(field("undecodable") >= 3, "{counts}");
    assert!(field("frames_sent") >= 50, "{counts}");
}

/// This machine has no video device: a V4L2 source is refused with its path (or, in a build
/// without the `v4l2` feature, with how to build it), and no run starts.
#[test]
fn a_v4l2_source_without_its_device_is_refused_naming_it() {
    let out = tmp("v4l2");
    let o = uvs(&[
        "run",
        REALTIME,
        "--seeds",
        "1",
        "--method",
        "paper",
        "--set",
        "run.features=\"image\"",
        "--set",
        "camera.source={kind=\"v4l2\",device=\"/dev/uvs-no-such-video\"}",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = strip_ansi(&String::from_utf8_lossy(&o.stderr));
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("built without the v4l2 feature")
            || err.contains("/dev/uvs-no-such-video: cannot open"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
