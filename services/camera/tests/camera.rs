//! The real `uvs-camera` binary under an isolated prefix renders, into shared memory, exactly the
//! bytes the in-process renderer makes for the same scene and seed (in lock-step, and in real
//! time, where it draws each background ahead of the exposure), and its direct features equal
//! the in-process projection.

use uvs_camera::{DirectCamera, ImageCamera};
use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_msg::{Features, Header, Truth, topic};
use uvs_testkit::{Harness, finish};

fn truth(k: u64) -> Truth {
    Truth::new(
        Header::new(k),
        0,
        [10.0 * k as f64, 300.0 + 3.0 * k as f64],
        0.0,
        [-50.0, 600.0 - k as f64],
    )
}

/// The camera binary rendering frames (with the paper config plus `overrides`), a subscriber
/// to its frames and a publisher of its truths.
fn rendering_camera(
    tag: &str,
    overrides: &[&str],
) -> (Harness, uvs_bus::FrameSubscriber, uvs_bus::Publisher<Truth>) {
    let mut all = vec!["run.features=\"image\""];
    all.extend_from_slice(overrides);
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), tag, &all);
    let s = &h.scenario;
    let frames = h
        .bus
        .frame_subscriber(topic::FRAME, &uvs_service::frame_qos(s))
        .expect("sub");
    let truths = h
        .bus
        .publisher::<Truth>(topic::TRUTH, &uvs_service::data_qos(s))
        .expect("pub");
    (h, frames, truths)
}

/// Tick `k`'s truth stamped with its odometry hop (the robot's tick at `tick_ns`), as the
/// odometry service sends it in real time.
fn truth_at(k: u64, tick_ns: u64) -> Truth {
    let mut t = truth(k);
    t.header
        .push_hop(uvs_msg::StageId::Odometry, tick_ns, uvs_msg::monotonic_ns());
    t
}

#[test]
fn rendered_frames_equal_the_in_process_renderer() {
    let (h, frames, truths) = rendering_camera("camf", &[]);
    let s = &h.scenario;
    let seed = 5;
    h.begin(0, Method::Paper, seed);
    let geometry = s.frame_geometry();
    let mut cam = ImageCamera::new(s.camera_model().expect("camera"), geometry, s.render, seed);
    let mut want = vec![0u8; geometry.byte_len().expect("geometry")];
    for k in 0..5u64 {
        let t = truth(k);
        truths.send(t).expect("send");
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let frame = loop {
            if let Some(f) = frames.receive().expect("receive") {
                break f;
            }
            assert!(std::time::Instant::now() < deadline, "no frame {k}");
            std::thread::sleep(std::time::Duration::from_micros(200));
        };
        cam.capture(&Vec2::from(t.robot), &Vec2::from(t.target), &mut want)
            .expect("render");
        let fh = frame.user_header();
        assert_eq!(fh.header.frame(), Some(k));
        assert!(fh.header.capture_ns > 0);
        assert_eq!(
            (fh.width, fh.height, fh.stride),
            (geometry.width, geometry.height, geometry.stride)
        );
        assert!(
            frame.payload() == want.as_slice(),
            "frame {k} differs from the renderer's"
        );
    }
    drop((frames, truths));
    finish(h);
}

#[test]
fn real_time_frames_drawn_ahead_equal_the_in_process_renderer_and_expose_on_the_clock() {
    // Slow periods: a debug build renders a 640×480 frame in milliseconds.
    let (period_ms, phase_ms, steps) = (60u64, 30u64, 6u64);
    let (h, frames, truths) = rendering_camera(
        "camr",
        &[
            "pipeline.mode=\"realtime\"",
            &format!("pipeline.period_ms={period_ms}"),
            &format!("pipeline.camera_period_ms={period_ms}"),
            &format!("pipeline.camera_phase_ms={phase_ms}"),
            &format!("run.steps={steps}"),
        ],
    );
    let s = &h.scenario;
    let seed = 3;
    h.begin(0, Method::Paper, seed);
    // The robot's ticks, each truth stamped with its odometry hop as the odometry service does.
    let ms = 1_000_000u64;
    let t0 = uvs_msg::monotonic_ns() + 20 * ms;
    let mut sent = Vec::new();
    let mut got = Vec::new();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    // Until the frame of the last tick (after which the camera stops).
    while got
        .last()
        .is_none_or(|(fh, _): &(uvs_msg::FrameHeader, _)| fh.header.frame() != Some(steps - 1))
    {
        assert!(std::time::Instant::now() < deadline, "{} frames", got.len());
        let now = uvs_msg::monotonic_ns();
        let k = sent.len() as u64;
        if k < steps && now >= t0 + k * period_ms * ms {
            let t = truth_at(k, t0 + k * period_ms * ms);
            truths.send(t).expect("send");
            sent.push(t);
        }
        while let Some(f) = frames.receive().expect("receive") {
            got.push((*f.user_header(), f.payload().to_vec()));
        }
        std::thread::sleep(std::time::Duration::from_micros(500));
    }
    let geometry = s.frame_geometry();
    let mut cam = ImageCamera::new(s.camera_model().expect("camera"), geometry, s.render, seed);
    let mut want = vec![0u8; geometry.byte_len().expect("geometry")];
    for (i, (fh, bytes)) in got.iter().enumerate() {
        // Exposure n (the publisher's number: an exposure a camera stalled by a busy machine
        // skipped is a number never sent, in its place) is due phase + n periods after the
        // robot's first tick, and shows the pose of the newest tick before it the camera has:
        // tick n (the clocks share their period), or an older one if this test sent tick n's
        // truth late. The frames rendered are the renderer's, in order.
        let n = fh.header.seq;
        assert!(i == 0 || n > got[i - 1].0.header.seq, "frame {i}: numbers");
        assert_eq!(
            fh.header.capture_ns,
            t0 + (phase_ms + n * period_ms) * ms,
            "frame {i} (exposure {n})"
        );
        let i = i as u64;
        let k = fh.header.frame().expect("a frame");
        assert!(k <= n, "frame {i} shows tick {k}, after its exposure {n}");
        let seen = fh.header.frame_seq;
        assert!(
            i == 0 || got[i as usize - 1].0.header.frame_seq <= seen,
            "frame {i} shows an older pose than the frame before"
        );
        let t = sent[k as usize];
        cam.capture(&Vec2::from(t.robot), &Vec2::from(t.target), &mut want)
            .expect("render");
        assert!(bytes == &want, "frame {i} differs from the renderer's");
    }
    drop((frames, truths));
    finish(h);
}

#[test]
fn a_camera_slower_than_its_clock_still_obeys_exit() {
    // A 1 ms clock: a debug build renders a 640×480 frame in far longer, so exposures are
    // always due; the camera must still get back to its control port.
    let (h, frames, truths) = rendering_camera(
        "cams",
        &[
            "pipeline.mode=\"realtime\"",
            "pipeline.period_ms=1",
            "pipeline.camera_period_ms=1",
            "pipeline.camera_phase_ms=0.5",
            "pipeline.latency.delay_ms=0",
        ],
    );
    h.begin(0, Method::Paper, 1);
    let t = truth_at(0, uvs_msg::monotonic_ns());
    truths.send(t).expect("send");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut seen = 0;
    while seen < 3 {
        assert!(std::time::Instant::now() < deadline, "{seen} frames");
        while frames.receive().expect("receive").is_some() {
            seen += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    drop((frames, truths));
    // Exits cleanly (not killed after the harness's 5 s).
    finish(h);
}

/// One frame as a subscriber sees it: (publisher number, capture time, the tick it shows, the
/// camera's publish time).
type Seen = (u64, u64, u64, u64);

/// Frames of a real-time camera (20 ms clock, a robot ticking every 5 ms) that is stopped
/// (SIGSTOP) for `stop_ms` after its first few exposures, with `overrides`, until ten frames
/// have come since it was resumed; and when it was resumed (SIGCONT).
fn frames_around_a_stall(tag: &str, overrides: &[&str], stop_ms: u64) -> (Vec<Seen>, u64) {
    use nix::sys::signal::{Signal, kill};
    use std::time::{Duration, Instant};
    let mut all = vec![
        "pipeline.mode=\"realtime\"",
        "pipeline.period_ms=5",
        "pipeline.camera_period_ms=20",
        "pipeline.camera_phase_ms=2.5",
        "pipeline.latency.delay_ms=0",
        "run.steps=100000",
        "camera.width=160",
        "camera.height=120",
    ];
    all.extend_from_slice(overrides);
    let (h, frames, truths) = rendering_camera(tag, &all);
    h.begin(0, Method::Paper, 1);
    let pid = nix::unistd::Pid::from_raw(h.pid() as i32);
    // The robot's clock, run by this test: tick k's truth at t0 + k × 5 ms, stamped so.
    let ms = 1_000_000u64;
    let t0 = uvs_msg::monotonic_ns();
    let mut ticks = 0u64;
    let mut got = Vec::new();
    let mut step = |got: &mut Vec<Seen>| {
        while uvs_msg::monotonic_ns() >= t0 + ticks * 5 * ms {
            truths
                .send(truth_at(ticks, t0 + ticks * 5 * ms))
                .expect("send");
            ticks += 1;
        }
        while let Some(f) = frames.receive().expect("receive") {
            let fh = f.user_header();
            got.push((
                fh.header.seq,
                fh.header.capture_ns,
                fh.header.frame().expect("a frame"),
                fh.header.hops().last().map_or(0, |h| h.publish_ns),
            ));
        }
        std::thread::sleep(Duration::from_micros(500));
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    while got.len() < 3 {
        assert!(
            Instant::now() < deadline,
            "{} frames before the stop",
            got.len()
        );
        step(&mut got);
    }
    kill(pid, Signal::SIGSTOP).expect("SIGSTOP");
    let resume = Instant::now() + Duration::from_millis(stop_ms);
    while Instant::now() < resume {
        step(&mut got);
    }
    let before = got.len();
    let resumed = uvs_msg::monotonic_ns();
    kill(pid, Signal::SIGCONT).expect("SIGCONT");
    while got.len() < before + 10 {
        assert!(
            Instant::now() < deadline,
            "{} frames after the stop",
            got.len() - before
        );
        step(&mut got);
    }
    drop((frames, truths));
    finish(h);
    // Every frame shows the newest tick at or before its exposure, as this test sent them.
    for &(_, capture, tick, _) in &got {
        let newest = (capture - t0) / (5 * ms);
        assert!(
            tick <= newest,
            "tick {tick} after an exposure at tick {newest}'s time"
        );
    }
    (got, resumed)
}

#[test]
fn a_stalled_camera_skips_to_the_present_exposure() {
    // A 300 ms stall: at least 15 exposures fall due while the camera cannot run (more if
    // this machine is busy). However long its frame queues (1 s here), it takes only the
    // newest MAX_BEHIND of them and skips the older, each a publisher number never sent (a gap
    // in its place, and a period of its clock), so the frames after the stall are fresh.
    // These hold however late any process runs: they are about the camera's own stamps.
    let period = 20_000_000u64;
    let (got, resumed) = frames_around_a_stall("camstall", &["pipeline.frame_queue_ms=1000"], 300);
    for w in got.windows(2) {
        assert!(w[1].0 > w[0].0, "publisher numbers {got:?}");
        assert_eq!(
            w[1].1 - w[0].1,
            (w[1].0 - w[0].0) * period,
            "a skipped exposure is a number and a period: {got:?}"
        );
        assert!(w[1].2 >= w[0].2, "never an older pose: {got:?}");
    }
    let skipped: u64 = got.windows(2).map(|w| w[1].0 - w[0].0 - 1).sum();
    let due = 300_000_000 / period - 1;
    let max_behind = uvs_camera::host::MAX_BEHIND;
    assert!(
        skipped >= due - max_behind,
        "skipped {skipped} of ≥ {due} exposures due in the stall: {got:?}"
    );
    // Published after the stall but exposed more than a period before its end: at most
    // MAX_BEHIND frames (the camera never works off a backlog of old exposures).
    let stale = got
        .iter()
        .filter(|f| f.3 >= resumed && f.1 + period < resumed)
        .count();
    assert!(
        stale as u64 <= max_behind,
        "{stale} old exposures sent after the stall: {got:?}"
    );
}

#[test]
fn a_service_runs_on_the_cpus_the_config_names() {
    let allowed = |pid: u32| {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .expect("Cpus_allowed_list")
            .trim()
            .to_owned()
    };
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-camera"),
        "camp",
        &["pipeline.cpus=[0]"],
    );
    assert_eq!(allowed(h.pid()), "0");
    finish(h);
    // Without the key the service keeps what it was started with.
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), "camq", &[]);
    assert_eq!(allowed(h.pid()), allowed(std::process::id()));
    finish(h);
}

/// `(rt_priority, policy)` of process `pid` (fields 40 and 41 of `/proc/PID/stat`; policy 1 is
/// `SCHED_FIFO`, 0 the normal scheduler).
fn scheduling(pid: u32) -> (u32, u32) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
    // Fields from the third on follow the command name's closing parenthesis.
    let fields: Vec<u32> = stat[stat.rfind(')').expect("comm") + 2..]
        .split_whitespace()
        .map(|f| f.parse().unwrap_or(0))
        .collect();
    (fields[40 - 3], fields[41 - 3])
}

#[test]
fn a_real_time_service_takes_the_fifo_priority_the_config_names() {
    // Whether this machine lets a process of ours take SCHED_FIFO at all: tried on a thread
    // of the test, which ends with it.
    let may = std::thread::spawn(|| uvs_service::take_fifo_priority(20))
        .join()
        .expect("probe thread");
    if let Err(e) = may {
        println!("SKIPPED: this process may not take SCHED_FIFO ({e})");
        return;
    }
    let realtime = [
        "pipeline.mode=\"realtime\"",
        "pipeline.fifo_priority={camera=20}",
    ];
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), "camf", &realtime);
    assert_eq!(scheduling(h.pid()), (20, 1), "SCHED_FIFO at 20");
    finish(h);
    // Another service's priority, or lock-step: the normal scheduler.
    for (tag, sets) in [
        (
            "camg",
            [
                "pipeline.mode=\"realtime\"",
                "pipeline.fifo_priority={odometry=20}",
            ],
        ),
        (
            "camh",
            [
                "pipeline.mode=\"lockstep\"",
                "pipeline.fifo_priority={camera=20}",
            ],
        ),
    ] {
        let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), tag, &sets);
        assert_eq!(
            scheduling(h.pid()),
            (0, 0),
            "{sets:?}: the normal scheduler"
        );
        finish(h);
    }
}

#[test]
fn direct_features_equal_the_in_process_projection() {
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-camera"), "camd", &[]);
    let s = &h.scenario;
    let qos = uvs_service::data_qos(s);
    let observed = h
        .bus
        .subscriber::<Features>(topic::OBSERVED, &qos)
        .expect("sub");
    let truths = h.bus.publisher::<Truth>(topic::TRUTH, &qos).expect("pub");
    let seed = 9;
    h.begin(0, Method::Paper, seed);
    let mut cam = DirectCamera::new(
        s.camera_model().expect("camera"),
        s.camera.width,
        s.camera.height,
        s.noise.pixel_sigma_px,
        seed,
    );
    for k in 0..20u64 {
        let t = truth(k);
        truths.send(t).expect("send");
        let got = h.recv(&observed);
        let want = cam.observe(k, &Vec2::from(t.robot), &Vec2::from(t.target));
        assert_eq!(got.to_frame(), Some(want), "tick {k}");
    }
    drop((observed, truths));
    finish(h);
}
