//! The real `uvs-camera` binary under an isolated prefix renders, into shared memory, exactly the
//! bytes the in-process renderer makes for the same scene and seed, and its direct features
//! equal the in-process projection.

use uvs_camera::{DirectCamera, ImageCamera};
use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_msg::{Features, Header, Truth, topic};
use uvs_testkit::{Harness, finish};

fn truth(k: u64) -> Truth {
    Truth {
        header: Header::new(k),
        run: 0,
        robot: [10.0 * k as f64, 300.0 + 3.0 * k as f64],
        heading: 0.0,
        target: [-50.0, 600.0 - k as f64],
    }
}

#[test]
fn rendered_frames_equal_the_in_process_renderer() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-camera"),
        "camf",
        &["run.features=\"image\""],
    );
    let s = &h.scenario;
    let frames = h
        .bus
        .frame_subscriber(topic::FRAME, &uvs_service::frame_qos(s))
        .expect("sub");
    let truths = h
        .bus
        .publisher::<Truth>(topic::TRUTH, &uvs_service::data_qos(s))
        .expect("pub");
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
