//! Maps of what a learned policy does over a task's views: the policy (arrows), the value (a
//! heat map) and, for learners with visual classes, the classes, over the grid of a visual
//! gridworld or over the photograph of a navigation task.

use crate::run_dir::RunDir;
use anyhow::Context;
use image::{Rgb, RgbImage};
use vcp_core::env::{NavigationActions, NavigationParams, TaskSpec, render, true_views};

/// What a learner makes of one view.
pub struct Reading {
    /// The visual class, for learners that have classes.
    pub class: Option<usize>,
    /// The greedy action, if the learner has one.
    pub action: Option<usize>,
    /// max_a Q(view, a).
    pub value: f64,
}

/// What [`write_maps`] drew.
pub struct Maps {
    /// [places whose greedy action is optimal, places].
    pub optimal: [usize; 2],
    /// The picture written to `policy.png`.
    pub policy: RgbImage,
}

/// What the colours of a learned `value.png` mean.
pub const VALUE_UNIT: &str = "max over actions of Q: expected discounted return";

/// Writes `policy.png`, `value.png` and (when the readings have classes) `classes.png` for
/// grid and navigation tasks, and returns with the policy picture [places whose greedy action
/// is optimal, places]: the non-goal cells of a grid, or the points of the maps' 20×20 lattice
/// outside a navigation goal (a figure far less noisy than evaluation episodes, where one trap
/// can cost 50 steps). Other tasks get no maps.
pub fn write_maps(
    dir: &RunDir,
    task: &TaskSpec,
    read: &dyn Fn(&RgbImage) -> anyhow::Result<Reading>,
) -> anyhow::Result<Option<Maps>> {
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
            let policy_map = render::grid_policy_map(layout, &policy, &background, CELL)?;
            render::save_png(&policy_map, &dir.path().join("policy.png"))?;
            let values: Vec<f64> = readings.iter().map(|r| r.value).collect();
            render::save_png(
                &render::grid_value_map(layout, &values, CELL, VALUE_UNIT)?,
                &dir.path().join("value.png"),
            )?;
            if readings.iter().all(|r| r.class.is_some()) {
                let mut class_map = render::grid_background(layout, CELL, None);
                let mut ids = Vec::with_capacity(readings.len());
                for (s, reading) in readings.iter().enumerate() {
                    let class = reading.class.unwrap_or(0);
                    let colour = class_colour(class);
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
                    ids.push(class_id_label(
                        class,
                        (column as u32 * CELL + CELL / 2) as i32,
                        (row as u32 * CELL + CELL / 2 + 4) as i32,
                        16,
                    ));
                }
                let marked = render::mark_grid_ends(&class_map, layout, CELL)?;
                let labelled = render::with_caption(
                    &render::draw_labels(&marked, &ids)?,
                    &[CLASSES_CAPTION.into(), render::ENDS_CAPTION.into()],
                )?;
                render::save_png(&labelled, &dir.path().join("classes.png"))?;
            }
            let cells: Vec<usize> = (0..layout.n_states())
                .filter(|&s| !layout.is_goal(s))
                .collect();
            let optimal = cells
                .iter()
                .filter(|&&s| policy[s].is_some_and(|a| layout.optimal_actions(s).contains(&a)))
                .count();
            Ok(Some(Maps {
                optimal: [optimal, cells.len()],
                policy: policy_map,
            }))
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
                        let angle = render::move_angle(vcp_core::env::Move::ALL[a.min(3)]);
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
            let mark = |picture: &RgbImage| render::mark_region_ends(picture, &p.goal, p.start);
            let ends_caption = render::navigation_starts_caption(p.start);
            let good = render::draw_arrows(&photo, &good_arrows, Rgb([40, 90, 255]))?;
            let policy_map = render::with_caption(
                &mark(&render::draw_arrows(
                    &good,
                    &bad_arrows,
                    Rgb([230, 20, 20]),
                )?)?,
                &[
                    "blue: an optimal move, red: not optimal".into(),
                    ends_caption.clone(),
                ],
            )?;
            render::save_png(&policy_map, &dir.path().join("policy.png"))?;
            // Inside the goal the episode has ended: no value there is a verdict.
            let values: Vec<f64> = readings
                .iter()
                .enumerate()
                .map(|(k, r)| {
                    let (x, y) = lattice_point(k, n);
                    if p.goal.contains(x, y) {
                        f64::NAN
                    } else {
                        r.value
                    }
                })
                .collect();
            write_navigation_values(dir, p, &photo, &values, n, VALUE_UNIT)?;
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
                // Ids only where a lattice cell is wide enough to hold one legibly.
                let cell = photo.width().min(photo.height()) / n as u32;
                let ids: Vec<render::Label> = if cell >= 18 {
                    (0..readings.len())
                        .map(|k| {
                            let (x, y) = lattice_point(k, n);
                            class_id_label(
                                readings[k].class.unwrap_or(0),
                                (x * w) as i32,
                                (y * h) as i32,
                                (cell / 2).clamp(9, 14),
                            )
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                let labelled = render::with_caption(
                    &mark(&render::draw_labels(&class_map, &ids)?)?,
                    &[CLASSES_CAPTION.into(), ends_caption],
                )?;
                render::save_png(&labelled, &dir.path().join("classes.png"))?;
            }
            Ok(Some(Maps {
                optimal: [optimal, places],
                policy: policy_map,
            }))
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

/// A campus's views whose greedy action starts a shortest path: [such views, views] over the
/// non-goal poses, for each set of views. Per view rather than per episode: an episode that
/// wanders still ends at the goal within its step cap.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct OptimalViews {
    /// Over the training views.
    pub training: [usize; 2],
    /// Over the views held out from learning, when the task has some.
    pub test: Option<[usize; 2]>,
}

/// [`OptimalViews`] of a campus; `None` for other tasks (grids and navigation have their maps).
pub fn campus_views_with_optimal_action(
    task: &TaskSpec,
    read: &dyn Fn(&RgbImage) -> anyhow::Result<Reading>,
) -> anyhow::Result<Option<OptimalViews>> {
    if !matches!(task, TaskSpec::Campus(_)) {
        return Ok(None);
    }
    let count = |spec: &TaskSpec| -> anyhow::Result<[usize; 2]> {
        let views = true_views(spec)?.unwrap_or_default();
        let mut optimal = 0;
        for view in &views {
            let action = read(&view.image)?.action;
            if action.is_some_and(|a| view.optimal_actions.contains(&a)) {
                optimal += 1;
            }
        }
        Ok([optimal, views.len()])
    };
    Ok(Some(OptimalViews {
        training: count(task)?,
        test: task.with_test_views().as_ref().map(count).transpose()?,
    }))
}

/// The line of `report.txt` for [`OptimalViews`].
pub fn optimal_views_line(views: &OptimalViews) -> String {
    let [good, all] = views.training;
    let mut line = format!("\nviews      {good} of {all} training views");
    if let Some([good, all]) = views.test {
        line.push_str(&format!(" and {good} of {all} test views"));
    }
    line.push_str(" of non-goal poses take an optimal action");
    line
}

/// What the numbers of `classes.png` are.
const CLASSES_CAPTION: &str = "each colour and number: the visual class the view falls in";

/// `value.png` of a navigation task: `values` over an `n`×`n` lattice of `photo` (NaN inside
/// the goal, where the episode has ended), the goal and starts marked, a colour bar of `unit`.
pub fn write_navigation_values(
    dir: &RunDir,
    p: &NavigationParams,
    photo: &RgbImage,
    values: &[f64],
    n: usize,
    unit: &str,
) -> anyhow::Result<()> {
    let value_map = render::mark_region_ends(
        &render::heat_overlay(photo, values, n, n, 0.6),
        &p.goal,
        p.start,
    )?;
    let caption = format!(
        "{} (terminal: not on the scale)",
        render::navigation_starts_caption(p.start)
    );
    render::save_png(
        &render::with_caption(
            &render::with_colour_bar(&value_map, render::finite_range(values), unit)?,
            &[caption],
        )?,
        &dir.path().join("value.png"),
    )?;
    Ok(())
}

/// The centre (x, y), as fractions of the picture's sides, of point `k` of an n × n lattice.
fn lattice_point(k: usize, n: usize) -> (f64, f64) {
    let (i, j) = (k / n, k % n);
    ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64)
}

/// A class id written at (x, y) on a white box, so it reads over any colour.
fn class_id_label(class: usize, x: i32, y: i32, size: u32) -> render::Label {
    render::Label {
        x,
        y,
        text: class.to_string(),
        size,
        colour: Rgb([0, 0, 0]),
        background: Some(Rgb([255, 255, 255])),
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
