//! The real `uvs-latency` binary under an isolated prefix: it delays by exactly h ticks, emits
//! "no frame yet" for the first h, and keeps every payload byte.

use uvs_core::delay::Method;
use uvs_msg::{Features, FrameHeader, Header, topic};
use uvs_testkit::{Harness, finish};

fn pattern(k: u64, len: usize) -> Vec<u8> {
    (0..len)
        .map(|i| ((i as u64 * 7 + k * 13) % 251) as u8)
        .collect()
}

#[test]
fn frames_are_delayed_by_exactly_h_ticks_and_keep_every_byte() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-latency"),
        "latf",
        &["run.features=\"image\"", "run.delay_ticks=3"],
    );
    let qos = uvs_service::frame_qos(&h.scenario);
    let len = h.scenario.frame_geometry().byte_len().expect("geometry");
    let out = h
        .bus
        .frame_subscriber(topic::FRAME_DELAYED, &qos)
        .expect("sub");
    let input = h.bus.frame_publisher(topic::FRAME, len, &qos).expect("pub");
    h.begin(0, Method::Paper, 1);
    for k in 0..12u64 {
        send_frame(&input, k, &pattern(k, len), 1000 + k);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        let frame = loop {
            if let Some(f) = out.receive().expect("receive") {
                break f;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "no output for tick {k}"
            );
            std::thread::sleep(std::time::Duration::from_micros(200));
        };
        let fh = frame.user_header();
        assert_eq!(fh.header.tick, k);
        if k < 3 {
            assert_eq!(fh.valid, 0, "tick {k}: no frame yet");
            assert_eq!(fh.header.frame(), None);
            assert!(frame.payload().is_empty());
        } else {
            assert_eq!(fh.valid, 1);
            assert_eq!(fh.header.frame(), Some(k - 3));
            assert_eq!(
                fh.header.capture_ns,
                1000 + k - 3,
                "capture time travels unchanged"
            );
            assert!(
                frame.payload() == pattern(k - 3, len).as_slice(),
                "tick {k}: payload changed"
            );
            let hops = fh.header.hops();
            assert_eq!(
                hops.last().map(|x| x.stage),
                Some(uvs_msg::StageId::Latency as u32)
            );
        }
    }
    drop((out, input));
    finish(h);
}

#[test]
fn direct_features_are_delayed_too_and_the_oracle_gets_them_undelayed() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-latency"),
        "latd",
        &["run.delay_ticks=2"],
    );
    let qos = uvs_service::data_qos(&h.scenario);
    let out = h
        .bus
        .subscriber::<Features>(topic::OBSERVED_DELAYED, &qos)
        .expect("sub");
    let input = h
        .bus
        .publisher::<Features>(topic::OBSERVED, &qos)
        .expect("pub");
    for (run, method, delay) in [(0u64, Method::Traditional, 2u64), (1, Method::Oracle, 0)] {
        h.begin(run, method, 1);
        for k in 0..6u64 {
            let mut header = Header::new(k);
            header.frame_seq = k;
            let f = uvs_core::delay::FrameFeatures {
                seq: k,
                robot: Some(uvs_core::Vec2::new(k as f64 + 0.25, 1.0 / (k as f64 + 3.0))),
                target: None,
                arrival: None,
            };
            input
                .send(Features::from_frame(header, run, Some(&f)))
                .expect("send");
            let got = h.recv(&out);
            assert_eq!(got.header.tick, k);
            match k.checked_sub(delay) {
                None => assert_eq!(got.to_frame(), None),
                Some(s) => {
                    let g = got.to_frame().expect("a frame");
                    assert_eq!(g.seq, s);
                    assert_eq!(
                        g.robot,
                        Some(uvs_core::Vec2::new(s as f64 + 0.25, 1.0 / (s as f64 + 3.0)))
                    );
                }
            }
        }
    }
    drop((out, input));
    finish(h);
}

#[test]
fn real_time_releases_each_sample_its_delay_after_capture_and_drops_what_the_seed_says() {
    use uvs_latency::{Admission, TimedDelay, TimedDelayLine};
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-latency"),
        "latr",
        &[
            "pipeline.mode=\"realtime\"",
            "pipeline.latency.delay_ms=30",
            "pipeline.latency.jitter_ms=5",
            "pipeline.latency.drop=0.25",
        ],
    );
    let qos = uvs_service::data_qos(&h.scenario);
    let out = h
        .bus
        .subscriber::<Features>(topic::OBSERVED_DELAYED, &qos)
        .expect("sub");
    let input = h
        .bus
        .publisher::<Features>(topic::OBSERVED, &qos)
        .expect("pub");
    let seed = 9;
    h.begin(0, Method::Paper, seed);
    // The same line in process, with the same seed, says which samples come out and when.
    let ms = 1_000_000u64;
    let mut model = TimedDelayLine::new(
        TimedDelay {
            delay_ns: 30 * ms,
            jitter_ns: 5 * ms,
            drop: 0.25,
        },
        seed,
        64,
    );
    let n = 40u64;
    let mut due = Vec::new();
    for k in 0..n {
        let mut header = Header::new(k);
        header.frame_seq = k;
        header.capture_ns = uvs_msg::monotonic_ns();
        if let Admission::Due(t) = model.push(k, header.tick, header.capture_ns) {
            due.push((k, t));
        }
        let f = uvs_core::delay::FrameFeatures {
            seq: k,
            robot: Some(uvs_core::Vec2::new(k as f64, 0.5)),
            target: None,
            arrival: None,
        };
        input
            .send(Features::from_frame(header, 0, Some(&f)))
            .expect("send");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let mut got = Vec::new();
    while got.len() < due.len() {
        let f = h.recv(&out);
        let hop = *f.header.hops().last().expect("a latency hop");
        assert_eq!(hop.stage, uvs_msg::StageId::Latency as u32);
        got.push((f.header.frame().expect("a frame"), hop.publish_ns));
    }
    std::thread::sleep(std::time::Duration::from_millis(100));
    assert!(
        out.receive().expect("receive").is_none(),
        "more than admitted"
    );
    let dropped = n as usize - due.len();
    assert!(
        (2..=20).contains(&dropped),
        "{dropped} of {n} dropped at p = 0.25"
    );
    for ((seq, released), (want_seq, due_ns)) in got.iter().zip(&due) {
        assert_eq!(seq, want_seq, "the seed decides which samples are lost");
        assert!(
            released >= due_ns,
            "seq {seq} released {} ns before it was due",
            due_ns - released
        );
    }
    drop((out, input));
    finish(h);
}

/// Frame k of the test's 640×480 rgb8 pattern (`payload`), captured at `capture_ns`.
fn send_frame(input: &uvs_bus::FramePublisher, k: u64, payload: &[u8], capture_ns: u64) {
    let mut loan = input.loan_copy(payload).expect("loan");
    let mut header = Header::new(k);
    header.frame_seq = k;
    header.capture_ns = capture_ns;
    *loan.user_header_mut() = FrameHeader {
        header,
        run: 0,
        width: 640,
        height: 480,
        stride: 1920,
        format: uvs_msg::pixel_format::RGB8,
        valid: 1,
        reserved: 0,
    };
    input.send(loan).expect("send");
}

/// A burst of frames far faster than the camera's period (a stage that fell behind finds its
/// whole queue full at once) must not make it borrow more frames than the topic allows: it
/// holds what its line may hold, leaves the rest queued (the queue drops its oldest), and goes
/// on releasing in order; the service stays up.
#[test]
fn a_burst_of_frames_in_real_time_never_borrows_more_than_the_topic_allows() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-latency"),
        "latb",
        &[
            "pipeline.mode=\"realtime\"",
            "run.features=\"image\"",
            "pipeline.latency.delay_ms=30",
        ],
    );
    let qos = uvs_service::frame_qos(&h.scenario);
    let len = h.scenario.frame_geometry().byte_len().expect("geometry");
    let out = h
        .bus
        .frame_subscriber(topic::FRAME_DELAYED, &qos)
        .expect("sub");
    let input = h.bus.frame_publisher(topic::FRAME, len, &qos).expect("pub");
    h.begin(0, Method::Paper, 1);
    // Far more frames than the line holds (30 ms / 20 ms + 2) plus the queue (4), at once.
    let n = 3 * (qos.buffer as u64 + qos.borrowed as u64);
    let frames: Vec<Vec<u8>> = (0..=n).map(|k| pattern(k, len)).collect();
    for k in 0..n {
        send_frame(&input, k, &frames[k as usize], uvs_msg::monotonic_ns());
    }
    let mut seqs = Vec::new();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while std::time::Instant::now() < deadline {
        while let Some(f) = out.receive().expect("receive") {
            let seq = f.user_header().header.frame().expect("a frame");
            assert!(
                f.payload() == pattern(seq, len).as_slice(),
                "seq {seq}: payload changed"
            );
            seqs.push(seq);
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    assert!(!seqs.is_empty(), "nothing released");
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "order kept: {seqs:?}");
    assert_eq!(seqs.last(), Some(&(n - 1)), "the newest frame gets through");
    // Still serving: a frame sent now comes out too.
    send_frame(&input, n, &frames[n as usize], uvs_msg::monotonic_ns());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    loop {
        if let Some(f) = out.receive().expect("receive") {
            assert_eq!(f.user_header().header.frame(), Some(n));
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the service stopped");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    drop((out, input));
    finish(h);
}

#[test]
fn a_latency_stage_on_the_command_link_holds_commands_back_from_their_publish_time() {
    use uvs_msg::{CommandMsg, StageId};
    let h = Harness::start_with_args(
        env!("CARGO_BIN_EXE_uvs-latency"),
        "latl",
        &[
            "pipeline.mode=\"realtime\"",
            "pipeline.links={command={delay_ms=15.0}}",
        ],
        &["--link", "command"],
    );
    let qos = uvs_service::data_qos(&h.scenario);
    let out = h
        .bus
        .subscriber::<CommandMsg>(topic::COMMAND_DELAYED, &qos)
        .expect("sub");
    let input = h
        .bus
        .publisher::<CommandMsg>(topic::COMMAND, &qos)
        .expect("pub");
    h.begin(0, Method::Paper, 1);
    for k in 0..10u64 {
        let mut header = Header::new(k);
        let t = uvs_msg::monotonic_ns();
        header.push_hop(StageId::Controller, t, t);
        input
            .send(CommandMsg {
                header,
                run: 0,
                dp: [k as f64, -0.5],
            })
            .expect("send");
        let got = h.recv(&out);
        assert_eq!(got.header.tick, k, "in order, none lost");
        assert_eq!(got.dp, [k as f64, -0.5], "payload unchanged");
        let hops = got.header.hops();
        assert_eq!(hops.len(), 2);
        assert_eq!(hops[1].stage, StageId::Latency as u32);
        assert!(
            hops[1].publish_ns >= t + 15_000_000,
            "released {} ns after its publish",
            hops[1].publish_ns - t
        );
    }
    drop((out, input));
    finish(h);
}
