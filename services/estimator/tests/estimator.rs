//! The real `uvs-estimator` binary under an isolated prefix gives, bit for bit, the estimates of
//! the in-process stage for the same features and odometry, for the paper's method and for the
//! oracle (which alone reads ground truth).

use uvs_camera::DirectCamera;
use uvs_controller::ControllerStage;
use uvs_core::delay::Method;
use uvs_estimator::EstimatorStage;
use uvs_latency::DelayLine;
use uvs_msg::{EstimateMsg, Features, Header, Odometry, Truth, topic};
use uvs_odometry::OdometryStage;
use uvs_testkit::{Harness, finish};

#[test]
fn estimates_equal_the_in_process_stage() {
    let h = Harness::start(env!("CARGO_BIN_EXE_uvs-estimator"), "est", &[]);
    let s = &h.scenario;
    let qos = uvs_service::data_qos(s);
    let estimates = h
        .bus
        .subscriber::<EstimateMsg>(topic::ESTIMATE, &qos)
        .expect("sub");
    let features = h
        .bus
        .publisher::<Features>(topic::FEATURES, &qos)
        .expect("pub");
    let odometry = h
        .bus
        .publisher::<Odometry>(topic::ODOMETRY, &qos)
        .expect("pub");
    let truths = h.bus.publisher::<Truth>(topic::TRUTH, &qos).expect("pub");
    let camera = s.camera_model().expect("camera");
    for (run, method) in [(0u64, Method::Paper), (1, Method::Oracle)] {
        let seed = 3;
        h.begin(run, method, seed);
        let mut odo = OdometryStage::new(
            s.robot
                .plant
                .build(s.robot_start())
                .expect("a simulated plant"),
            s.odometry_noise(),
            seed,
        );
        let mut eye = DirectCamera::new(
            camera.clone(),
            s.camera.width,
            s.camera.height,
            s.noise.pixel_sigma_px,
            seed,
        );
        let mut line = DelayLine::new(if method.sees_undelayed_frames() {
            0
        } else {
            s.delay()
        });
        let mut local = EstimatorStage::new(s.compensator(method).expect("config")).expect("stage");
        let controller = ControllerStage::new(s.controller);
        let path = s.target_path();
        for k in 0..60u64 {
            let robot = odo.truth().position;
            let target = path.position(k);
            let delivered = line.push(eye.observe(k, &robot, &target));
            let reading = odo.reading();
            let mut fh = Header::new(k);
            if let Some(d) = &delivered {
                fh.frame_seq = d.seq;
            }
            features
                .send(Features::from_frame(fh, run, delivered.as_ref()))
                .expect("send");
            odometry
                .send(Odometry {
                    header: Header::new(k),
                    run,
                    position: [reading.position.x, reading.position.y],
                })
                .expect("send");
            truths
                .send(Truth::new(
                    Header::new(k),
                    run,
                    [robot.x, robot.y],
                    0.0,
                    [target.x, target.y],
                ))
                .expect("send");
            let got = h.recv(&estimates).unpack();
            let true_j = method
                .is_oracle()
                .then(|| camera.plane_jacobian(&robot))
                .flatten();
            let want = local.step(delivered.as_ref(), &reading, true_j.as_ref());
            assert_eq!(got, want, "{method}, tick {k}");
            odo.apply(&controller.step(&want).dp);
        }
    }
    drop((estimates, features, odometry, truths));
    finish(h);
}
