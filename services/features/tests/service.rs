//! The real `uvs-features` binary under an isolated prefix finds the rendered markers within
//! 0.05 px of their true projection, reading frames in shared memory, and counts and skips a
//! frame whose payload does not match its header.

use uvs_core::Vec2;
use uvs_core::delay::Method;
use uvs_msg::{Features, FrameHeader, Header, topic};
use uvs_sim::render::SceneRenderer;
use uvs_testkit::{Harness, finish};

#[test]
fn centroids_from_shared_memory_frames_are_sub_pixel_and_bad_frames_are_skipped() {
    let h = Harness::start(
        env!("CARGO_BIN_EXE_uvs-features"),
        "feat",
        &["run.features=\"image\"", "render.noise_sigma=0.0"],
    );
    let s = &h.scenario;
    let features = h
        .bus
        .subscriber::<Features>(topic::FEATURES, &uvs_service::data_qos(s))
        .expect("sub");
    let geometry = s.frame_geometry();
    let len = geometry.byte_len().expect("geometry");
    let frames = h
        .bus
        .frame_publisher(topic::FRAME_DELAYED, len, &uvs_service::frame_qos(s))
        .expect("pub");
    h.begin(0, Method::Paper, 1);
    let camera = s.camera_model().expect("camera");
    let mut renderer = SceneRenderer::new(camera.clone(), geometry, s.render, 1);
    let header = |k: u64| FrameHeader {
        header: {
            let mut h = Header::new(k);
            h.frame_seq = k;
            h
        },
        run: 0,
        width: geometry.width,
        height: geometry.height,
        stride: geometry.stride,
        format: FrameHeader::format_code(geometry.format),
        valid: 1,
        reserved: 0,
    };
    for k in 0..6u64 {
        let robot = Vec2::new(-100.0 + 40.0 * k as f64, 200.0 + 90.0 * k as f64);
        let target = Vec2::new(150.0, 800.0 - 50.0 * k as f64);
        let mut loan = frames.loan(len).expect("loan");
        renderer
            .render(&robot, &target, loan.payload_mut())
            .expect("render");
        *loan.user_header_mut() = header(k);
        frames.send(loan).expect("send");
        let got = h.recv(&features).to_frame().expect("a frame");
        assert_eq!(got.seq, k);
        for (pos, found) in [(robot, got.robot), (target, got.target)] {
            let truth = camera.project_plane(&pos).expect("in view");
            let c = found.expect("found");
            assert!((c - truth).norm() < 0.05, "tick {k}: {c} vs {truth}");
        }
    }
    // A frame whose payload is shorter than its header says.
    let mut loan = frames.loan(1000).expect("loan");
    *loan.user_header_mut() = header(6);
    frames.send(loan).expect("send");
    let got = h.recv(&features);
    assert_eq!(got.bad_frames, 1);
    let f = got.to_frame().expect("the frame is reported");
    assert_eq!((f.seq, f.robot, f.target), (6, None, None));
    drop((features, frames));
    finish(h);
}
