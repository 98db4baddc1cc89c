//! The wiring of `main.rs` on a thread of the test, over `local::Service`: observations and
//! covariances joined by frame, the newest map, the constant attitude, and a covariance whose
//! frame is unknown refused (counted on the health topic).

use std::time::Duration;

use breadcrumb_camera_model::CameraMount;
use breadcrumb_fusion::service::{Attitude, estimate};
use breadcrumb_interfaces::topics::{
    ATTITUDE, COVARIANCES, Delivery, HEALTH, MARKER_MAP, OBSERVATIONS, POSE,
};
use breadcrumb_interfaces::{
    FusionStatus, MarkerMap, MarkerMapEntry, MarkerObservation, MarkerObservations, MarkerPose,
    ObservationCovariances, PredictedCovariance, Usability, VehicleAttitude,
};
use breadcrumb_node::testing::{InProcess, wait_for};
use iceoryx2_bb_container::vector::Vector as _;

use super::{Args, wiring};

const WITHIN: Duration = Duration::from_secs(10);
const LEVEL: &str = "constant:1,0,0,0";

fn map(version: u64, x_m: f64) -> MarkerMap {
    map_of(1, version, x_m)
}

fn map_of(epoch: u64, version: u64, x_m: f64) -> MarkerMap {
    let mut m = MarkerMap {
        epoch,
        version,
        ..MarkerMap::default()
    };
    let pose = MarkerPose {
        x_m,
        y_m: 0.2,
        z_m: 0.0,
        yaw_rad: 0.0,
    };
    let entry = MarkerMapEntry {
        id: 0,
        in_gripper: false.into(),
        pose,
    };
    m.markers.push(entry).expect("room for one");
    m
}

/// Fusion started in process on a level attitude, and a peer node to talk to it.
fn start() -> anyhow::Result<(
    InProcess,
    iceoryx2::node::Node<iceoryx2::prelude::local::Service>,
)> {
    start_on(LEVEL, 50)
}

/// Fusion on `attitude` (`ahrs` or a constant), waiting `wait_ms` for the attitude at a stamp.
fn start_on(
    attitude: &str,
    wait_ms: u64,
) -> anyhow::Result<(
    InProcess,
    iceoryx2::node::Node<iceoryx2::prelude::local::Service>,
)> {
    let args = Args {
        attitude: Attitude::parse(attitude).map_err(anyhow::Error::msg)?,
        alpha: 0.05,
        max_attitude_gap_ms: 100,
        attitude_wait_ms: wait_ms,
        camera: breadcrumb_node::args::CameraArg {
            file: None,
            mount: None,
        },
    };
    let node = InProcess::start("fusion", args, wiring)?;
    let peer = node.peer()?;
    Ok((node, peer))
}

fn frame(frame_seq: u64) -> (MarkerObservations, ObservationCovariances) {
    let mut obs = MarkerObservations {
        frame_seq,
        source_stamp_ns: 1_000 + frame_seq,
        ..MarkerObservations::default()
    };
    let seen = MarkerObservation {
        id: 0,
        position_camera_m: [0.05, -0.02, 1.1],
        orientation_camera: [1.0, 0.0, 0.0, 0.0],
        ..MarkerObservation::default()
    };
    obs.observations.push(seen).expect("room for one");
    let mut cov = ObservationCovariances {
        frame_seq,
        source_stamp_ns: obs.source_stamp_ns,
        ..ObservationCovariances::default()
    };
    let entry = PredictedCovariance {
        id: 0,
        usability: Usability::Usable.into(),
        lambda_max_m2: 4e-4,
        covariance_camera_m2: [[1e-4, 0.0, 0.0], [0.0, 2e-4, 0.0], [0.0, 0.0, 4e-4]],
        certainty: 0.9,
    };
    cov.entries.push(entry).expect("room for one");
    (obs, cov)
}

#[test]
fn a_frame_is_fused_against_the_newest_map_and_an_unknown_frame_refused() -> anyhow::Result<()> {
    let (node, peer) = start()?;
    let ns = node.namespace();
    let maps = MARKER_MAP.publisher(&peer, ns)?;
    let observations = OBSERVATIONS.publisher(&peer, ns)?;
    let covariances = COVARIANCES.publisher(&peer, ns)?;
    let poses = POSE.subscriber(&peer, ns)?;
    let health = HEALTH.subscriber(&peer, ns)?;

    // Version 3 then an older version 2: the newer one stays.
    maps.publish(map(3, 0.5))?;
    maps.publish(map(2, 9.0))?;
    let (obs, cov) = frame(7);
    observations.publish(obs.clone())?;
    // A covariance of a frame whose observations never came: refused, no pose.
    covariances.publish(frame(99).1)?;
    covariances.publish(cov.clone())?;
    let got = wait_for("a pose", WITHIN, || {
        Ok(poses.receive()?.map(Delivery::valid).transpose()?)
    })?;

    let level = Attitude::parse(LEVEL).map_err(anyhow::Error::msg)?;
    let mut want = estimate(
        &obs,
        &cov,
        Some(&map(3, 0.5)),
        &level,
        &CameraMount::downward(),
        100_000_000,
        0.05,
    );
    assert_eq!(got.status, FusionStatus::Ok);
    assert!(
        got.trace.fusion.received_ns > 0,
        "the fusion stage's span is stamped"
    );
    want.trace = got.trace;
    assert_eq!(got, want);
    assert!(poses.receive()?.is_none(), "one pose: none for frame 99");

    let dropped = wait_for(
        "a heartbeat counting the refused covariance",
        WITHIN,
        || {
            while let Some(h) = health.receive()? {
                let h = h.valid()?;
                let refused = h
                    .inputs
                    .iter()
                    .find(|i| i.topic.as_bytes_const() == COVARIANCES.name.as_bytes());
                if let Some(i) = refused
                    && i.dropped > 0
                {
                    return Ok(Some((i.received, i.dropped)));
                }
            }
            Ok(None)
        },
    )?;
    assert_eq!(dropped, (2, 1));
    node.stop()
}

#[test]
fn a_reset_store_is_followed_at_its_new_epoch_whatever_its_version() -> anyhow::Result<()> {
    let (node, peer) = start()?;
    let ns = node.namespace();
    let maps = MARKER_MAP.publisher(&peer, ns)?;
    let observations = OBSERVATIONS.publisher(&peer, ns)?;
    let covariances = COVARIANCES.publisher(&peer, ns)?;
    let poses = POSE.subscriber(&peer, ns)?;
    let level = Attitude::parse(LEVEL).map_err(anyhow::Error::msg)?;
    let fused_against = |frame_seq: u64, held: &MarkerMap| -> anyhow::Result<()> {
        let (obs, cov) = frame(frame_seq);
        observations.publish(obs.clone())?;
        covariances.publish(cov.clone())?;
        let got = wait_for("a pose", WITHIN, || {
            Ok(poses.receive()?.map(Delivery::valid).transpose()?)
        })?;
        let mut want = estimate(
            &obs,
            &cov,
            Some(held),
            &level,
            &CameraMount::downward(),
            100_000_000,
            0.05,
        );
        want.trace = got.trace;
        assert_eq!(got, want, "frame {frame_seq}");
        Ok(())
    };

    // A long-lived store far along, even at the last version there is ...
    let old = map_of(11, u64::MAX, 0.5);
    maps.publish(old.clone())?;
    fused_against(1, &old)?;
    // ... then the store is reset: a new epoch from version 1. Fusion takes it.
    let reset = map_of(12, 1, 1.5);
    maps.publish(reset.clone())?;
    fused_against(2, &reset)?;
    // Within the new store, an older version is still refused.
    maps.publish(map_of(12, 0, 9.0))?;
    fused_against(3, &reset)?;
    node.stop()
}

/// `frame` with its observation count overwritten by `len` (a hostile peer's sample: the count
/// is the last 8 bytes of the `StaticVec`, `#[repr(C)]`).
fn with_count(mut frame: MarkerObservations, len: u64) -> MarkerObservations {
    use breadcrumb_interfaces::MAX_OBSERVATIONS;
    use iceoryx2_bb_container::vector::StaticVec;
    let at = core::mem::offset_of!(MarkerObservations, observations)
        + size_of::<StaticVec<MarkerObservation, MAX_OBSERVATIONS>>()
        - size_of::<u64>();
    // SAFETY: `at` is the count's offset inside `frame` (the layout test of the interfaces
    // holds it to real bytes); a u64 is written where a u64 lies.
    unsafe {
        core::ptr::from_mut(&mut frame)
            .cast::<u8>()
            .add(at)
            .cast::<u64>()
            .write_unaligned(len);
    }
    frame
}

#[test]
fn a_hostile_frame_is_refused_counted_and_the_next_one_fused() -> anyhow::Result<()> {
    let (node, peer) = start()?;
    let ns = node.namespace();
    let maps = MARKER_MAP.publisher(&peer, ns)?;
    let observations = OBSERVATIONS.publisher(&peer, ns)?;
    let covariances = COVARIANCES.publisher(&peer, ns)?;
    let poses = POSE.subscriber(&peer, ns)?;
    let health = HEALTH.subscriber(&peer, ns)?;
    maps.publish(map(3, 0.5))?;

    // 33 observations claimed in a vector of 32: the runtime refuses it before fusion sees it.
    let (hostile, _) = frame(5);
    observations.publish(with_count(hostile, 33))?;
    let (obs, cov) = frame(6);
    observations.publish(obs)?;
    covariances.publish(cov)?;
    let got = wait_for("a pose", WITHIN, || {
        Ok(poses.receive()?.map(Delivery::valid).transpose()?)
    })?;
    assert_eq!((got.frame_seq, got.status), (6, FusionStatus::Ok.into()));
    assert!(node.is_running(), "fusion is still up");

    let (invalid, why) = wait_for("a heartbeat counting the refusal", WITHIN, || {
        while let Some(h) = health.receive()? {
            let h = h.valid()?;
            let input = h
                .inputs
                .iter()
                .find(|i| i.topic.as_bytes_const() == OBSERVATIONS.name.as_bytes());
            if let Some(i) = input
                && i.invalid > 0
            {
                return Ok(Some((i.invalid, i.last_invalid.to_string())));
            }
        }
        Ok(None)
    })?;
    assert_eq!(invalid, 1);
    assert!(
        why.contains("observations: 33 elements in a vector of capacity 32"),
        "{why}"
    );
    node.stop()
}

/// A yaw of `yaw_rad` about the world's vertical, as the AHRS sends it.
fn yawed(stamp_ns: u64, yaw_rad: f64) -> VehicleAttitude {
    let half = yaw_rad / 2.0;
    VehicleAttitude {
        stamp_ns,
        world_from_vehicle: [half.cos(), 0.0, 0.0, half.sin()],
    }
}

/// Fusion on the AHRS waiting `wait_ms`, with the map, one attitude sample `first` and frame 40
/// (stamp 1_040) sent: the ports to go on with, and the frame.
struct OnAhrs {
    node: InProcess,
    attitudes: breadcrumb_interfaces::topics::Publisher<
        iceoryx2::prelude::local::Service,
        VehicleAttitude,
        breadcrumb_interfaces::topics::MessageHeader,
    >,
    poses: breadcrumb_interfaces::topics::Subscriber<
        iceoryx2::prelude::local::Service,
        breadcrumb_interfaces::PoseEstimate,
        breadcrumb_interfaces::topics::MessageHeader,
    >,
    frame: (MarkerObservations, ObservationCovariances),
    /// The other publishers, kept: a publisher's samples go with it.
    _kept: Vec<Box<dyn std::any::Any>>,
    _peer: iceoryx2::node::Node<iceoryx2::prelude::local::Service>,
}

impl OnAhrs {
    fn start(wait_ms: u64, first: VehicleAttitude) -> anyhow::Result<Self> {
        let (node, peer) = start_on("ahrs", wait_ms)?;
        let ns = node.namespace();
        let maps = MARKER_MAP.publisher(&peer, ns)?;
        maps.publish(map(3, 0.5))?;
        let attitudes = ATTITUDE.publisher(&peer, ns)?;
        let poses = POSE.subscriber(&peer, ns)?;
        attitudes.publish(first)?;
        let frame = frame(40);
        let observations = OBSERVATIONS.publisher(&peer, ns)?;
        observations.publish(frame.0.clone())?;
        let covariances = COVARIANCES.publisher(&peer, ns)?;
        covariances.publish(frame.1.clone())?;
        Ok(Self {
            node,
            attitudes,
            poses,
            frame,
            _kept: vec![
                Box::new(maps),
                Box::new(observations),
                Box::new(covariances),
            ],
            _peer: peer,
        })
    }

    /// The pose, checked against the frame fused on an AHRS that had `samples`.
    fn expect(
        &self,
        samples: &[VehicleAttitude],
    ) -> anyhow::Result<breadcrumb_interfaces::PoseEstimate> {
        let got = wait_for("a pose", WITHIN, || {
            Ok(self.poses.receive()?.map(Delivery::valid).transpose()?)
        })?;
        let mut ahrs = Attitude::parse("ahrs").map_err(anyhow::Error::msg)?;
        for a in samples {
            assert!(ahrs.push(a.stamp_ns, a.world_from_vehicle));
        }
        let (obs, cov) = &self.frame;
        let mut want = estimate(
            obs,
            cov,
            Some(&map(3, 0.5)),
            &ahrs,
            &CameraMount::downward(),
            100_000_000,
            0.05,
        );
        want.trace = got.trace;
        assert_eq!(got, want);
        assert_eq!(got.status, FusionStatus::Ok);
        Ok(got)
    }
}

#[test]
fn a_frame_waits_for_the_attitude_after_its_stamp_so_its_pose_does_not_depend_on_arrival()
-> anyhow::Result<()> {
    // Frame 40 (stamp 1_040) comes after the only sample (stamp 1_000): it waits.
    let f = OnAhrs::start(2_000, yawed(1_000, 0.0))?;
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        f.poses.receive()?.is_none(),
        "no pose before the attitude at the frame's stamp is known"
    );
    // The sample after it comes: the pose is the one of the interpolated attitude, as if
    // both samples had been there from the start.
    f.attitudes.publish(yawed(1_080, 0.4))?;
    let got = f.expect(&[yawed(1_000, 0.0), yawed(1_080, 0.4)])?;
    assert!(
        got.trace.fusion.done_ns - got.trace.fusion.received_ns >= 300_000_000,
        "the fusion span holds the wait: {:?}",
        got.trace.fusion
    );
    f.node.stop()
}

#[test]
fn without_a_later_attitude_a_frame_goes_out_on_the_newest_once_its_wait_is_over()
-> anyhow::Result<()> {
    let f = OnAhrs::start(100, yawed(1_000, 0.2))?;
    f.expect(&[yawed(1_000, 0.2)])?;
    f.node.stop()
}
