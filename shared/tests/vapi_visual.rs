//! V-API on the small visual gridworld: the learned policy is optimal from every cell, and the
//! same forests come out on any thread count.

use vcp_core::env::{TaskSpec, VisualGridworldParams};
use vcp_core::exec::LocalExecutor;
use vcp_core::policy::Policy;
use vcp_core::seed::Seed;
use vcp_core::vapi::{VapiParams, learn};

mod common;

use common::small_chelsea as task;

fn params() -> VapiParams {
    VapiParams {
        interactions: 1000,
        max_episode_steps: 20,
        trees: 20,
        k: Some(11),
        backups: 5,
        selection_episodes: 20,
        features: common::examples_features(),
        ..VapiParams::default()
    }
}

#[test]
fn vapi_learns_the_optimal_policy_of_the_small_visual_gridworld() {
    let spec = TaskSpec::VisualGridworld(task());
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(
        &spec,
        &params(),
        Seed::job(1).child("vapi"),
        &executor,
        &mut |_| {},
    )
    .unwrap();
    let model = &run.model;
    common::assert_optimal_everywhere(
        &task(),
        |view| model.act_on(&view).unwrap(),
        || {
            let changed: Vec<_> = run.iterations.iter().map(|i| i.changed_percepts).collect();
            format!("changed percepts per iteration {changed:?}")
        },
    );
    // Policy iteration ended because the policy stopped changing, not at the cap.
    assert_eq!(run.iterations.last().unwrap().changed_percepts, 0);
    // The model survives its wire form (what evaluation tasks carry to workers).
    let policy = Policy::Vapi(model.clone());
    let bytes = postcard::to_stdvec(&policy).unwrap();
    assert_eq!(postcard::from_bytes::<Policy>(&bytes).unwrap(), policy);
}

#[test]
fn vapi_gives_the_same_forests_on_any_thread_count() {
    let spec = TaskSpec::VisualGridworld(task());
    let params = VapiParams {
        interactions: 300,
        iterations: 2,
        backups: 2,
        trees: 4,
        ..params()
    };
    let run = |threads| {
        let executor = LocalExecutor::new(threads).unwrap();
        let run = learn(&spec, &params, Seed(5), &executor, &mut |_| {}).unwrap();
        postcard::to_stdvec(&run.model).unwrap()
    };
    assert_eq!(run(1), run(3));
}

#[test]
fn vapi_solves_a_gridworld_of_plain_colour_squares() {
    let task = VisualGridworldParams {
        photo: common::colour_squares(32),
        view: 32,
        ..task()
    };
    let executor = LocalExecutor::new(2).unwrap();
    let spec = TaskSpec::VisualGridworld(task.clone());
    let run = learn(&spec, &params(), Seed(2), &executor, &mut |_| {}).unwrap();
    common::assert_optimal_everywhere(
        &task,
        |view| run.model.act_on(&view).unwrap(),
        || "plain colour squares".to_owned(),
    );
}
