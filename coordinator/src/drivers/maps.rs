//! Maps of what a learned policy does over a task's views: the policy (arrows), the value (a
//! heat map) and, for learners with visual classes, the classes, over the grid of a visual
//! gridworld or over the photograph of a navigation task.

use crate::run_dir::RunDir;
use anyhow::Context;
use image::{Rgb, RgbImage};
use vcp_shared::env::{NavigationActions, TaskSpec, render};

/// What a learner makes of one view.
pub struct Reading {
    /// The visual class, for learners that have classes.
    pub class: Option<usize>,
    /// The greedy action, if the learner has one.
    pub action: Option<usize>,
    /// max_a Q(view, a).
    pub value: f64,
}

/// Writes `policy.png`, `value.png` and (when the readings have classes) `classes.png` for
/// grid and navigation tasks, and returns [places whose greedy action is optimal, places]: the
/// non-goal cells of a grid, or the points of the maps' 20×20 lattice outside a navigation
/// goal (a figure far less noisy than evaluation episodes, where one trap can cost 50 steps).
/// Other tasks get no maps.
pub fn write_maps(
    dir: &RunDir,
    task: &TaskSpec,
    read: &dyn Fn(&RgbImage) -> anyhow::Result<Reading>,
) -> anyhow::Result<Option<[usize; 2]>> {
    match task {
        TaskSpec::VisualGridworld(p) => {
            const CELL: u32 = 48;
            let env = p.build()?;
            let layout = env.layout();
            let mut readings = Vec::with_capacity(layout.n_states());
            for s in 0..layout.n_states() {
                let view = env.view_of(s).context("a state without a view")?;
                readings.push(read(view)?);
            }
            let views = |s: usize| env.view_of(s).cloned();
            let background = render::grid_background(layout, CELL, Some(&views));
            let policy: Vec<Option<usize>> = readings.iter().map(|r| r.action).collect();
            render::save_png(
                &render::grid_policy_map(layout, &policy, &background, CELL)?,
                &dir.path().join("policy.png"),
            )?;
            let values: Vec<f64> = readings.iter().map(|r| r.value).collect();
            render::save_png(
                &render::grid_value_map(layout, &values, CELL),
                &dir.path().join("value.png"),
            )?;
            if readings.iter().all(|r| r.class.is_some()) {
                let mut class_map = render::grid_background(layout, CELL, None);
                for (s, reading) in readings.iter().enumerate() {
                    let colour = class_colour(reading.class.unwrap_or(0));
                    let (row, column) = layout.position(s);
                    for dy in 1..CELL {
                        for dx in 1..CELL {
                            class_map.put_pixel(
                                column as u32 * CELL + dx,
                                row as u32 * CELL + dy,
                                colour,
                            );
                        }
                    }
                }
                render::save_png(&class_map, &dir.path().join("classes.png"))?;
            }
            let cells: Vec<usize> = (0..layout.n_states())
                .filter(|&s| !layout.is_goal(s))
                .collect();
            let optimal = cells
                .iter()
                .filter(|&&s| policy[s].is_some_and(|a| layout.optimal_actions(s).contains(&a)))
                .count();
            Ok(Some([optimal, cells.len()]))
        }
        TaskSpec::Navigation(p) => {
            let env = p.build(NavigationActions::Moves)?;
            let photo = env.photo().clone();
            let (w, h) = (f64::from(photo.width()), f64::from(photo.height()));
            let n = 20usize;
            let mut readings = Vec::with_capacity(n * n);
            // Arrows in blue where the move is optimal, in red where it is not.
            let (mut good_arrows, mut bad_arrows) = (Vec::new(), Vec::new());
            let [mut optimal, mut places] = [0, 0];
            for i in 0..n {
                for j in 0..n {
                    let (x, y) = ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64);
                    let reading = read(&env.view_at(x, y))?;
                    let is_optimal = reading
                        .action
                        .is_some_and(|a| env.optimal_moves(x, y).contains(&a));
                    if !p.goal.contains(x, y) {
                        places += 1;
                        optimal += usize::from(is_optimal);
                    }
                    if let Some(a) = reading.action {
                        let angle = render::move_angle(vcp_shared::env::Move::ALL[a.min(3)]);
                        let length = w.min(h) / n as f64 * 0.6;
                        let arrow = render::Arrow {
                            x: x * w - angle.cos() * length / 2.0,
                            y: y * h - angle.sin() * length / 2.0,
                            angle,
                            length,
                        };
                        if is_optimal || p.goal.contains(x, y) {
                            good_arrows.push(arrow);
                        } else {
                            bad_arrows.push(arrow);
                        }
                    }
                    readings.push(reading);
                }
            }
            let policy_map = render::draw_arrows(&photo, &good_arrows, Rgb([40, 90, 255]))?;
            render::save_png(
                &render::draw_arrows(&policy_map, &bad_arrows, Rgb([230, 20, 20]))?,
                &dir.path().join("policy.png"),
            )?;
            let values: Vec<f64> = readings.iter().map(|r| r.value).collect();
            render::save_png(
                &render::heat_overlay(&photo, &values, n, n, 0.6),
                &dir.path().join("value.png"),
            )?;
            if readings.iter().all(|r| r.class.is_some()) {
                let mut class_map = photo.clone();
                for (x, y, pixel) in class_map.enumerate_pixels_mut() {
                    let r = ((y as usize * n) / photo.height() as usize).min(n - 1);
                    let c = ((x as usize * n) / photo.width() as usize).min(n - 1);
                    let colour = class_colour(readings[r * n + c].class.unwrap_or(0));
                    for k in 0..3 {
                        pixel[k] = ((u16::from(pixel[k]) + 2 * u16::from(colour[k])) / 3) as u8;
                    }
                }
                render::save_png(&class_map, &dir.path().join("classes.png"))?;
            }
            Ok(Some([optimal, places]))
        }
        _ => Ok(None),
    }
}

/// The report line of [`write_maps`]'s count: cells of a grid, lattice points of a photograph.
pub fn optimal_actions_line(task: &TaskSpec, [good, all]: [usize; 2]) -> String {
    match task {
        TaskSpec::Navigation(_) => format!(
            "\npositions  {good} of {all} points of a 20×20 lattice outside the goal take an \
             optimal move"
        ),
        _ => format!("\ncells      {good} of {all} non-goal cells take an optimal action"),
    }
}

/// A distinct colour per class (golden-angle hues).
fn class_colour(class: usize) -> Rgb<u8> {
    let hue = (class as f64 * 137.508) % 360.0;
    let (s, v) = (0.65, 0.95);
    let c = v * s;
    let x = c * (1.0 - ((hue / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (hue / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let byte = |u: f64| ((u + m) * 255.0).round() as u8;
    Rgb([byte(r), byte(g), byte(b)])
}
