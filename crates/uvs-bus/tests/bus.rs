//! The bus in one process: typed samples and frames cross between two nodes of one run prefix,
//! the wait loop wakes on a send, and the run's files are gone afterwards.

use std::time::Duration;
use uvs_bus::{Bus, BusError, Flow, Qos, Stopped, WaitMode, remove_run_files, run_files, serve};
use uvs_msg::{FrameHeader, Header, Odometry};

fn prefix(name: &str) -> String {
    format!("t{}{name}", std::process::id())
}

#[test]
fn samples_and_frames_cross_and_nothing_is_left_behind() {
    let p = prefix("a");
    {
        let a = Bus::open(&p, "sender").expect("node");
        let b = Bus::open(&p, "receiver").expect("node");
        let qos = Qos::default();
        let sub = b
            .subscriber::<Odometry>("test/odo", &qos)
            .expect("subscriber");
        let publ = a
            .publisher::<Odometry>("test/odo", &qos)
            .expect("publisher");
        let msg = Odometry {
            header: Header::new(3),
            run: 1,
            position: [1.5, -2.0],
        };
        publ.send(msg).expect("send");
        let mut got = None;
        let stopped = serve::<BusError>(
            &[sub.listener()],
            WaitMode::Block,
            Duration::from_secs(1),
            || {
                got = sub.receive()?;
                Ok(if got.is_some() {
                    Flow::Stop
                } else {
                    Flow::Continue
                })
            },
        )
        .expect("serve");
        assert_eq!(stopped, Stopped::Done);
        assert_eq!(got, Some(msg));

        let fsub = b
            .frame_subscriber("test/frame", &qos)
            .expect("frame subscriber");
        let fpub = a
            .frame_publisher("test/frame", 1000, &qos)
            .expect("frame publisher");
        let mut loan = fpub.loan(640).expect("loan");
        loan.payload_mut()[10] = 77;
        *loan.user_header_mut() = FrameHeader {
            width: 640,
            valid: 1,
            ..Default::default()
        };
        fpub.send(loan).expect("send frame");
        let frame = fsub.receive().expect("receive").expect("a frame");
        assert_eq!(frame.payload().len(), 640);
        assert_eq!(frame.payload()[10], 77);
        assert_eq!(frame.user_header().width, 640);
        assert_eq!(frame.user_header().header.seq, 0);
        drop(frame);
        // Frames the publisher skipped are numbers never sent: the next frame is number 3.
        fpub.skip(2);
        fpub.send(fpub.loan(640).expect("loan"))
            .expect("send frame");
        let frame = fsub.receive().expect("receive").expect("a frame");
        assert_eq!(frame.user_header().header.seq, 3);
        // The same for samples.
        publ.skip(4);
        publ.send(msg).expect("send");
        assert_eq!(
            sub.receive()
                .expect("receive")
                .expect("a sample")
                .header
                .seq,
            5
        );
        assert!(
            !run_files(&p).is_empty(),
            "the run has files while it is up"
        );
    }
    remove_run_files(&p).expect("cleanup");
    assert_eq!(run_files(&p), Vec::<std::path::PathBuf>::new());
}

#[test]
fn bad_prefixes_are_rejected() {
    assert!(Bus::open("", "x").is_err());
    assert!(Bus::open("a/b", "x").is_err());
    assert!(Bus::open(&"x".repeat(40), "x").is_err());
}

#[test]
fn a_tap_attaches_to_an_existing_topic_without_its_config() {
    let p = prefix("tap");
    {
        let a = Bus::open(&p, "sender").expect("node");
        let probe = Bus::open(&p, "probe").expect("node");
        assert!(
            probe.tap::<Odometry>("test/none").expect("tap").is_none(),
            "no such topic"
        );
        let qos = Qos {
            buffer: 5,
            overflow: true,
            ..Qos::default()
        };
        let publ = a
            .publisher::<Odometry>("test/odo", &qos)
            .expect("publisher");
        let tap = probe
            .tap::<Odometry>("test/odo")
            .expect("tap")
            .expect("the topic exists");
        assert_eq!((tap.buffer(), tap.overflows()), (5, true));
        // An undrained tap on an overflowing topic never holds the publisher back: it keeps the
        // newest five.
        for k in 0..20 {
            publ.send(Odometry {
                header: Header::new(k),
                run: 0,
                position: [k as f64, 0.0],
            })
            .expect("send never blocks");
        }
        let mut ticks = Vec::new();
        while let Some(o) = tap.receive().expect("receive") {
            ticks.push(o.header.tick);
        }
        assert_eq!(ticks, (15..20).collect::<Vec<_>>());
        // The wrong type for a topic is refused, not misread.
        assert!(probe.tap::<FrameHeader>("test/odo").is_err());
    }
    remove_run_files(&p).expect("cleanup");
    assert_eq!(run_files(&p), Vec::<std::path::PathBuf>::new());
}
