//! RLVC on the small visual gridworld: the learned policy is optimal from every cell.

use vcp_shared::env::{Observation, Photo, TaskSpec, VisualGridworldParams};
use vcp_shared::exec::LocalExecutor;
use vcp_shared::rlvc::{PerceptFeatures, RlvcParams, learn};
use vcp_shared::seed::Seed;

mod common;

fn task() -> VisualGridworldParams {
    VisualGridworldParams {
        preset: "small".into(),
        photo: Photo::Bundled("chelsea".into()),
        view: 64,
        ..VisualGridworldParams::default()
    }
}

fn params() -> RlvcParams {
    let mut params = RlvcParams {
        interactions: 1000,
        max_episode_steps: 20,
        ..RlvcParams::default()
    };
    // The default features (auto-calibrated DoG, dense fill-in, colour), at the examples' budget.
    params.features.max_keypoints = 60;
    params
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
    let world = task().build().unwrap();
    let layout = world.layout();
    for s in 0..layout.n_states() {
        if layout.is_goal(s) {
            continue;
        }
        let view = world.view_of(s).unwrap().clone();
        let percept = PerceptFeatures::of(&Observation::Image(view), &model.features).unwrap();
        let action = model.act(&percept);
        assert!(
            layout.optimal_actions(s).contains(&action),
            "cell {:?}: action {action} is not on a shortest path ({} classes, {} features)",
            layout.position(s),
            model.classifier.n_classes,
            model.classifier.features.len()
        );
    }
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
    let world = task.build().unwrap();
    let layout = world.layout();
    for s in (0..layout.n_states()).filter(|&s| !layout.is_goal(s)) {
        let view = world.view_of(s).unwrap().clone();
        let percept = PerceptFeatures::of(&Observation::Image(view), &run.model.features).unwrap();
        assert!(
            percept.descriptor_count() > 0,
            "the grid fills every flat view"
        );
        let action = run.model.act(&percept);
        assert!(
            layout.optimal_actions(s).contains(&action),
            "cell {:?}: action {action} ({} classes)",
            layout.position(s),
            run.model.classifier.n_classes
        );
    }
}
