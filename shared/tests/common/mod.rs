//! Scenes and checks shared by the learners' visual tests.
// Each test file is its own crate and uses a part of this module.
#![allow(dead_code)]

use vcp_core::env::{Observation, Photo, VisualGridworldParams};
use vcp_core::vision::FeatureConfig;

/// A small valid Q-learning job, the starting point of the job-file tests' mistakes.
pub const MAZE_JOB: &str = r#"
name = "maze"
kind = "q-learning"
seed = 7

[task.gridworld]
layout = """
#####
#S.G#
#####
"""

[q_learning]
episodes = 50
discount = 0.9

[evaluation]
episodes = 10
"#;

/// The small visual gridworld over the bundled `chelsea` photograph, 64-pixel views.
pub fn small_chelsea() -> VisualGridworldParams {
    VisualGridworldParams {
        preset: "small".into(),
        photo: Photo::Bundled("chelsea".into()),
        view: 64,
        ..VisualGridworldParams::default()
    }
}

/// The default features (auto-calibrated DoG, dense fill-in, colour) at the examples' budget of
/// 60 keypoints a view.
pub fn examples_features() -> FeatureConfig {
    FeatureConfig {
        max_keypoints: 60,
        ..FeatureConfig::default()
    }
}

/// A photograph of plain colour squares, one per cell of the small layout (7 × 6 cells of
/// `view` pixels): no texture anywhere, so no view has an interest point.
pub fn colour_squares(view: u32) -> Photo {
    let level = |i: usize| [30u8, 140, 250][i % 3];
    let photo = image::RgbImage::from_fn(7 * view, 6 * view, |x, y| {
        // Consecutive cells get consecutive base-3 digits: the 16 free cells all differ.
        let cell = (y / view * 7 + x / view) as usize;
        image::Rgb([level(cell), level(cell / 3), level(cell / 9)])
    });
    Photo::of_image("colour-squares.png", &photo)
}

/// Asserts that `act` chooses a shortest-path move from the view of every non-goal cell of
/// `task`; `about` says what learned it, for the message.
pub fn assert_optimal_everywhere(
    task: &VisualGridworldParams,
    act: impl Fn(Observation) -> usize,
    about: impl Fn() -> String,
) {
    let world = task.build().unwrap();
    let layout = world.layout();
    for s in (0..layout.n_states()).filter(|&s| !layout.is_goal(s)) {
        let action = act(Observation::Image(world.view_of(s).unwrap().clone()));
        assert!(
            layout.optimal_actions(s).contains(&action),
            "cell {:?}: action {action} is not on a shortest path ({})",
            layout.position(s),
            about()
        );
    }
}
