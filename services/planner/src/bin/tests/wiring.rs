//! The wiring of `planner.rs` on a thread of the test, over `local::Service`: a request is
//! answered after its plan is published and written; a bad one is refused with its reason and
//! publishes nothing. (`tests/service.rs` runs the process.)

use std::time::Duration;

use breadcrumb_interfaces::topics::{PLAN, PLAN_REQUESTS};
use breadcrumb_interfaces::{PlanReplyStatus, PlanRequest, Slot};
use breadcrumb_node::testing::InProcess;
use breadcrumb_planner::Plan;
use iceoryx2_bb_container::vector::Vector as _;

use super::{Args, wiring};

const WITHIN: Duration = Duration::from_secs(30);

fn request(request_id: u64, cell_size_m: f64) -> PlanRequest {
    let mut r = PlanRequest {
        request_id,
        cell_size_m,
        coverage_radius_m: 1.5,
        seed: 7,
        refine: false.into(),
        ..PlanRequest::default()
    };
    let blocks: [Slot; 4] = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]];
    for b in blocks {
        r.blocks.push(b).expect("room for the blocks");
    }
    for m in [[0, -1, 0], [1, -1, 0]] {
        r.markers.push(m).expect("room for the markers");
    }
    r
}

#[test]
fn a_plan_is_published_and_written_before_the_answer_and_a_bad_request_refused()
-> anyhow::Result<()> {
    let out = tempfile::tempdir()?;
    let args = Args {
        out_dir: Some(out.path().to_owned()),
        calibration: None,
        camera: breadcrumb_node::args::CameraArg {
            file: None,
            mount: None,
        },
    };
    let node = InProcess::start("planner", args, wiring)?;
    let peer = node.peer()?;
    let plans = PLAN.subscriber(&peer, node.namespace())?;
    let client = PLAN_REQUESTS.client(&peer, node.namespace())?;

    let pending = client.request(request(1, 0.4))?;
    let reply = client.wait_reply_cloned(&pending, WITHIN)?;
    assert_eq!(reply.status, PlanReplyStatus::Planned, "{}", reply.reason);
    // Published before the answer: the plan is on the topic already.
    let sample = plans
        .receive()?
        .expect("the plan before its answer")
        .valid()?;
    assert_eq!(sample.user_header().plan_id, reply.plan_id);
    assert_eq!(sample.payload().len(), reply.action_count as usize);
    let file = out.path().join(format!("plan-{}.json", reply.plan_id));
    assert_eq!(
        Plan::from_file(&file)?.actions.len(),
        sample.payload().len()
    );
    drop(sample);

    let pending = client.request(request(2, 0.0))?;
    let refused = client.wait_reply_cloned(&pending, WITHIN)?;
    assert_eq!(refused.status, PlanReplyStatus::Invalid);
    assert!(
        refused.reason.to_string().contains("cell"),
        "{}",
        refused.reason
    );
    assert!(
        plans.receive()?.is_none(),
        "nothing published for a refusal"
    );
    node.stop()
}
