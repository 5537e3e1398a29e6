//! Before learning: can the features tell the task's states apart at all?
//!
//! A learner over features can only act differently where the features differ. Views with no
//! local feature all look alike to it, and states whose views have identical features share one
//! action whatever is learned: if their optimal actions have nothing in common, no policy over
//! these features is optimal there. This check computes the features of every true state's view
//! (`env::true_views`) and reports both, so a user learns before a long run that the task, as
//! seen, cannot be solved, and where to look.

use super::PerceptFeatures;
use crate::env::{Observation, TrueView};
use crate::seed::Seed;
use crate::vision::FeatureConfig;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::fmt::Write as _;

/// States whose views have exactly the same features.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct IdenticalViews {
    /// The states, as [`TrueView::label`]s, in the task's order.
    pub states: Vec<String>,
    /// Whether one action is optimal in all of them (if not, no policy is optimal in all).
    pub share_an_optimal_action: bool,
}

/// What [`check_views`] found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewCheck {
    /// Views checked.
    pub views: usize,
    /// States whose view has no feature at all: no local feature and no colour layout.
    pub featureless: Vec<String>,
    /// Groups of two or more states with identical features.
    pub identical: Vec<IdenticalViews>,
    /// Local features of each view, in the task's order.
    #[serde(skip)]
    pub feature_counts: Vec<usize>,
    /// The index into `identical` of each view's group, if it is in one.
    #[serde(skip)]
    pub group_of: Vec<Option<usize>>,
}

/// Computes the features of every view under `config` and compares them. `detector = "auto"`
/// is calibrated on the views themselves (seeded by `seed`), as a learner calibrates it on its
/// first interactions.
pub fn check_views(
    views: &[TrueView],
    config: &FeatureConfig,
    seed: Seed,
) -> Result<ViewCheck, String> {
    let config = &config.calibrated_on(views.iter().map(|v| &v.image), seed);
    let digests: Vec<(usize, bool, blake3::Hash)> = views
        .par_iter()
        .map(|view| {
            let features = PerceptFeatures::of(&Observation::Image(view.image.clone()), config)
                .map_err(|e| e.to_string())?;
            let bytes = postcard::to_stdvec(&features)
                .map_err(|e| format!("cannot encode the features of {}: {e}", view.label))?;
            // The colour layout is a feature too: a flat view is not blind with it.
            let blind = features.descriptor_count() == 0 && features.values().is_empty();
            Ok((features.descriptor_count(), blind, blake3::hash(&bytes)))
        })
        .collect::<Result<_, String>>()?;

    let mut members: HashMap<blake3::Hash, Vec<usize>> = HashMap::new();
    for (i, (_, _, digest)) in digests.iter().enumerate() {
        members.entry(*digest).or_default().push(i);
    }
    // Groups in the order of their first state, so the report reads in the task's order.
    let mut groups: Vec<&Vec<usize>> = members.values().filter(|m| m.len() > 1).collect();
    groups.sort_by_key(|m| m[0]);

    let mut group_of = vec![None; views.len()];
    let identical = groups
        .iter()
        .enumerate()
        .map(|(g, states)| {
            for &s in states.iter() {
                group_of[s] = Some(g);
            }
            let first = &views[states[0]].optimal_actions;
            let share_an_optimal_action = first
                .iter()
                .any(|a| states.iter().all(|&s| views[s].optimal_actions.contains(a)));
            IdenticalViews {
                states: states.iter().map(|&s| views[s].label.clone()).collect(),
                share_an_optimal_action,
            }
        })
        .collect();
    Ok(ViewCheck {
        views: views.len(),
        featureless: digests
            .iter()
            .zip(views)
            .filter(|((_, blind, _), _)| *blind)
            .map(|(_, view)| view.label.clone())
            .collect(),
        identical,
        feature_counts: digests.iter().map(|(count, _, _)| *count).collect(),
        group_of,
    })
}

impl ViewCheck {
    /// Groups of identical views with no optimal action in common.
    pub fn conflicting(&self) -> impl Iterator<Item = &IdenticalViews> {
        self.identical
            .iter()
            .filter(|group| !group.share_an_optimal_action)
    }

    /// One line for the terminal when something is wrong, `None` when every view has features
    /// and no identical views need different actions. `where_to_look` names the detail file.
    pub fn warning(&self, where_to_look: &str) -> Option<String> {
        let conflicting: Vec<_> = self.conflicting().collect();
        if self.featureless.is_empty() && conflicting.is_empty() {
            return None;
        }
        let mut line = String::from("warning: ");
        if !self.featureless.is_empty() {
            let _ = write!(
                line,
                "{} of {} views have no feature",
                self.featureless.len(),
                self.views
            );
        }
        if !conflicting.is_empty() {
            if !self.featureless.is_empty() {
                line.push_str("; ");
            }
            let states: usize = conflicting.iter().map(|g| g.states.len()).sum();
            let first = &conflicting[0].states;
            let mut shown = first[..first.len().min(3)].join(" = ");
            if first.len() > 3 {
                shown.push_str(" = …");
            }
            let _ = write!(
                line,
                "{} group{} of identical-looking views ({states} states; {shown}) need \
                 different actions, so no policy over these features is optimal there",
                conflicting.len(),
                if conflicting.len() == 1 { "" } else { "s" },
            );
        }
        let _ = write!(line, " (see {where_to_look})");
        Some(line)
    }

    /// A tab-separated table, one row per view: state, local features, identical group,
    /// optimal actions.
    pub fn to_tsv(&self, views: &[TrueView]) -> String {
        let mut table = String::from("state\tlocal features\tidentical group\toptimal actions\n");
        for (i, view) in views.iter().enumerate() {
            let group = self.group_of.get(i).copied().flatten();
            let actions: Vec<String> = view.optimal_actions.iter().map(|a| a.to_string()).collect();
            let _ = writeln!(
                table,
                "{}\t{}\t{}\t{}",
                view.label,
                self.feature_counts.get(i).copied().unwrap_or(0),
                group.map_or_else(|| "-".to_string(), |g| (g + 1).to_string()),
                actions.join(" "),
            );
        }
        table
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    /// A 64×64 view with dark dots on a light ground, shifted by `phase`: DoG finds keypoints.
    fn textured(phase: u32) -> RgbImage {
        RgbImage::from_fn(64, 64, |x, y| {
            if ((x + phase) % 13 < 3 && (y + 2 * phase) % 11 < 3) || (x + 3 * y + phase) % 29 < 2 {
                Rgb([20, 20, 30])
            } else {
                Rgb([200, 190, 170])
            }
        })
    }

    fn view(label: &str, image: RgbImage, optimal_actions: &[usize]) -> TrueView {
        TrueView {
            label: label.into(),
            image,
            optimal_actions: optimal_actions.to_vec(),
        }
    }

    #[test]
    fn two_cells_given_the_same_image_are_reported_as_indistinguishable() {
        let views = vec![
            view("a", textured(0), &[0]),
            view("b", textured(5), &[1]),
            view("c", textured(0), &[2]),
            view("d", textured(9), &[2, 3]),
        ];
        let check = check_views(&views, &FeatureConfig::default(), Seed::job(1)).unwrap();
        assert_eq!(check.views, 4);
        assert!(check.featureless.is_empty(), "{:?}", check.feature_counts);
        assert_eq!(
            check.identical,
            vec![IdenticalViews {
                states: vec!["a".into(), "c".into()],
                share_an_optimal_action: false,
            }]
        );
        let warning = check
            .warning("perception.tsv")
            .expect("a conflict is warned of");
        assert!(warning.contains("a = c"), "{warning}");
        assert!(warning.contains("no policy"), "{warning}");
        let table = check.to_tsv(&views);
        assert_eq!(table.lines().nth(1).unwrap().split('\t').nth(2), Some("1"));
        assert_eq!(table.lines().nth(2).unwrap().split('\t').nth(2), Some("-"));
    }

    #[test]
    fn identical_views_that_share_an_optimal_action_are_listed_but_not_warned_of() {
        let views = vec![
            view("a", textured(0), &[0, 1]),
            view("b", textured(0), &[1]),
            view("c", textured(4), &[3]),
        ];
        let check = check_views(&views, &FeatureConfig::default(), Seed::job(1)).unwrap();
        assert_eq!(check.identical.len(), 1);
        assert!(check.identical[0].share_an_optimal_action);
        assert_eq!(check.warning("x"), None);
    }

    #[test]
    fn flat_views_have_no_local_feature_and_look_alike() {
        // Without the grid's fill-in or the colour layout, a flat view has no feature at all.
        let mut config = FeatureConfig::default();
        config.dense.fill_below = 0;
        config.appearance = crate::vision::AppearanceConfig::off();
        let flat = |v: u8| RgbImage::from_pixel(64, 64, Rgb([v, v, v]));
        let views = vec![
            view("grey", flat(128), &[0]),
            view("white", flat(250), &[1]),
            view("dots", textured(0), &[1]),
        ];
        let check = check_views(&views, &config, Seed::job(1)).unwrap();
        assert_eq!(
            check.featureless,
            vec!["grey".to_string(), "white".to_string()]
        );
        let warning = check.warning("x").unwrap();
        assert!(
            warning.starts_with("warning: 2 of 3 views have no feature"),
            "{warning}"
        );
    }
}
