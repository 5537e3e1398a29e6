//! RLVC on the small visual gridworld: the learned policy is optimal from every cell.

use vcp_core::env::{TaskSpec, VisualGridworldParams};
use vcp_core::exec::LocalExecutor;
use vcp_core::rlvc::{PerceptFeatures, RlvcParams, learn};
use vcp_core::seed::Seed;

mod common;

use common::small_chelsea as task;

fn params() -> RlvcParams {
    RlvcParams {
        interactions: 1000,
        max_episode_steps: 20,
        features: common::examples_features(),
        ..RlvcParams::default()
    }
}

#[test]
fn rlvc_learns_the_optimal_policy_of_the_small_visual_gridworld() {
    let spec = TaskSpec::VisualGridworld(task()).with_exploring_starts();
    let mut env = spec.build().unwrap();
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(
        env.as_mut(),
        &params(),
        Seed::job(1).child("rlvc"),
        &executor,
        &mut |_| {},
    )
    .unwrap();
    let model = &run.model;
    common::assert_optimal_everywhere(
        &task(),
        |view| model.act(&PerceptFeatures::of(&view, &model.features).unwrap()),
        || {
            format!(
                "{} classes, {} features",
                model.classifier.n_classes,
                model.classifier.features.len()
            )
        },
    );
    // The classifier is readable JSON listing its features' descriptors and its tree.
    let json = serde_json::to_value(&model.classifier).unwrap();
    assert!(
        json["features"][0]["descriptor"]
            .as_array()
            .is_some_and(|d| d.len() == model.features.feature_dim())
    );
    assert!(
        json["nodes"]
            .as_array()
            .is_some_and(|n| n.len() == 2 * model.classifier.n_classes - 1)
    );
}

#[test]
fn rlvc_solves_a_gridworld_of_plain_colour_squares() {
    let task = VisualGridworldParams {
        photo: common::colour_squares(32),
        view: 32,
        ..task()
    };
    let mut env = TaskSpec::VisualGridworld(task.clone())
        .with_exploring_starts()
        .build()
        .unwrap();
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(env.as_mut(), &params(), Seed(2), &executor, &mut |_| {}).unwrap();
    common::assert_optimal_everywhere(
        &task,
        |view| {
            let percept = PerceptFeatures::of(&view, &run.model.features).unwrap();
            assert!(
                percept.descriptor_count() > 0,
                "the grid fills every flat view"
            );
            run.model.act(&percept)
        },
        || format!("{} classes", run.model.classifier.n_classes),
    );
}
