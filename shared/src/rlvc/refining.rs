//! The pieces of a refinement loop that RLVC (Algorithm 4.1) and RLJC (Algorithm 7.1) run the
//! same way: the samples of one scoring unit, the significance tests of a stage and §3.8's
//! stopping rule, and the run a loop returns. Each learner's loop keeps only what is its own:
//! how it maps the database, solves Q and splits a class.

use super::learn::StopReason;
use super::percepts::PerceptFeatures;
use super::select::{CandidateScore, SignificanceTest};
use crate::data::{InteractionDatabase, PerceptId};
use crate::exec::ExecError;
use std::collections::HashMap;
use std::sync::Arc;

/// The result of a refinement learner: [`super::RlvcRun`], [`crate::rljc::RljcRun`].
#[derive(Debug, Clone, PartialEq)]
pub struct Run<M, R> {
    /// The final model.
    pub model: M,
    /// Every stage.
    pub stages: Vec<R>,
    /// Why the last stage was the last.
    pub stopped: StopReason,
    /// Interactions collected in total.
    pub interactions_collected: usize,
}

/// What scoring tasks read of one unit (a class, or a (class, action)) of the database.
pub(crate) struct UnitSamples {
    /// The unit's distinct percepts, in order of first appearance.
    pub percepts: Vec<Arc<PerceptFeatures>>,
    /// Each sample as (index into `percepts`, group, Bellman residual).
    pub triples: Vec<(u32, u32, f64)>,
    /// Each percept's largest |residual|: the candidates are drawn from the heaviest first.
    pub weights: Vec<f64>,
}

impl UnitSamples {
    /// The unit of the interactions `samples` (index into `db`, group), whose percepts'
    /// features are `features` and Bellman residuals `residuals`.
    pub fn of(
        samples: impl IntoIterator<Item = (usize, u32)>,
        db: &InteractionDatabase,
        features: &[Arc<PerceptFeatures>],
        residuals: &[f64],
    ) -> Self {
        let mut local: HashMap<PerceptId, u32> = HashMap::new();
        let mut distinct: Vec<PerceptId> = Vec::new();
        let triples: Vec<(u32, u32, f64)> = samples
            .into_iter()
            .map(|(t, group)| {
                let p = db.interactions[t].percept;
                let id = *local.entry(p).or_insert_with(|| {
                    distinct.push(p);
                    (distinct.len() - 1) as u32
                });
                (id, group, residuals[t])
            })
            .collect();
        let percepts: Vec<Arc<PerceptFeatures>> = distinct
            .iter()
            .map(|&p| Arc::clone(&features[p as usize]))
            .collect();
        let mut weights = vec![0.0f64; percepts.len()];
        for &(id, _, residual) in &triples {
            let w = &mut weights[id as usize];
            *w = w.max(residual.abs());
        }
        UnitSamples {
            percepts,
            triples,
            weights,
        }
    }
}

/// A refinement loop's record across its stages: every stage's report `R`, the significance
/// tests of the stage under way, and why refinement stopped.
pub(crate) struct Refining<R> {
    test: SignificanceTest,
    max_classes: usize,
    max_stages: usize,
    stages: Vec<R>,
    stopped: Option<StopReason>,
    /// The stage under way: its index, classes and aliased classes.
    stage: [usize; 3],
    /// The smallest p-value tested at this stage and the samples on its smaller side.
    most_significant: Option<(f64, usize)>,
    /// A significant split of this stage was left out because it would pass `max_classes`.
    held_by_class_cap: bool,
}

impl<R> Refining<R> {
    /// A loop testing splits with `test`, capped at `max_classes` classes and `max_stages`.
    pub fn new(test: SignificanceTest, max_classes: usize, max_stages: usize) -> Self {
        Refining {
            test,
            max_classes,
            max_stages,
            stages: Vec::new(),
            stopped: None,
            stage: [0; 3],
            most_significant: None,
            held_by_class_cap: false,
        }
    }

    /// Stage `stage` starts testing, with `classes` classes of which `aliased` are aliased.
    pub fn testing(&mut self, stage: usize, classes: usize, aliased: usize) {
        self.stage = [stage, classes, aliased];
        self.most_significant = None;
        self.held_by_class_cap = false;
    }

    /// A significant split was left out because the classes it adds would pass the class cap
    /// (RLJC's shared perceptual splits add a region's every box at once): a stage that ends
    /// without a split then stopped at the cap, not for want of a significant feature.
    pub fn held_by_class_cap(&mut self) {
        self.held_by_class_cap = true;
    }

    /// The p-value of a class's best candidate; the stage keeps the smallest, which its stop
    /// reason reports.
    pub fn p_value(&mut self, score: &CandidateScore) -> f64 {
        let p = self.test.p_value(score);
        let smaller_side = score.present.n.min(score.absent.n);
        if self.most_significant.is_none_or(|(best_p, _)| p < best_p) {
            self.most_significant = Some((p, smaller_side));
        }
        p
    }

    /// Ends the stage under way, which made `splits` splits: `on_stage` sees its report and
    /// model (C_k or J_k, and Q_k), the report is kept, and a stage without a split stops
    /// refinement (true), for the reason [`StopReason::after_a_stage_without_split`] gives.
    pub fn end_stage<M>(
        &mut self,
        splits: usize,
        report: R,
        model: &M,
        on_stage: &mut dyn FnMut(&R, &M) -> Result<(), ExecError>,
    ) -> Result<bool, ExecError> {
        on_stage(&report, model)?;
        self.stages.push(report);
        if splits > 0 {
            return Ok(false);
        }
        let [stage, classes, aliased] = self.stage;
        let classes = if self.held_by_class_cap {
            self.max_classes
        } else {
            classes
        };
        self.stopped = Some(StopReason::after_a_stage_without_split(
            aliased,
            [classes, self.max_classes],
            [stage, self.max_stages],
            self.most_significant,
        ));
        Ok(true)
    }

    /// The run, whose final model is `model`, after `interactions_collected` interactions.
    pub fn finish<M>(self, model: M, interactions_collected: usize) -> Run<M, R> {
        Run {
            model,
            stages: self.stages,
            // Every loop ends on a stage without a split (its last stage tests nothing).
            stopped: self.stopped.unwrap_or(StopReason::StageCap),
            interactions_collected,
        }
    }
}
