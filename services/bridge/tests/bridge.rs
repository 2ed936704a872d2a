//! Two hosts on one machine, each with its own iceoryx2 prefix and its own `uvs-bridge`
//! process, linked by Zenoh over TCP on loopback: a camera host (a helper process that plays
//! the camera) and the main host (this test, playing the supervisor and the odometry). The
//! robot's truth and the run control cross to the camera host; the camera's readiness and its
//! frames come back, every pixel as sent, numbered as sent, with a bridge hop and their stamps
//! on this host's clock; `EXIT` ends both bridges cleanly.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use uvs_msg::{
    CONTROL_EXIT, Control, FrameHeader, Header, Ready, StageId, Truth, monotonic_ns, pixel_format,
    topic,
};

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper-ring.toml");
/// Where the helper learns its prefix.
const ROLE: &str = "UVS_BRIDGE_TEST_CAMERA_PREFIX";
const FRAMES: u64 = 10;

/// A free TCP port on loopback (bound, then released for the bridge to listen on).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port()
}

fn overrides(cam: u16, main: u16) -> Vec<String> {
    vec![
        "run.features=\"image\"".into(),
        "pipeline.hosts={ supervisor = \"main\", camera = \"cam\" }".into(),
        format!(
            "hosts={{ main = {{ endpoint = \"tcp/127.0.0.1:{main}\" }}, cam = {{ endpoint = \"tcp/127.0.0.1:{cam}\" }} }}"
        ),
    ]
}

fn bridge(host: &str, prefix: &str, set: &[String]) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_uvs-bridge"));
    c.args(["--config", CONFIG, "--prefix", prefix, "--host", host])
        .env("RUST_LOG", "uvs_bridge=info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for s in set {
        c.args(["--set", s]);
    }
    c.spawn().expect("uvs-bridge starts")
}

/// The pixels of frame `k`.
fn pattern(k: u64, len: usize) -> Vec<u8> {
    (0..len).map(|i| ((i as u64 + 7 * k) % 251) as u8).collect()
}

/// `text` without its terminal colour codes (`ESC [ … m`).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Kills what is left of a child and returns its stderr.
fn finish(mut child: Child, within: Duration) -> (Option<i32>, String) {
    let deadline = Instant::now() + within;
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s.code();
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    (status, err)
}

#[test]
fn frames_cross_from_the_camera_host_unchanged_with_their_stamps_on_this_hosts_clock() {
    let tag = std::process::id();
    let (cam_prefix, main_prefix) = (format!("brc{tag}"), format!("brm{tag}"));
    let set = overrides(free_port(), free_port());
    let scenario =
        uvs_config::Scenario::load(std::path::Path::new(CONFIG), &set).expect("valid config");
    let bus = uvs_bus::Bus::open(&main_prefix, "test").expect("node");
    let frames = bus
        .frame_subscriber(topic::FRAME, &uvs_service::frame_qos(&scenario))
        .expect("frames");
    let ready = bus
        .subscriber::<Ready>(topic::READY, &uvs_service::control_qos())
        .expect("ready");
    let control = bus
        .publisher::<Control>(topic::CONTROL, &uvs_service::control_qos())
        .expect("control");
    let truths = bus
        .publisher::<Truth>(topic::TRUTH, &uvs_service::data_qos(&scenario))
        .expect("truth");
    let main = bridge("main", &main_prefix, &set);
    let cam = bridge("cam", &cam_prefix, &set);
    let helper = Command::new(std::env::current_exe().expect("test binary"))
        .args(["--exact", "camera_host", "--ignored", "--nocapture"])
        .env(ROLE, &cam_prefix)
        .env("UVS_BRIDGE_TEST_SET", set.join("\n"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("helper starts");
    // The camera host says it is ready for run 0 once the first truth has reached it: the link
    // is then up both ways.
    let deadline = Instant::now() + Duration::from_secs(30);
    'up: loop {
        truths
            .send(Truth::new(
                Header::new(u64::MAX),
                0,
                [0.0; 2],
                0.0,
                [0.0; 2],
            ))
            .expect("send");
        while let Some(r) = ready.receive().expect("receive") {
            if r.stage == StageId::Camera as u32 && r.run == 0 {
                break 'up;
            }
        }
        assert!(
            Instant::now() < deadline,
            "the camera host never said it was ready"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let len = scenario.frame_geometry().byte_len().expect("geometry");
    let mut got = Vec::new();
    for k in 0..FRAMES {
        let mut h = Header::new(k);
        h.tick_ns = monotonic_ns();
        truths
            .send(Truth::new(h, 0, [k as f64, 0.0], 0.0, [0.0; 2]))
            .expect("send");
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(f) = frames.receive().expect("receive")
                && f.user_header().header.frame() == Some(k)
            {
                let now = monotonic_ns();
                let fh = *f.user_header();
                assert_eq!(f.payload(), &pattern(k, len)[..], "frame {k}: pixels");
                got.push((fh, now));
                break;
            }
            assert!(Instant::now() < deadline, "no frame {k}");
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    control.send(Control::exit(1)).expect("exit");
    let (main_status, main_err) = finish(main, Duration::from_secs(10));
    let (cam_status, cam_err) = finish(cam, Duration::from_secs(10));
    let (helper_status, helper_err) = finish(helper, Duration::from_secs(10));
    drop((frames, ready, control, truths, bus));
    let _ = uvs_bus::remove_run_files(&main_prefix);
    let _ = uvs_bus::remove_run_files(&cam_prefix);
    assert_eq!(main_status, Some(0), "main bridge: {main_err}");
    assert_eq!(cam_status, Some(0), "camera bridge: {cam_err}");
    assert_eq!(helper_status, Some(0), "camera host: {helper_err}");
    for (k, (fh, seen)) in got.iter().enumerate() {
        assert_eq!(fh.header.frame(), Some(k as u64));
        assert_eq!(
            fh.header.seq, k as u64,
            "numbered as the camera host sent it"
        );
        let hops = fh.header.hops();
        let bridge = hops.last().expect("hops");
        assert_eq!(bridge.stage, StageId::Bridge as u32, "{hops:?}");
        assert_eq!(hops[0].stage, StageId::Camera as u32, "{hops:?}");
        // One clock for both hosts here, so the offset is ~0 and every stamp is in order.
        assert!(fh.header.capture_ns <= bridge.recv_ns, "{fh:?}");
        assert!(bridge.recv_ns <= bridge.publish_ns && bridge.publish_ns <= *seen);
    }
    // The camera host's bridge measured the offset to this one: one clock, so within its bound,
    // and the bound is a loopback round trip.
    let logs = strip_ansi(&format!("{main_err}\n{cam_err}"));
    let offset = logs
        .lines()
        .find(|l| l.contains("clock offset"))
        .unwrap_or_else(|| panic!("no clock offset logged:\n{logs}"));
    let field = |name: &str| -> i64 {
        offset
            .split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{name}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} in {offset}"))
    };
    let (off, bound) = (field("offset_ns"), field("bound_ns"));
    assert!(off.abs() <= bound, "{offset}");
    assert!(bound < 5_000_000, "{offset}");
}

/// The camera host of the test above (started by it, with its prefix in the environment):
/// says it is ready for run 0 once a truth has arrived (until then, that it is up), then
/// answers each truth with a frame of a known pattern, until `EXIT`.
#[test]
#[ignore = "the camera host's process of the bridge test, started by it"]
fn camera_host() {
    let Ok(prefix) = std::env::var(ROLE) else {
        panic!("run by the bridge test only");
    };
    let set: Vec<String> = std::env::var("UVS_BRIDGE_TEST_SET")
        .expect("overrides")
        .lines()
        .map(String::from)
        .collect();
    let scenario =
        uvs_config::Scenario::load(std::path::Path::new(CONFIG), &set).expect("valid config");
    let bus = uvs_bus::Bus::open(&prefix, "camera").expect("node");
    let len = scenario.frame_geometry().byte_len().expect("geometry");
    let frames = bus
        .frame_publisher(topic::FRAME, len, &uvs_service::frame_qos(&scenario))
        .expect("frames");
    let ready = bus
        .publisher::<Ready>(topic::READY, &uvs_service::control_qos())
        .expect("ready");
    let control = bus
        .subscriber::<Control>(topic::CONTROL, &uvs_service::control_qos())
        .expect("control");
    let truths = bus
        .subscriber::<Truth>(topic::TRUTH, &uvs_service::data_qos(&scenario))
        .expect("truth");
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut linked = false;
    let mut last_ready = Instant::now() - Duration::from_secs(1);
    loop {
        if last_ready.elapsed() > Duration::from_millis(50) {
            last_ready = Instant::now();
            ready
                .send(Ready {
                    stage: StageId::Camera as u32,
                    instance: 0,
                    run: if linked { 0 } else { u64::MAX },
                    ready_ns: monotonic_ns(),
                })
                .expect("ready");
        }
        while let Some(t) = truths.receive().expect("receive") {
            linked = true;
            let k = t.header.tick;
            if k == u64::MAX {
                continue;
            }
            let mut loan = frames.loan(len).expect("loan");
            loan.payload_mut().copy_from_slice(&pattern(k, len));
            let g = scenario.frame_geometry();
            let mut h = Header::new(k);
            h.frame_seq = k;
            h.capture_ns = monotonic_ns();
            h.push_hop(StageId::Camera, h.capture_ns, monotonic_ns());
            *loan.user_header_mut() = FrameHeader {
                header: h,
                run: 0,
                width: g.width,
                height: g.height,
                stride: g.stride,
                format: pixel_format::RGB8,
                valid: 1,
                reserved: 0,
            };
            frames.send(loan).expect("send");
        }
        if std::iter::from_fn(|| control.receive().expect("receive"))
            .any(|c| c.command == CONTROL_EXIT)
        {
            return;
        }
        assert!(Instant::now() < deadline, "no EXIT came");
        std::thread::sleep(Duration::from_millis(2));
    }
}
