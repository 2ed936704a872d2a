//! A restarted estimator's warm state: its journal (what its stage took each tick, as the
//! `uvs::EstimatorInput` samples carry it, through a resume file) replayed through a fresh stage
//! gives the very state the lost process had: every later estimate is bit for bit the one the
//! uninterrupted stage gives. With the last ticks' frames lost (their odometry only), it is
//! still warm: its Ĵ stays within 20 % of the uninterrupted stage's, where a cold stage's is
//! more than 50 % off (it explores again from zero).

use std::path::Path;
use uvs_camera::DirectCamera;
use uvs_config::Scenario;
use uvs_controller::ControllerStage;
use uvs_core::delay::{Estimate, FrameFeatures, Method, OdometryReading};
use uvs_estimator::EstimatorStage;
use uvs_estimator::host::replay;
use uvs_latency::DelayLine;
use uvs_msg::{EstimatorInput, Header};
use uvs_odometry::OdometryStage;
use uvs_service::Resume;
use uvs_service::resume::JournalStep;

/// One tick's inputs to the estimator.
type Input = (Vec<FrameFeatures<2>>, OdometryReading<2>);

/// The paper's ring in closed loop for `ticks` ticks at h = 3, as the pipeline's stages run
/// it: every tick's inputs to the estimator and its estimate.
fn closed_loop(s: &Scenario, ticks: u64) -> (Vec<Input>, Vec<Estimate<2, 2>>) {
    let mut stage =
        EstimatorStage::new(s.compensator(Method::Paper).expect("config")).expect("stage");
    let mut odometry = OdometryStage::new(
        s.robot
            .plant
            .build(s.robot_start())
            .expect("a simulated plant"),
        s.odometry_noise(),
        1,
    );
    let mut camera = DirectCamera::new(
        s.camera_model().expect("camera"),
        s.camera.width,
        s.camera.height,
        s.noise.pixel_sigma_px,
        1,
    );
    let mut line = DelayLine::new(3);
    let controller = ControllerStage::new(s.controller);
    let path = s.target_path();
    let (mut inputs, mut estimates) = (Vec::new(), Vec::new());
    for k in 0..ticks {
        let seen = camera.observe(k, &odometry.truth().position, &path.position(k));
        let frames: Vec<FrameFeatures<2>> = line.push(seen).into_iter().collect();
        let reading = odometry.reading();
        let est = stage.step_frames(&frames, &reading, None);
        odometry.apply(&controller.step(&est).dp);
        inputs.push((frames, reading));
        estimates.push(est);
    }
    (inputs, estimates)
}

/// The resume file an estimator restarted after tick `upto` gets: its journal (through the
/// journal sample and the file), and the odometry of `missed` ticks after it.
fn resume(inputs: &[Input], upto: usize, missed: usize) -> Resume {
    let journal = inputs[..upto - missed]
        .iter()
        .map(|(frames, reading)| {
            JournalStep::of(&EstimatorInput::of(
                Header::new(reading.seq),
                0,
                reading,
                frames,
                None,
            ))
        })
        .collect();
    let lost = inputs[upto - missed..upto]
        .iter()
        .map(|(_, r)| (r.seq, [r.position.x, r.position.y]))
        .collect();
    let r = Resume {
        run: 0,
        method: Method::ALL
            .iter()
            .position(|&m| m == Method::Paper)
            .expect("paper") as u32,
        seed: 1,
        origin_ns: 0,
        robot: None,
        journal,
        missed: lost,
    };
    let path =
        std::env::temp_dir().join(format!("uvs-replay-{}-{upto}-{missed}", std::process::id()));
    r.write(&path).expect("write");
    let back = Resume::read(&path).expect("read");
    std::fs::remove_file(&path).expect("clean");
    back
}

fn scenario() -> Scenario {
    Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/paper-ring.toml"),
        &[],
    )
    .expect("paper config")
}

#[test]
fn a_replayed_journal_gives_the_lost_state_bit_for_bit() {
    let s = scenario();
    let (inputs, want) = closed_loop(&s, 100);
    // Restarted during exploration, while the fit window fills, and in steady servoing.
    for upto in [3usize, 12, 40, 80] {
        let mut stage =
            EstimatorStage::new(s.compensator(Method::Paper).expect("config")).expect("stage");
        let next = replay(&mut stage, &resume(&inputs, upto, 0));
        assert_eq!(next, upto as u64);
        for (k, (frames, reading)) in inputs.iter().enumerate().skip(upto) {
            let got = stage.step_frames(frames, reading, None);
            assert_eq!(
                got, want[k],
                "restarted after tick {upto}: tick {k} differs"
            );
        }
    }
}

#[test]
fn with_its_last_frames_lost_a_replayed_estimator_is_still_warm() {
    let s = scenario();
    let (inputs, want) = closed_loop(&s, 100);
    let mut stage =
        EstimatorStage::new(s.compensator(Method::Paper).expect("config")).expect("stage");
    // Ticks 75..80 came while it was down: their odometry, not their frames.
    let next = replay(&mut stage, &resume(&inputs, 80, 5));
    assert_eq!(next, 80);
    // A cold stage, started at tick 80 as a restart without its state would be, for contrast.
    let mut cold =
        EstimatorStage::new(s.compensator(Method::Paper).expect("config")).expect("stage");
    let off = |got: &Estimate<2, 2>, k: usize| {
        (got.jacobian - want[k].jacobian).norm() / want[k].jacobian.norm()
    };
    for (k, (frames, reading)) in inputs.iter().enumerate().skip(80) {
        let warm = off(&stage.step_frames(frames, reading, None), k);
        assert!(
            warm < 0.2,
            "tick {k}: the warm Ĵ is {warm} off the uninterrupted stage's"
        );
        let cold = off(&cold.step_frames(frames, reading, None), k);
        if k < 85 {
            assert!(cold > 0.5, "tick {k}: a cold stage's Ĵ only {cold} off");
        }
    }
}
