//! A visual gridworld whose cells are squares of plain colour, with no texture at all: no
//! detector finds a keypoint, and some cells differ only in hue. With the grid's fill-in and
//! the colour moments switched off, the global colour layout alone is what tells them apart. RLVC (threshold tests) and V-API (trees over the layout) both learn
//! an optimal policy, and the worker path gives the same models as the local executor.

use image::{Rgb, RgbImage};
use vcp_core::env::{Observation, Photo, TaskSpec, VisualGridworldParams};
use vcp_core::exec::{Executor, LocalExecutor};
use vcp_core::rlvc::{Feature, PerceptFeatures, RlvcParams};
use vcp_core::seed::Seed;
use vcp_core::vapi::VapiParams;
use vcp_core::vision::FeatureConfig;
use vcp_worker::InProcessExecutor;

const VIEW: u32 = 16;

/// The small preset (7 × 6 cells with its walls), each cell a plain square of its own colour.
/// With a photograph of exactly 7 × 6 views, cell (r, c)'s view is square (r, c) and nothing
/// else. Colours repeat their brightness: cells 2k and 2k + 1 have the same R + G + B.
fn task() -> VisualGridworldParams {
    let (columns, rows) = (7, 6);
    let mut photo = RgbImage::new(columns * VIEW, rows * VIEW);
    for (x, y, pixel) in photo.enumerate_pixels_mut() {
        let cell = (y / VIEW) * columns + x / VIEW;
        let level = (cell / 2 * 6) as u8;
        *pixel = if cell.is_multiple_of(2) {
            Rgb([level + 90, 40, 120])
        } else {
            Rgb([40, level + 90, 120])
        };
    }
    VisualGridworldParams {
        preset: "small".into(),
        photo: Photo::of_image("plain-colours.png", &photo),
        view: VIEW,
        ..VisualGridworldParams::default()
    }
}

/// Asserts that `act` chooses a shortest-path move in every non-goal cell.
fn assert_optimal_everywhere(learner: &str, act: &dyn Fn(Observation) -> usize) {
    let world = task().build().unwrap();
    let layout = world.layout();
    for s in (0..layout.n_states()).filter(|&s| !layout.is_goal(s)) {
        let action = act(Observation::Image(world.view_of(s).unwrap().clone()));
        assert!(
            layout.optimal_actions(s).contains(&action),
            "{learner}, cell {:?}: action {action} is not on a shortest path",
            layout.position(s)
        );
    }
}

/// The default features without local ones on plain views: no grid fill-in, grey descriptors.
fn layout_only() -> FeatureConfig {
    let mut config = FeatureConfig::default();
    config.dense.fill_below = 0;
    config.colour_weight = 0.0;
    config
}

fn rlvc(executor: &impl Executor) -> vcp_core::rlvc::RlvcRun {
    let spec = TaskSpec::VisualGridworld(task()).with_exploring_starts();
    let mut env = spec.build().unwrap();
    let params = RlvcParams {
        interactions: 1000,
        features: layout_only(),
        ..RlvcParams::default()
    };
    vcp_core::rlvc::learn(env.as_mut(), &params, Seed(7), executor, &mut |_| {}).unwrap()
}

fn vapi(executor: &impl Executor) -> vcp_core::vapi::VapiRun {
    let params = VapiParams {
        interactions: 1000,
        trees: 10,
        backups: 5,
        selection_episodes: 10,
        features: layout_only(),
        ..VapiParams::default()
    };
    let spec = TaskSpec::VisualGridworld(task());
    vcp_core::vapi::learn(&spec, &params, Seed(7), executor, &mut |_| {}).unwrap()
}

#[test]
fn plain_colour_views_have_no_local_feature_but_a_colour_layout() {
    let world = task().build().unwrap();
    let view = world.view_of(0).unwrap().clone();
    let percept = PerceptFeatures::of(&Observation::Image(view), &layout_only()).unwrap();
    assert_eq!(percept.descriptor_count(), 0);
    assert_eq!(percept.values().len(), 48);
}

#[test]
fn rlvc_solves_plain_colours_by_thresholds_and_the_wire_agrees() {
    let local = rlvc(&LocalExecutor::new(2).unwrap());
    let model = &local.model;
    assert!(
        model
            .classifier
            .features
            .iter()
            .all(|f| matches!(f, Feature::Below { .. }))
    );
    assert_optimal_everywhere("rlvc", &|o| {
        model.act(&PerceptFeatures::of(&o, &model.features).unwrap())
    });
    let wired = rlvc(&InProcessExecutor::new("plain-colours", 3).unwrap());
    assert_eq!(local.model, wired.model);
}

#[test]
fn vapi_solves_plain_colours_from_the_layout_and_the_wire_agrees() {
    let local = vapi(&LocalExecutor::new(2).unwrap());
    let model = &local.model;
    // Every view is one row: a blank descriptor, then the 48 values of its layout.
    assert_eq!(model.feature_dim, 128 + 48);
    assert_optimal_everywhere("vapi", &|o| model.act_on(&o).unwrap());
    let wired = vapi(&InProcessExecutor::new("plain-colours", 3).unwrap());
    assert_eq!(local.model, wired.model);
}
