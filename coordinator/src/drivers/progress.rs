//! A driver's progress: the line of `vcp run` (stderr, shown on a terminal only) and the counts
//! a coordinator reports to `vcp watch`. What a driver counts, and its total where the job
//! knows it in advance, is the job's [`Plan`]: known before the driver starts, so a follower's
//! total is right from the first status and does not grow as the job queues work.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::sync::Arc;
use std::time::Duration;
use vcp_core::exec::{ExecError, Executor, Task};

/// What a job's driver counts: Q-learning's episodes, RLVC's stages, V-API's iterations, a
/// forest's trees (or, fitted by subtrees, its tasks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// The line's name ("rlvc", "forest").
    pub what: &'static str,
    /// What is counted ("stages", "trees").
    pub unit: &'static str,
    /// How many there will be.
    pub total: Total,
}

/// How many steps a [`Plan`] has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Total {
    /// Exactly this many (Q-learning's episodes, a forest's trees).
    Exact(u64),
    /// At most this many: the learner may stop earlier (RLVC stages, V-API iterations stop
    /// once nothing is left to refine or the policy is stable).
    AtMost(u64),
    /// Not known in advance (the tasks of a forest fitted by subtrees).
    Unknown,
}

/// A driver's counts as they change, for whoever follows the job from elsewhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    /// Steps done.
    pub done: u64,
    /// The plan's total; once the driver has finished, the steps it took.
    pub total: Total,
}

/// Receives a driver's [`Counts`] after every step and at its end.
pub type Observer = Arc<dyn Fn(Counts) + Send + Sync>;

/// Where a driver's progress goes: the terminal's line (`vcp run` without `--quiet`), an
/// observer (a coordinator's job status), both or neither.
#[derive(Clone, Default)]
pub struct Reporting {
    /// Draw the line on stderr.
    pub terminal: bool,
    /// Told every change of the driver's main count.
    pub observer: Option<Observer>,
}

impl Reporting {
    /// The line on the terminal, or nothing.
    pub fn terminal(terminal: bool) -> Reporting {
        Reporting {
            terminal,
            observer: None,
        }
    }
}

/// A driver's progress: a bar with an ETA over a known total, a bar over an upper bound, or a
/// spinner with the count when the total is unknown.
pub struct Progress {
    bar: ProgressBar,
    /// What is counted ("stages", "trees"), for the finished line.
    unit: String,
    /// The total as planned.
    total: Total,
    observer: Option<Observer>,
}

impl Progress {
    /// The driver's main count, as its job planned it: a bar, a bar over a bound, or a count.
    pub fn planned(plan: &Plan, reporting: &Reporting) -> Progress {
        let mut progress = match plan.total {
            Total::Exact(total) => Progress::exact(total, reporting.terminal, plan.what, plan.unit),
            Total::AtMost(bound) => {
                Progress::at_most(bound, reporting.terminal, plan.what, plan.unit)
            }
            Total::Unknown => Progress::open(reporting.terminal, plan.what, plan.unit),
        };
        progress.total = plan.total;
        progress.observer = reporting.observer.clone();
        progress.report(plan.total);
        progress
    }

    fn report(&self, total: Total) {
        if let Some(observer) = &self.observer {
            observer(Counts {
                done: self.bar.position(),
                total,
            });
        }
    }

    /// `total` steps, known in advance (Q-learning episodes, the trees of a forest): a bar
    /// with an ETA.
    pub fn exact(total: u64, enabled: bool, what: &str, unit: &str) -> Progress {
        Progress::with(
            ProgressBar::new(total),
            enabled,
            what,
            unit,
            "{bar:30} {pos}/{len} UNIT, {eta} left  {msg}",
        )
    }

    /// At most `bound` steps, often fewer (RLVC stages, V-API iterations stop once nothing is
    /// left to refine or the policy is stable): a bar over the bound, whose ETA holds if every
    /// step runs. [`Progress::finish`] ends it at the real count.
    pub fn at_most(bound: u64, enabled: bool, what: &str, unit: &str) -> Progress {
        Progress::with(
            ProgressBar::new(bound),
            enabled,
            what,
            unit,
            "{bar:30} {pos} of at most {len} UNIT, {eta} left at most  {msg}",
        )
    }

    /// A count with no total known in advance (the tasks of a forest fitted by subtrees).
    pub fn open(enabled: bool, what: &str, unit: &str) -> Progress {
        let progress = Progress::with(
            ProgressBar::no_length(),
            enabled,
            what,
            unit,
            "{spinner} {pos} UNIT  {msg}",
        );
        progress.bar.enable_steady_tick(Duration::from_millis(200));
        progress
    }

    /// The evaluation of a learned policy, one batch whose episodes report only at its end: a
    /// spinner naming it.
    pub fn evaluating(enabled: bool, episodes: u64) -> Progress {
        let progress = Progress::with(
            ProgressBar::no_length(),
            enabled,
            "evaluate",
            "episodes",
            "{spinner} {msg}",
        );
        progress
            .bar
            .set_message(format!("{episodes} episodes of the greedy policy"));
        progress.bar.enable_steady_tick(Duration::from_millis(200));
        progress
    }

    /// `counts` is the template after the prefix and the elapsed time; UNIT stands for `unit`.
    fn with(bar: ProgressBar, enabled: bool, what: &str, unit: &str, counts: &str) -> Progress {
        let progress = Progress {
            bar,
            unit: unit.to_owned(),
            // Set, with the observer, by `planned`: the only constructor that reports.
            total: Total::Unknown,
            observer: None,
        };
        if enabled {
            progress.set_counts(counts);
            progress.bar.set_prefix(what.to_owned());
        } else {
            // Counted all the same, drawn nowhere.
            progress.bar.set_draw_target(ProgressDrawTarget::hidden());
        }
        progress
    }

    fn set_counts(&self, counts: &str) {
        let template = format!(
            "{{prefix:>10}} [{{elapsed_precise}}] {}",
            counts.replace("UNIT", &self.unit)
        );
        // The templates are ours and fixed; indicatif's default style is only a fallback.
        let style = ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        self.bar.set_style(style);
    }

    /// One step done; `message` says where the job is.
    pub fn step(&self, message: String) {
        self.bar.set_message(message);
        self.tick();
    }

    /// One step done, with nothing more to say.
    pub fn tick(&self) {
        self.bar.inc(1);
        self.report(self.total);
    }

    /// Ends the line at the real count (an early stop makes it the total), left on screen
    /// with `message`.
    pub fn finish(&self, message: String) {
        self.set_counts("{bar:30} {pos} UNIT  {msg}");
        self.bar.set_length(self.bar.position());
        self.bar.finish_with_message(message);
        self.report(Total::Exact(self.bar.position()));
    }

    /// Takes the line off the screen (the work it named is done; its result is printed next).
    pub fn clear(&self) {
        self.bar.finish_and_clear();
    }
}

/// An executor that counts every task's output on a [`Progress`] as it arrives.
pub struct Counted<'a, E> {
    /// The executor that runs the tasks.
    pub inner: &'a E,
    /// Counts one per output.
    pub progress: &'a Progress,
}

impl<E: Executor> Executor for Counted<'_, E> {
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        mut each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError> {
        self.inner.run_in_order(batch, |index, output| {
            self.progress.tick();
            each(index, output)
        })
    }

    fn parallelism(&self) -> usize {
        self.inner.parallelism()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_core::exec::{LocalExecutor, TaskError, TaskId};

    #[test]
    fn an_observer_sees_the_planned_total_from_the_start_and_the_real_count_at_the_end() {
        let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
        let log = Arc::clone(&seen);
        let reporting = Reporting {
            terminal: false,
            observer: Some(Arc::new(move |counts| log.lock().unwrap().push(counts))),
        };
        // RLVC with max_stages = 50 that stops after 3 stages.
        let plan = Plan {
            what: "rlvc",
            unit: "stages",
            total: Total::AtMost(51),
        };
        let stages = Progress::planned(&plan, &reporting);
        for stage in 0..3 {
            stages.step(format!("stage {stage}"));
        }
        stages.finish("stopped: no class is aliased".into());
        let at = |done, total| Counts { done, total };
        assert_eq!(
            *seen.lock().unwrap(),
            [
                at(0, Total::AtMost(51)),
                at(1, Total::AtMost(51)),
                at(2, Total::AtMost(51)),
                at(3, Total::AtMost(51)),
                at(3, Total::Exact(3)),
            ]
        );
    }

    #[test]
    fn a_bar_over_an_upper_bound_ends_at_the_real_count() {
        // RLVC with max_stages = 50 that stops after 38 stages.
        let stages = Progress::at_most(51, false, "rlvc", "stages");
        for stage in 0..38 {
            stages.step(format!("stage {stage}"));
        }
        stages.finish("stopped: no class is aliased".into());
        assert_eq!((stages.bar.position(), stages.bar.length()), (38, Some(38)));
        assert!(stages.bar.is_finished());
    }

    /// A task doubling a number.
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Double(u32);

    impl Task for Double {
        const KIND: &'static str = "double";
        type Output = u32;
        fn id(&self) -> TaskId {
            TaskId(format!("double-{}", self.0))
        }
        fn run(&self) -> Result<u32, TaskError> {
            Ok(self.0 * 2)
        }
    }

    #[test]
    fn the_counted_executor_counts_every_task_of_every_batch() {
        // As a forest fitted by subtrees: a batch of tops, then one of subtrees.
        let executor = LocalExecutor::new(2).unwrap();
        let tasks = Progress::open(false, "forest", "tasks");
        let counted = Counted {
            inner: &executor,
            progress: &tasks,
        };
        let tops = counted.run((0..3).map(Double).collect()).unwrap();
        let subtrees = counted.run((0..5).map(Double).collect()).unwrap();
        assert_eq!((tops, subtrees.len()), (vec![0, 2, 4], 5));
        assert_eq!(tasks.bar.position(), 8);
        tasks.finish(String::new());
        assert_eq!(tasks.bar.length(), Some(8));
    }
}
