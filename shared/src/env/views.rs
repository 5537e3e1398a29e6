//! The views of a task's true states, with the actions that are optimal there: what a learner
//! would have to tell apart to act optimally everywhere. Learners never see this; it feeds the
//! check that runs before learning (`rlvc::check_views`) and the maps drawn after it.

use super::campus::HEADINGS;
use super::{EnvError, NavigationActions, TaskSpec};
use image::RgbImage;

/// Side of the lattice of navigation positions whose views are checked and mapped.
pub const NAVIGATION_LATTICE: usize = 20;

/// One true state's view.
#[derive(Debug, Clone)]
pub struct TrueView {
    /// The state as a person reads it: `row 2, column 3`, `x 0.125, y 0.675`, `library, north`.
    pub label: String,
    /// What the agent sees there.
    pub image: RgbImage,
    /// The actions that start a shortest path to the goal from there.
    pub optimal_actions: Vec<usize>,
}

/// The views of every non-goal state of a visual gridworld or a campus (each view a campus
/// shows of it), and of the points of a
/// [`NAVIGATION_LATTICE`]² lattice outside a navigation task's goal. `None` for tasks that are
/// not seen through images of a finite set of places.
pub fn true_views(spec: &TaskSpec) -> Result<Option<Vec<TrueView>>, EnvError> {
    match spec {
        TaskSpec::VisualGridworld(p) => {
            let env = p.build()?;
            let layout = env.layout();
            let mut views = Vec::new();
            for s in (0..layout.n_states()).filter(|&s| !layout.is_goal(s)) {
                let Some(image) = env.view_of(s) else {
                    continue;
                };
                let (row, column) = layout.position(s);
                views.push(TrueView {
                    label: format!("row {row}, column {column}"),
                    image: image.clone(),
                    optimal_actions: layout.optimal_actions(s),
                });
            }
            Ok(Some(views))
        }
        TaskSpec::Navigation(p) => {
            let env = p.build(NavigationActions::Moves)?;
            let n = NAVIGATION_LATTICE;
            let mut views = Vec::new();
            for i in 0..n {
                for j in 0..n {
                    let (x, y) = ((j as f64 + 0.5) / n as f64, (i as f64 + 0.5) / n as f64);
                    if p.goal.contains(x, y) {
                        continue;
                    }
                    views.push(TrueView {
                        label: format!("x {x:.3}, y {y:.3}"),
                        image: env.view_at(x, y),
                        optimal_actions: env.optimal_moves(x, y),
                    });
                }
            }
            Ok(Some(views))
        }
        TaskSpec::Campus(p) => {
            let env = p.build()?;
            let mut views = Vec::new();
            for (place, name) in env.place_names().iter().enumerate() {
                for (heading, heading_name) in HEADINGS.iter().enumerate() {
                    if env.distance(place, heading) == Some(0) {
                        continue;
                    }
                    let shown = env.views(place, heading);
                    for (k, image) in shown.iter().enumerate() {
                        views.push(TrueView {
                            label: if shown.len() == 1 {
                                format!("{name}, {heading_name}")
                            } else {
                                format!("{name}, {heading_name}, view {k}")
                            },
                            image: image.clone(),
                            optimal_actions: env.optimal_actions(place, heading),
                        });
                    }
                }
            }
            Ok(Some(views))
        }
        _ => Ok(None),
    }
}
