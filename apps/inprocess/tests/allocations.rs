//! No stage allocates per tick in steady state: the lock-step composition of camera (rendered
//! frames and directly projected features), latency, features, odometry, estimator and
//! controller runs ticks 100–149 without a single heap allocation (counted by dhat).

use uvs_camera::{DirectCamera, ImageCamera};
use uvs_config::Scenario;
use uvs_controller::ControllerStage;
use uvs_core::delay::{FrameFeatures, Method};
use uvs_estimator::EstimatorStage;
use uvs_features::FeatureExtractor;
use uvs_latency::DelayLine;
use uvs_odometry::OdometryStage;

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

const PAPER: &str = include_str!("../../../configs/paper-ring.toml");

#[test]
fn steady_state_ticks_allocate_nothing() {
    let _profiler = dhat::Profiler::builder().testing().build();
    let s = Scenario::from_toml(
        PAPER,
        &["run.steps=150".into(), "metrics.steady_to=149".into()],
    )
    .expect("valid");
    let camera = s.camera_model().expect("camera");
    let geometry = s.frame_geometry();
    for (method, image) in [
        (Method::Traditional, false),
        (Method::Paper, false),
        (Method::Tracking, false),
        (Method::Oracle, false),
        (Method::Paper, true),
    ] {
        {
            let seed = 4;
            let mut odo = OdometryStage::new(
                s.robot
                    .plant
                    .build(s.robot_start())
                    .expect("a simulated plant"),
                s.odometry_noise(),
                seed,
            );
            let mut direct =
                DirectCamera::new(camera.clone(), s.camera.width, s.camera.height, 0.5, seed);
            let mut render = ImageCamera::new(camera.clone(), geometry, s.render, seed);
            let mut extractor = FeatureExtractor::new(s.features);
            let mut frame = vec![0u8; geometry.byte_len().expect("geometry")];
            let mut line: DelayLine<FrameFeatures<2>> = DelayLine::new(s.delay());
            let mut est =
                EstimatorStage::new(s.compensator(method).expect("config")).expect("stage");
            let ctl = ControllerStage::new(s.controller);
            let path = s.target_path();
            let mut before = None;
            for k in 0..150u64 {
                if k == 100 {
                    before = Some(dhat::HeapStats::get().total_blocks);
                }
                let robot = odo.truth().position;
                let target = path.position(k);
                let seen = if image {
                    render.capture(&robot, &target, &mut frame).expect("render");
                    let d = extractor.extract(&geometry, &frame).expect("extract");
                    FrameFeatures {
                        seq: k,
                        robot: d.robot.ok().map(|d| d.centroid),
                        target: d.target.ok().map(|d| d.centroid),
                        arrival: None,
                    }
                } else {
                    direct.observe(k, &robot, &target)
                };
                let delivered = line.push(seen);
                let true_j = method
                    .is_oracle()
                    .then(|| camera.plane_jacobian(&robot))
                    .flatten();
                let e = est.step(delivered.as_ref(), &odo.reading(), true_j.as_ref());
                let cmd = ctl.step(&e);
                odo.apply(&cmd.dp);
            }
            let allocated = dhat::HeapStats::get().total_blocks - before.expect("measured");
            assert_eq!(
                allocated, 0,
                "{method}, image = {image}: {allocated} allocations in ticks 100-149"
            );
        }
    }
}
