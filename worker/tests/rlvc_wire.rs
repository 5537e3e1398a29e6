//! RLVC's tasks survive the wire: in-process workers give the model the local executor gives,
//! for bit percepts and for images with the default visual features.

use vcp_core::env::{BinaryGridworldParams, Photo, TaskSpec, VisualGridworldParams};
use vcp_core::exec::LocalExecutor;
use vcp_core::rlvc::{ExplorationKind, RlvcParams, SignificanceTest, learn};
use vcp_core::seed::Seed;
use vcp_core::vision::DetectorKind;
use vcp_worker::InProcessExecutor;

#[test]
fn rlvc_gives_the_same_model_through_the_worker_path() {
    for (test, exploration) in [
        (SignificanceTest::Welch, ExplorationKind::Uniform),
        // One scoring task per class (its actions as groups), from balanced draws.
        (SignificanceTest::FTest, ExplorationKind::Balanced),
    ] {
        let params = RlvcParams {
            interactions: 2000,
            candidates_per_task: 3,
            test,
            exploration,
            ..RlvcParams::default()
        };
        same_model_through_the_worker_path(&params);
    }
}

fn same_model_through_the_worker_path(params: &RlvcParams) {
    let params = params.clone();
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

#[test]
fn default_visual_features_give_the_same_model_through_the_worker_path() {
    // Auto-calibrated DoG, dense fill-in and colour moments: what every image task now uses.
    let mut params = RlvcParams {
        interactions: 400,
        ..RlvcParams::default()
    };
    params.features.max_keypoints = 40;
    let task = TaskSpec::VisualGridworld(VisualGridworldParams {
        photo: Photo::Bundled("chelsea".into()),
        view: 48,
        ..VisualGridworldParams::default()
    })
    .with_exploring_starts();
    let run = |wired: bool| {
        let mut env = task.build().unwrap();
        let seed = Seed(6);
        if wired {
            let executor = InProcessExecutor::new("rlvc-visual", 3).unwrap();
            learn(env.as_mut(), &params, seed, &executor, &mut |_| {}).unwrap()
        } else {
            learn(
                env.as_mut(),
                &params,
                seed,
                &LocalExecutor::new(1).unwrap(),
                &mut |_| {},
            )
            .unwrap()
        }
    };
    let (local, wired) = (run(false), run(true));
    assert_eq!(local.model, wired.model);
    // The model records the calibrated detector, so `vcp act` sees the same features.
    assert_eq!(local.model.features.detector, DetectorKind::Dog);
    assert!(local.model.classifier.n_classes > 1);
}
