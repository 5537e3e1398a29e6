//! RLVC's tasks survive the wire: in-process workers give the model the local executor gives.

use vcp_shared::env::BinaryGridworldParams;
use vcp_shared::exec::LocalExecutor;
use vcp_shared::rlvc::{RlvcParams, learn};
use vcp_shared::seed::Seed;
use vcp_worker::InProcessExecutor;

#[test]
fn rlvc_gives_the_same_model_through_the_worker_path() {
    let params = RlvcParams {
        interactions: 2000,
        candidates_per_task: 3,
        ..RlvcParams::default()
    };
    let task = BinaryGridworldParams::default();
    let mut env = task.build().unwrap();
    let local = learn(
        &mut env,
        &params,
        Seed(4),
        &LocalExecutor::new(1).unwrap(),
        &mut |_| {},
    )
    .unwrap();
    let mut env = task.build().unwrap();
    let wired = learn(
        &mut env,
        &params,
        Seed(4),
        &InProcessExecutor::new("rlvc", 3).unwrap(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(local.model, wired.model);
    assert!(local.model.classifier.n_classes > 1);
}
