//! What `vcp render` shows of a task before any learning: sample observations with their true
//! states, a picture of the task, and its reference optimal policy and values as maps.

use super::render::{self, Arrow, RenderError};
use super::{
    EnvError, Navigation, NavigationActions, Observation, TaskSpec, TrueState, sample_action,
};
use crate::seed::Seed;
use image::{Rgb, RgbImage};

/// One observation an agent would receive, with the true state it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Episode index.
    pub episode: usize,
    /// Step within the episode (0: after reset).
    pub step: usize,
    /// The observation.
    pub observation: Observation,
    /// The true state (not shown to learners).
    pub true_state: TrueState,
}

/// Observations of `episodes` short random walks of `steps` steps each.
pub fn sample_observations(
    spec: &TaskSpec,
    episodes: usize,
    steps: usize,
    seed: Seed,
) -> Result<Vec<Sample>, EnvError> {
    let mut env = spec.build()?;
    let space = env.action_space();
    let mut samples = Vec::new();
    for episode in 0..episodes {
        let episode_seed = seed.child(episode);
        let observation = env.reset(episode_seed);
        samples.push(Sample {
            episode,
            step: 0,
            observation,
            true_state: env.true_state(),
        });
        let mut pick = episode_seed.child("actions").rng();
        for step in 1..=steps {
            let Some(action) = sample_action(&space, &mut pick) else {
                break;
            };
            let outcome = env.step(&action)?;
            samples.push(Sample {
                episode,
                step,
                observation: outcome.observation,
                true_state: env.true_state(),
            });
            if outcome.terminated || outcome.truncated {
                break;
            }
        }
    }
    Ok(samples)
}

/// A campus's contact sheet: one row per place, its four headings left to right, each the
/// views shown of it side by side.
fn campus_sheet(p: &super::CampusParams) -> Result<RgbImage, EnvError> {
    let env = p.build()?;
    let names = env.place_names();
    let per_pose = p.shown_views_per_pose() as u32;
    let (w, h) = (p.view_width, p.view_height);
    // Views of one heading 1 pixel apart, headings 4 apart.
    let heading_width = per_pose * (w + 1) + 3;
    let mut sheet = RgbImage::from_pixel(
        4 * heading_width,
        names.len() as u32 * (h + 4),
        Rgb([255, 255, 255]),
    );
    for place in 0..names.len() {
        for heading in 0..4 {
            for (k, view) in env.views(place, heading).iter().enumerate() {
                image::imageops::overlay(
                    &mut sheet,
                    view,
                    i64::from(heading as u32 * heading_width + k as u32 * (w + 1)),
                    i64::from(place as u32 * (h + 4)),
                );
            }
        }
    }
    Ok(sheet)
}

/// Named pictures of a task: its map and, where the task has one, its reference optimal
/// policy (arrows) and values (heat map, negative steps to go).
pub fn task_pictures(spec: &TaskSpec) -> Result<Vec<(String, RgbImage)>, EnvError> {
    let draw = |e: RenderError| EnvError::Config(e.to_string());
    let mut pictures = Vec::new();
    match spec {
        TaskSpec::Gridworld(p) => {
            let env = p.build().map_err(|e| EnvError::Config(e.to_string()))?;
            grid_pictures(env.layout(), None, &mut pictures).map_err(draw)?;
        }
        TaskSpec::BinaryGridworld(p) => {
            let env = p.build()?;
            grid_pictures(env.layout(), None, &mut pictures).map_err(draw)?;
        }
        TaskSpec::VisualGridworld(p) => {
            let env = p.build()?;
            let views = |s: usize| env.view_of(s).cloned();
            grid_pictures(env.layout(), Some(&views), &mut pictures).map_err(draw)?;
        }
        TaskSpec::Navigation(p) => {
            let env = p.build(NavigationActions::Moves)?;
            navigation_pictures(&env, &mut pictures).map_err(draw)?;
        }
        TaskSpec::ContinuousNavigation(p) => {
            let env = p.build(NavigationActions::Heading)?;
            navigation_pictures(&env, &mut pictures).map_err(draw)?;
        }
        TaskSpec::Campus(p) => {
            pictures.push(("views".into(), campus_sheet(p)?));
            if let Some(test) = p.with_test_views() {
                pictures.push(("test_views".into(), campus_sheet(&test)?));
            }
        }
        TaskSpec::CarOnTheHill(p) => {
            let env = p.build()?;
            let start = p.start.unwrap_or([-0.5, 0.0]);
            let state = super::CarState {
                position: start[0],
                speed: start[1],
            };
            pictures.push(("start".into(), env.render(state)));
            // The reference policy over (p, s): blue pushes left, orange pushes right.
            let n = 120u32;
            let mut map = RgbImage::new(n, n);
            for (x, y, pixel) in map.enumerate_pixels_mut() {
                let s = super::CarState {
                    position: -1.0 + 2.0 * f64::from(x) / f64::from(n - 1),
                    speed: 3.0 - 6.0 * f64::from(y) / f64::from(n - 1),
                };
                *pixel = if env.reference_action(s) == 0 {
                    Rgb([40, 90, 200])
                } else {
                    Rgb([240, 150, 40])
                };
            }
            pictures.push((
                "reference_policy".into(),
                image::imageops::resize(&map, 360, 360, image::imageops::FilterType::Nearest),
            ));
        }
    }
    Ok(pictures)
}

/// The unit of the reference value maps.
const REFERENCE_UNIT: &str = "−(optimal steps to the goal)";

fn grid_pictures(
    layout: &super::GridLayout,
    views: Option<&dyn Fn(usize) -> Option<RgbImage>>,
    out: &mut Vec<(String, RgbImage)>,
) -> Result<(), RenderError> {
    const CELL: u32 = 40;
    let background = render::grid_background(layout, CELL, views);
    let policy: Vec<Option<usize>> = (0..layout.n_states())
        .map(|s| layout.optimal_actions(s).first().copied())
        .collect();
    let values: Vec<f64> = (0..layout.n_states())
        .map(|s| layout.distance(s).map_or(f64::NAN, |d| -f64::from(d)))
        .collect();
    out.push((
        "reference_policy".into(),
        render::grid_policy_map(layout, &policy, &background, CELL)?,
    ));
    out.push((
        "reference_value".into(),
        render::grid_value_map(layout, &values, CELL, REFERENCE_UNIT)?,
    ));
    out.push((
        "task".into(),
        render::mark_grid_ends(&background, layout, CELL)?,
    ));
    Ok(())
}

fn navigation_pictures(
    env: &Navigation,
    out: &mut Vec<(String, RgbImage)>,
) -> Result<(), RenderError> {
    let photo = env.photo().clone();
    let (w, h) = (f64::from(photo.width()), f64::from(photo.height()));
    let goal = env.params().goal;
    let mut task = photo.clone();
    for (x, y, pixel) in task.enumerate_pixels_mut() {
        let (u, v) = (f64::from(x) / w, f64::from(y) / h);
        if goal.contains(u, v) {
            pixel[1] = pixel[1].saturating_add(90);
        }
    }
    let n = 14usize;
    let mut arrows = Vec::new();
    let mut values = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let (x, y) = ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64);
            values.push(env.optimal_steps_from(x, y).map_or(f64::NAN, |d| -d));
            if goal.contains(x, y) {
                continue;
            }
            let angle = match env.optimal_action(x, y) {
                super::Action::Discrete(a) => render::move_angle(super::Move::ALL[a.min(3)]),
                super::Action::Continuous(v) => f64::from(v.first().copied().unwrap_or(0.0)),
            };
            let length = w.min(h) / n as f64 * 0.6;
            arrows.push(Arrow {
                x: x * w - angle.cos() * length / 2.0,
                y: y * h - angle.sin() * length / 2.0,
                angle,
                length,
            });
        }
    }
    let start = env.params().start;
    let mark = |picture: &RgbImage| render::mark_region_ends(picture, &goal, start);
    out.push((
        "reference_policy".into(),
        mark(&render::draw_arrows(&task, &arrows, Rgb([230, 20, 20]))?)?,
    ));
    let value_map = mark(&render::heat_overlay(&photo, &values, n, n, 0.6))?;
    out.push((
        "reference_value".into(),
        render::with_caption(
            &render::with_colour_bar(&value_map, render::finite_range(&values), REFERENCE_UNIT)?,
            &[render::navigation_starts_caption(start)],
        )?,
    ));
    out.push(("task".into(), mark(&task)?));
    Ok(())
}
