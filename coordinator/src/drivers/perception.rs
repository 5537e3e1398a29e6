//! The check before learning that a job's features can tell its task's states apart
//! (`vcp_core::rlvc::check_views`): `perception.tsv` in the output folder, one warning line on
//! stderr when views have no feature or identical-looking views need different actions.

use crate::run_dir::RunDir;
use vcp_core::env::{TaskSpec, true_views};
use vcp_core::rlvc::{ViewCheck, check_views};
use vcp_core::seed::Seed;
use vcp_core::vision::FeatureConfig;

/// The detail file the check writes.
pub const PERCEPTION_FILE: &str = "perception.tsv";

/// Runs the check for tasks seen through images of finite places (`None` for the others),
/// writes [`PERCEPTION_FILE`] and warns on stderr.
pub fn check(
    task: &TaskSpec,
    config: &FeatureConfig,
    dir: &RunDir,
) -> anyhow::Result<Option<ViewCheck>> {
    let Some(views) = true_views(task)? else {
        return Ok(None);
    };
    let check = check_views(&views, config, Seed::job(0).child("perception"))
        .map_err(anyhow::Error::msg)?;
    dir.write(PERCEPTION_FILE, check.to_tsv(&views).as_bytes())?;
    let detail = dir.path().join(PERCEPTION_FILE);
    if let Some(line) = check.warning(&detail.display().to_string()) {
        crate::terminal::warn(&line);
    }
    Ok(Some(check))
}

/// The summary line of a check, for `report.txt` and `vcp render`.
pub fn summary_line(check: &ViewCheck) -> String {
    let conflicting = check.conflicting().count();
    format!(
        "perception {} views, {} without any feature; identical views: {} groups, \
         {conflicting} of them needing different actions",
        check.views,
        check.featureless.len(),
        check.identical.len(),
    )
}
