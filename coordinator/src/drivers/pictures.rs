//! Pictures every learner's run shares: the evaluation panel of `learning_curve.png` and
//! `summary.png` (the task, the learned policy and the learning curve side by side).

use crate::run_dir::RunDir;
use image::RgbImage;
use vcp_core::env::render::{self, Axis, Chart, Series};
use vcp_core::env::{EvaluationReport, TaskSpec, task_pictures};

/// Width and height of one panel of `learning_curve.png`.
pub const PANEL: (u32, u32) = (860, 420);

/// Writes `learning_curve.png` (the panels stacked) and returns its first panel alone, the
/// curve `summary.png` shows.
pub fn save_learning_curve(dir: &RunDir, panels: &[Chart]) -> anyhow::Result<RgbImage> {
    let (w, h) = PANEL;
    let all = render::charts(panels, w, h)?;
    render::save_png(&all, &dir.path().join("learning_curve.png"))?;
    if panels.len() == 1 {
        return Ok(all);
    }
    Ok(render::charts(&panels[..1], w, h)?)
}

/// The panel of evaluation success (left axis, %) and mean steps of the successful episodes
/// against the optimum from the same starts (right axis), one point per (x, evaluation).
pub fn evaluation_chart(title: String, x: Axis, points: &[(f64, &EvaluationReport)]) -> Chart {
    let success = points
        .iter()
        .map(|(x, e)| (*x, e.success_rate * 100.0))
        .collect();
    let steps = points
        .iter()
        .filter_map(|(x, e)| e.mean_steps.map(|m| (*x, m)))
        .collect();
    let optimum = points
        .iter()
        .filter_map(|(x, e)| e.mean_optimal_steps.map(|m| (*x, m)))
        .collect();
    Chart {
        title,
        x,
        left: Axis::percent("evaluation success (%)"),
        left_series: vec![Series::line("success", success)],
        right: Some((
            Axis::from_zero("steps per successful episode"),
            vec![
                Series::line("mean steps", steps),
                Series::dashed("optimum from the same starts", optimum),
            ],
        )),
    }
}

/// The picture of a task for a summary: its map, or what the agent sees at the start.
fn task_picture(task: &TaskSpec) -> anyhow::Result<Option<RgbImage>> {
    let mut pictures = task_pictures(task)?;
    let best = ["task", "start", "views"]
        .iter()
        .find_map(|name| pictures.iter().position(|(n, _)| n == name));
    Ok(best.map(|i| pictures.swap_remove(i).1))
}

/// Writes `summary.png`: the task, the learned policy (when the task has a map) and the
/// learning curve, side by side at one height.
pub fn write_summary(
    dir: &RunDir,
    task: &TaskSpec,
    policy: Option<&RgbImage>,
    curve: &RgbImage,
) -> anyhow::Result<()> {
    let task_image = task_picture(task)?;
    let mut parts: Vec<(&str, &RgbImage)> = Vec::new();
    if let Some(image) = &task_image {
        parts.push(("task", image));
    }
    if let Some(image) = policy {
        parts.push(("learned policy", image));
    }
    parts.push(("learning curve", curve));
    let summary = render::side_by_side(&parts, 420)?;
    render::save_png(&summary, &dir.path().join("summary.png"))?;
    Ok(())
}
