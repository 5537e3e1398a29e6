//! RLVC against problems with known answers.

use super::*;
use crate::env::{
    Action, BinaryGridworldParams, EnvError, Environment, Evaluable, Observation, Space, Step,
};
use crate::exec::LocalExecutor;
use crate::seed::Seed;
use rand::RngExt;
use std::sync::Arc;

/// The corridor L – M – G of the specification's worked example: L and M look alike but for
/// one bit that only M shows; entering G (from M, moving right) pays 1 and ends the episode.
struct Corridor {
    cell: usize,
}

impl Corridor {
    fn percept(&self) -> Observation {
        Observation::Vector(vec![1.0, if self.cell == 1 { 1.0 } else { 0.0 }, 1.0])
    }
}

impl Environment for Corridor {
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![0.0; 3],
            high: vec![1.0; 3],
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.cell = (seed.0 % 2) as usize;
        self.percept()
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Discrete(a) = action else {
            return Err(EnvError::NotRunning);
        };
        let right = *a == 1;
        if right && self.cell == 1 {
            self.cell = 2;
            return Ok(Step {
                observation: Observation::Vector(vec![0.0, 0.0, 0.0]),
                reward: 1.0,
                terminated: true,
                truncated: false,
            });
        }
        self.cell = if right { 1 } else { 0 };
        Ok(Step {
            observation: self.percept(),
            reward: 0.0,
            terminated: false,
            truncated: false,
        })
    }
}

fn small_params() -> RlvcParams {
    RlvcParams {
        interactions: 400,
        max_episode_steps: 20,
        ..RlvcParams::default()
    }
}

#[test]
fn the_worked_corridor_example_splits_once_on_the_distinguishing_bit() {
    let mut env = Corridor { cell: 0 };
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(&mut env, &small_params(), Seed(1), &executor, &mut |_| {}).unwrap();
    let model = &run.model;
    assert_eq!(model.classifier.features, vec![Feature::Bit(1)]);
    // The goal's percept forms no class of its own: it is only ever a terminal next state.
    assert_eq!(model.classifier.n_classes, 2);
    let m = model
        .classifier
        .classify(&PerceptFeatures::Vector(vec![1.0, 1.0, 1.0]));
    let l = model
        .classifier
        .classify(&PerceptFeatures::Vector(vec![1.0, 0.0, 1.0]));
    assert_ne!(m, l);
    assert!((model.q.get(m, 1) - 1.0).abs() < 1e-9);
    assert!((model.q.get(l, 1) - 0.9).abs() < 1e-9);
    assert_eq!(
        run.stages.len(),
        2,
        "one stage splits, the next finds nothing aliased"
    );
    assert_eq!(run.stages[1].aliased, 0);
    assert_eq!(run.stopped, StopReason::NoAliasedClass);
}

/// One-step episodes whose reward is a coin flip and whose percept is two random bits: every
/// class stays aliased, and no bit explains the residuals.
struct CoinFlip {
    rng: crate::seed::Rng,
}

impl Environment for CoinFlip {
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![0.0; 2],
            high: vec![1.0; 2],
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        let bits: [bool; 2] = [self.rng.random(), self.rng.random()];
        Observation::Vector(bits.iter().map(|&b| f32::from(u8::from(b))).collect())
    }
    fn step(&mut self, _action: &Action) -> Result<Step, EnvError> {
        Ok(Step {
            observation: Observation::Vector(vec![0.0, 0.0]),
            reward: if self.rng.random() { 1.0 } else { 0.0 },
            terminated: true,
            truncated: false,
        })
    }
}

#[test]
fn a_run_says_why_it_stopped() {
    let executor = LocalExecutor::new(2).unwrap();
    let mut coin = CoinFlip { rng: Seed(0).rng() };
    let run = learn(&mut coin, &small_params(), Seed(5), &executor, &mut |_| {}).unwrap();
    let StopReason::NoSignificantFeature {
        aliased, best_p, ..
    } = run.stopped
    else {
        panic!("a coin flip has no feature to find: {:?}", run.stopped);
    };
    assert!(aliased >= 1);
    assert!(
        best_p.is_none_or(|p| p >= small_params().alpha),
        "{best_p:?}"
    );

    let mut grid = BinaryGridworldParams::default().build().unwrap();
    let capped = RlvcParams {
        interactions: 6000,
        max_stages: 1,
        ..RlvcParams::default()
    };
    let run = learn(&mut grid, &capped, Seed(3), &executor, &mut |_| {}).unwrap();
    assert_eq!(run.stopped, StopReason::StageCap);
    assert_eq!(run.stages.len(), 2, "stage 0 refines, stage 1 only solves");
    let capped = RlvcParams {
        max_classes: 2,
        max_stages: 50,
        ..capped
    };
    let mut grid = BinaryGridworldParams::default().build().unwrap();
    let run = learn(&mut grid, &capped, Seed(3), &executor, &mut |_| {}).unwrap();
    assert_eq!(run.stopped, StopReason::ClassCap);
    assert_eq!(run.model.classifier.n_classes, 2);
}

#[test]
fn on_the_binary_gridworld_only_informative_bits_are_selected_and_the_policy_is_optimal() {
    let task = BinaryGridworldParams::default();
    let mut env = task.build().unwrap();
    let informative = env.informative_bits();
    let params = RlvcParams {
        interactions: 6000,
        ..RlvcParams::default()
    };
    let executor = LocalExecutor::new(2).unwrap();
    let run = learn(&mut env, &params, Seed(3), &executor, &mut |_| {}).unwrap();
    for f in &run.model.classifier.features {
        match f {
            Feature::Bit(i) => assert!(*i < informative, "distractor bit {i} selected"),
            other => panic!("unexpected feature {other:?}"),
        }
    }
    assert_reaches_the_goal_by_a_shortest_path(&task, &run.model);
}

/// The greedy policy of `model` reaches the goal of `task` from its start by a shortest path.
fn assert_reaches_the_goal_by_a_shortest_path(task: &BinaryGridworldParams, model: &RlvcModel) {
    let mut check = task.build().unwrap();
    let layout = check.layout().clone();
    let mut observation = check.reset(Seed(0));
    let mut steps = 0;
    loop {
        let Observation::Vector(v) = &observation else {
            panic!()
        };
        let bits = PerceptFeatures::Vector(v.clone());
        let step = check.step(&Action::Discrete(model.act(&bits))).unwrap();
        steps += 1;
        if step.terminated {
            break;
        }
        assert!(steps < 50, "the policy does not reach the goal");
        observation = step.observation;
    }
    assert!(check.succeeded());
    assert_eq!(steps as u32, layout.distance(layout.starts()[0]).unwrap());
}

/// A corridor of [`TwoCodes::CELLS`] cells, the last the goal (entering it pays 1), whose
/// every cell shows one of two unrelated codes at random: one-hot bit `cell` or bit
/// `CELLS + cell`. RLVC must split the codes apart, so each cell ends up in two classes with the
/// same Q: what compaction merges.
struct TwoCodes {
    cell: usize,
    rng: crate::seed::Rng,
}

impl TwoCodes {
    const CELLS: usize = 5;

    fn percept(&mut self) -> Observation {
        let mut bits = vec![0.0; 2 * Self::CELLS];
        let code = if self.rng.random_bool(0.5) {
            Self::CELLS
        } else {
            0
        };
        bits[code + self.cell] = 1.0;
        Observation::Vector(bits)
    }
}

impl Environment for TwoCodes {
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![0.0; 2 * Self::CELLS],
            high: vec![1.0; 2 * Self::CELLS],
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.rng = seed.rng();
        self.cell = self.rng.random_range(0..Self::CELLS - 1);
        self.percept()
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Discrete(a) = action else {
            return Err(EnvError::NotRunning);
        };
        self.cell = if *a == 1 {
            self.cell + 1
        } else {
            self.cell.saturating_sub(1)
        };
        let terminated = self.cell == Self::CELLS - 1;
        Ok(Step {
            observation: self.percept(),
            reward: if terminated { 1.0 } else { 0.0 },
            terminated,
            truncated: false,
        })
    }
}

#[test]
fn compaction_merges_classes_whose_q_agree_and_keeps_the_policy_optimal() {
    let plain = RlvcParams {
        interactions: 3000,
        ..RlvcParams::default()
    };
    let compacted = RlvcParams {
        compaction: true,
        ..plain.clone()
    };
    let executor = LocalExecutor::new(2).unwrap();
    let learn_with = |params: &RlvcParams| {
        let mut env = TwoCodes {
            cell: 0,
            rng: Seed(0).rng(),
        };
        learn(&mut env, params, Seed(3), &executor, &mut |_| {}).unwrap()
    };
    let (plain, compacted) = (learn_with(&plain), learn_with(&compacted));
    // Both policies move right from every cell, whichever code it shows.
    for run in [&plain, &compacted] {
        for bit in (0..2 * TwoCodes::CELLS).filter(|b| b % TwoCodes::CELLS != TwoCodes::CELLS - 1) {
            let mut bits = vec![0.0; 2 * TwoCodes::CELLS];
            bits[bit] = 1.0;
            assert_eq!(
                run.model.act(&PerceptFeatures::Vector(bits)),
                1,
                "bit {bit}"
            );
        }
    }
    let merged: usize = compacted
        .stages
        .iter()
        .map(|s| s.classes_before_merge - s.classes)
        .sum();
    assert!(
        merged > 0,
        "no stage merged a class: {:?}",
        compacted.stages
    );
    assert!(
        compacted.model.classifier.n_classes < plain.model.classifier.n_classes,
        "compacted {} classes, plain {}",
        compacted.model.classifier.n_classes,
        plain.model.classifier.n_classes
    );
    assert!(
        plain
            .stages
            .iter()
            .all(|s| s.classes_before_merge == s.classes)
    );
    compacted.model.validate().unwrap();
}

#[test]
fn a_diagram_classifier_classifies_as_its_splits_say_and_merging_drops_features() {
    let p = |bits: &[bool]| {
        PerceptFeatures::Vector(bits.iter().map(|&b| f32::from(u8::from(b))).collect())
    };
    let inputs: Vec<PerceptFeatures> = (0..8u32)
        .map(|b| p(&[b & 1 == 1, b & 2 == 2, b & 4 == 4]))
        .collect();
    // The same splits as a tree and as a diagram: the same classes everywhere. Bit 2 is
    // selected first, then bit 0 and bit 2 again on another class.
    let mut tree = PerceptClassifier::single_class(0.3);
    let mut diagram = tree.clone();
    for (class, bit) in [(0, 2), (1, 0), (0, 0), (2, 1)] {
        assert_eq!(
            tree.split(class, Feature::Bit(bit)),
            Some(diagram.split_ordered(class, Feature::Bit(bit)))
        );
    }
    diagram.validate().unwrap();
    for input in &inputs {
        assert_eq!(diagram.classify(input), tree.classify(input));
    }
    // Tested in the order selected, each at most once on a path.
    for input in &inputs {
        let (tests, _) = diagram.path(input);
        assert!(tests.windows(2).all(|w| w[0].0 < w[1].0), "{tests:?}");
    }
    // Classes 2 (bits 2 and 0, not 1) and 4 (all three) differ only by bit 1, the last
    // feature: merged, it is dropped.
    assert_eq!(diagram.features.len(), 3);
    let before: Vec<usize> = inputs.iter().map(|i| diagram.classify(i)).collect();
    diagram.merge(&[0, 1, 2, 3, 2]);
    diagram.validate().unwrap();
    assert_eq!(diagram.n_classes, 4);
    assert_eq!(diagram.features, vec![Feature::Bit(2), Feature::Bit(0)]);
    for (input, was) in inputs.iter().zip(before) {
        assert_eq!(diagram.classify(input), if was == 4 { 2 } else { was });
    }
    let json = serde_json::to_string(&diagram).unwrap();
    assert_eq!(
        serde_json::from_str::<PerceptClassifier>(&json).unwrap(),
        diagram
    );
}

#[test]
fn a_run_gives_the_same_model_on_any_thread_count() {
    let task = BinaryGridworldParams::default();
    let params = RlvcParams {
        interactions: 3000,
        candidates_per_task: 2,
        ..RlvcParams::default()
    };
    let run = |threads| {
        let mut env = task.build().unwrap();
        let executor = LocalExecutor::new(threads).unwrap();
        let run = learn(&mut env, &params, Seed(9), &executor, &mut |_| {}).unwrap();
        serde_json::to_string(&run.model).unwrap()
    };
    assert_eq!(run(1), run(4));
}

#[test]
fn welch_and_student_p_values_match_the_textbook() {
    let a = Moments::of([1.0, 2.0, 3.0, 4.0, 5.0].into_iter());
    let b = Moments::of([6.0, 7.0, 8.0, 9.0, 10.0].into_iter());
    // Equal variances 2.5, t = −5, df = 8: p = 0.001052.
    for pooled_variance in [false, true] {
        let p = t_test_p_value(a, b, pooled_variance);
        assert!((p - 0.001052).abs() < 2e-5, "pooled {pooled_variance}: {p}");
    }
    let same = Moments::of([1.0, 2.0, 3.0].into_iter());
    assert!(t_test_p_value(same, same, false) > 0.99);
    let zero_a = Moments::of([1.0, 1.0, 1.0].into_iter());
    let zero_b = Moments::of([0.0, 0.0, 0.0].into_iter());
    assert_eq!(
        t_test_p_value(zero_a, zero_b, false),
        0.0,
        "constant, different means"
    );
    assert_eq!(t_test_p_value(zero_a, zero_a, false), 1.0);
}

#[test]
fn the_per_class_f_test_matches_the_textbook() {
    let m = |v: &[f64]| Moments::of(v.iter().copied());
    // One group: F(1, df) is Student's t squared, so the p-values agree.
    let (a, b) = (
        m(&[1.0, 2.0, 3.0, 4.0, 5.0]),
        m(&[6.0, 7.0, 8.0, 9.0, 10.0]),
    );
    let p = f_test_p_value(&[[a, b]]);
    assert!((p - t_test_p_value(a, b, true)).abs() < 1e-9, "{p}");
    // Two groups (actions), side within group: F = 7.9154 on (2, 6) df, p = 0.015960
    // (scipy.stats.f.sf).
    let groups = [
        [m(&[1.0, 2.0, 3.0]), m(&[4.0, 5.0, 6.0])],
        [m(&[0.0, 1.0]), m(&[0.5, 1.5, 2.5])],
    ];
    let p = f_test_p_value(&groups);
    assert!((p - 0.015960).abs() < 1e-5, "{p}");
    // A group with one side empty adds within-side spread and degrees of freedom, no effect:
    // tight, it makes the same effect more significant; spread, less.
    let tight = f_test_p_value(&[groups[0], groups[1], [m(&[1.0, 1.1]), m(&[])]]);
    let spread = f_test_p_value(&[groups[0], groups[1], [m(&[0.0, 3.0]), m(&[])]]);
    assert!(tight < p && p < spread, "{tight} < {p} < {spread}");
    // No group holds both sides: nothing to test.
    assert_eq!(f_test_p_value(&[[m(&[1.0, 2.0]), m(&[])]]), 1.0);
    // Constant sides: a difference is certain, none is none.
    let (ones, zeros) = (m(&[1.0, 1.0]), m(&[0.0, 0.0, 0.0]));
    assert_eq!(f_test_p_value(&[[ones, zeros], [zeros, zeros]]), 0.0);
    assert_eq!(f_test_p_value(&[[ones, ones], [zeros, zeros]]), 1.0);
}

#[test]
fn a_per_class_task_splits_what_no_single_action_has_samples_for() {
    // Four actions, each tried 6 times from a class of two views: no action has the 2 × 5
    // samples a per-action test needs, but the class has 24. The view that is present
    // (percept 1) is worth 1 more under every action.
    let percepts: Vec<std::sync::Arc<PerceptFeatures>> = [0.0f32, 1.0]
        .iter()
        .map(|&x| std::sync::Arc::new(PerceptFeatures::Vector(vec![x])))
        .collect();
    let samples: Vec<(u32, u32, f64)> = (0..4u32)
        .flat_map(|action| {
            (0..6u32).map(move |i| {
                let percept = i % 2;
                let noise = f64::from(i) * 0.01 - f64::from(action) * 0.02;
                (percept, action, f64::from(percept) + noise)
            })
        })
        .collect();
    let task = |action: Option<usize>, samples: Vec<(u32, u32, f64)>| ScoreCandidates {
        stage: 0,
        class: 0,
        action,
        percepts: PerceptSet::new(percepts.clone()).into(),
        samples: std::sync::Arc::new(samples).into(),
        candidates: vec![Feature::Below {
            index: 0,
            threshold: 0.5,
        }],
        first_candidate: 0,
        epsilon: 0.0,
        min_samples: 5,
    };
    let pooled = crate::exec::Task::run(&task(None, samples.clone()))
        .unwrap()
        .expect("the class's 24 samples split 12 / 12");
    assert_eq!((pooled.present.n, pooled.absent.n), (12, 12));
    assert_eq!(pooled.by_group.len(), 4);
    let p = SignificanceTest::FTest.p_value(&pooled);
    assert!(p < 1e-6, "{p}");
    // One action alone: 3 samples per side, below min_samples.
    let one_action: Vec<(u32, u32, f64)> = samples
        .iter()
        .filter(|s| s.1 == 2)
        .map(|&(p, _, r)| (p, 0, r))
        .collect();
    assert_eq!(
        crate::exec::Task::run(&task(Some(2), one_action)).unwrap(),
        None
    );
}

#[test]
fn classifiers_split_classify_and_reject_broken_files() {
    let mut c = PerceptClassifier::single_class(0.3);
    let new = c.split(0, Feature::Bit(2)).unwrap();
    assert_eq!(new, 1);
    c.split(1, Feature::Bit(0)).unwrap();
    c.validate().unwrap();
    let p = |bits: &[bool]| {
        PerceptFeatures::Vector(bits.iter().map(|&b| f32::from(u8::from(b))).collect())
    };
    assert_eq!(c.classify(&p(&[false, false, false])), 0);
    assert_eq!(c.classify(&p(&[false, false, true])), 1);
    assert_eq!(c.classify(&p(&[true, false, true])), 2);
    let json = serde_json::to_string(&c).unwrap();
    let back: PerceptClassifier = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
    let mut broken = c.clone();
    broken.nodes[0] = Node::Test {
        feature: 9,
        present: 1,
        absent: 2,
    };
    assert!(broken.validate().unwrap_err().0.contains("feature 9"));
    let mut cyclic = c;
    cyclic.nodes[0] = Node::Test {
        feature: 0,
        present: 0,
        absent: 2,
    };
    assert!(cyclic.validate().is_err());
}

#[test]
fn indexed_candidate_scoring_matches_a_brute_force_scan() {
    let mut rng = Seed(12).rng();
    let dim = 8;
    let percepts: Vec<PerceptFeatures> = (0..40)
        .map(|_| {
            let n = rng.random_range(0..6);
            PerceptFeatures::Descriptors {
                dim,
                rows: (0..n * dim)
                    .map(|_| rng.random_range(0.0..1.0f32))
                    .collect(),
                positions: vec![[0.0, 0.0]; n],
                appearance: Vec::new(),
            }
        })
        .collect();
    let candidates: Vec<Feature> = (0..60)
        .map(|_| Feature::Descriptor((0..dim).map(|_| rng.random_range(0.0..1.0f32)).collect()))
        .collect();
    let samples: Vec<(u32, u32, f64)> = (0..200)
        .map(|_| (rng.random_range(0..40u32), 0, rng.random_range(-1.0..1.0)))
        .collect();
    let epsilon = 0.9;
    let task = ScoreCandidates {
        stage: 0,
        class: 0,
        action: Some(0),
        percepts: PerceptSet::new(
            percepts
                .iter()
                .cloned()
                .map(std::sync::Arc::new)
                .collect::<Vec<_>>(),
        )
        .into(),
        samples: std::sync::Arc::new(samples.clone()).into(),
        candidates: candidates.clone(),
        first_candidate: 0,
        epsilon,
        min_samples: 3,
    };
    let indexed = crate::exec::Task::run(&task)
        .unwrap()
        .expect("some candidate splits");
    // The same best split, found by testing every percept directly.
    let mut expected: Option<(usize, usize)> = None; // (candidate, present count)
    let mut best_gain = f64::NEG_INFINITY;
    let total = Moments::of(samples.iter().map(|s| s.2));
    let pop = |m: Moments| {
        if m.n > 1 {
            m.variance * (m.n - 1) as f64 / m.n as f64
        } else {
            0.0
        }
    };
    for (i, c) in candidates.iter().enumerate() {
        let present = |s: &&(u32, u32, f64)| percepts[s.0 as usize].has(c, epsilon * epsilon);
        let with = Moments::of(samples.iter().filter(present).map(|s| s.2));
        let without = Moments::of(samples.iter().filter(|s| !present(s)).map(|s| s.2));
        if with.n < 3 || without.n < 3 {
            continue;
        }
        let n = samples.len() as f64;
        let gain = pop(total) - with.n as f64 / n * pop(with) - without.n as f64 / n * pop(without);
        if gain > best_gain {
            best_gain = gain;
            expected = Some((i, with.n));
        }
    }
    assert_eq!(Some((indexed.candidate, indexed.present.n)), expected);
    assert_eq!(indexed.gain, best_gain);
}

/// A line of 11 places seen as one real value, x = place / 10, with the goal at place 3: left
/// of it the agent must move right, right of it left. The bit `x > 0.5` cannot tell place 2
/// from place 4; a threshold `[x < t]` can. Episodes start anywhere but at the goal.
struct Line {
    place: usize,
}

impl Line {
    const GOAL: usize = 3;
    const LAST: usize = 10;

    fn percept(&self) -> Observation {
        Observation::Vector(vec![self.place as f32 / Self::LAST as f32])
    }
}

impl Environment for Line {
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![0.0],
            high: vec![1.0],
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        let place = seed.rng().random_range(0..Self::LAST);
        self.place = if place >= Self::GOAL {
            place + 1
        } else {
            place
        };
        self.percept()
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Discrete(a) = action else {
            return Err(EnvError::NotRunning);
        };
        self.place = match a {
            0 => self.place.saturating_sub(1),
            _ => (self.place + 1).min(Self::LAST),
        };
        let terminated = self.place == Self::GOAL;
        Ok(Step {
            observation: self.percept(),
            reward: if terminated { 1.0 } else { 0.0 },
            terminated,
            truncated: false,
        })
    }
}

/// The places of the line whose greedy action moves away from the goal.
fn wrong_places(model: &RlvcModel) -> Vec<usize> {
    (0..=Line::LAST)
        .filter(|&place| place != Line::GOAL)
        .filter(|&place| {
            let percept = PerceptFeatures::of(&Line { place }.percept(), &model.features).unwrap();
            let toward = if place < Line::GOAL { 1 } else { 0 };
            model.act(&percept) != toward
        })
        .collect()
}

#[test]
fn thresholds_split_a_real_valued_percept_that_bits_cannot() {
    let executor = LocalExecutor::new(2).unwrap();
    let learn_with = |thresholds_per_value| {
        let params = RlvcParams {
            interactions: 1000,
            thresholds_per_value,
            ..RlvcParams::default()
        };
        learn(
            &mut Line { place: 0 },
            &params,
            Seed(3),
            &executor,
            &mut |_| {},
        )
        .unwrap()
    };
    let bits_only = learn_with(0);
    assert!(
        !wrong_places(&bits_only.model).is_empty(),
        "one bit cannot tell both sides of the goal apart below x = 0.5"
    );
    let run = learn_with(15);
    assert_eq!(wrong_places(&run.model), Vec::<usize>::new());
    assert!(
        run.model
            .classifier
            .features
            .iter()
            .any(|f| matches!(f, Feature::Below { index: 0, .. }))
    );
    // The tests are readable in the classifier's JSON and survive it.
    let json = serde_json::to_string(&run.model.classifier).unwrap();
    assert!(
        json.contains("\"below\":{\"index\":0,\"threshold\":"),
        "{json}"
    );
    let back: PerceptClassifier = serde_json::from_str(&json).unwrap();
    assert_eq!(back, run.model.classifier);
}

#[test]
fn threshold_candidates_are_midpoints_at_quantiles_and_files_with_bad_thresholds_are_refused() {
    let percepts: Vec<PerceptFeatures> = (0..100)
        .map(|i| PerceptFeatures::Vector(vec![i as f32, 1.0, (i % 2) as f32]))
        .collect();
    let refs: Vec<&PerceptFeatures> = percepts.iter().collect();
    // Component 0 has 100 distinct values: 4 cuts at its quintiles; component 1 is constant and
    // component 2 a bit: neither gets a threshold.
    let found = super::learn::threshold_candidates(&refs, 4);
    assert_eq!(
        found,
        [19.5, 39.5, 59.5, 79.5]
            .map(|threshold| Feature::Below {
                index: 0,
                threshold
            })
            .to_vec()
    );
    // Few distinct values: every midpoint.
    let few = super::learn::threshold_candidates(&refs[..3], 4);
    assert_eq!(
        few,
        vec![
            Feature::Below {
                index: 0,
                threshold: 0.5
            },
            Feature::Below {
                index: 0,
                threshold: 1.5
            }
        ]
    );
    let mut c = PerceptClassifier::single_class(0.3);
    c.split(
        0,
        Feature::Below {
            index: 0,
            threshold: f32::NAN,
        },
    );
    assert!(c.validate().unwrap_err().0.contains("threshold"));
}

/// The corridor, but its goal pays a reward that is not a number.
struct NanCorridor(Corridor);

impl Environment for NanCorridor {
    fn observation_space(&self) -> Space {
        self.0.observation_space()
    }
    fn action_space(&self) -> Space {
        self.0.action_space()
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.0.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let step = self.0.step(action)?;
        Ok(Step {
            reward: if step.terminated {
                f64::NAN
            } else {
                step.reward
            },
            ..step
        })
    }
}

#[test]
fn a_task_paying_a_nan_reward_is_refused_as_the_tasks_fault() {
    let mut env = NanCorridor(Corridor { cell: 0 });
    let executor = LocalExecutor::new(1).unwrap();
    let error = learn(&mut env, &small_params(), Seed(1), &executor, &mut |_| {}).unwrap_err();
    let crate::learn_error::LearnError::Environment(message) = &error else {
        panic!("not an environment error: {error:?}");
    };
    assert!(message.contains("reward NaN"), "{message}");
    assert!(error.is_bad_input());
    assert!(!error.to_string().contains("unavailable"), "{error}");
}

#[test]
fn a_parameter_refused_at_learn_time_names_its_dotted_key() {
    let mut env = Corridor { cell: 0 };
    let params = RlvcParams {
        discount: 1.5,
        ..small_params()
    };
    let executor = LocalExecutor::new(1).unwrap();
    let error = learn(&mut env, &params, Seed(1), &executor, &mut |_| {}).unwrap_err();
    assert!(
        matches!(
            &error,
            crate::learn_error::LearnError::InvalidParameter(p) if p.key == "rlvc.discount"
        ),
        "{error:?}"
    );
    assert!(!error.to_string().contains("unavailable"), "{error}");
}

/// Two views made of the same two patterns, a dark disc and a bright square, in swapped
/// places: their local descriptors are the same, only their arrangement differs. Action 0 pays
/// 1 in the view with the disc on the left, action 1 in the other; every episode is one step.
struct Arrangement {
    disc_left: bool,
}

impl Arrangement {
    fn view(disc_left: bool) -> image::RgbImage {
        let (disc, square) = if disc_left { (16, 48) } else { (48, 16) };
        image::RgbImage::from_fn(64, 32, |x, y| {
            let (dx, dy) = (x as i32 - disc, y as i32 - 16);
            if dx * dx + dy * dy <= 16 {
                return image::Rgb([30, 30, 30]);
            }
            if (x as i32 - square).abs() <= 4 && (y as i32 - 16).abs() <= 4 {
                return image::Rgb([230, 230, 230]);
            }
            image::Rgb([128, 128, 128])
        })
    }
}

impl Environment for Arrangement {
    fn observation_space(&self) -> Space {
        Space::Image {
            width: 64,
            height: 32,
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete(2)
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.disc_left = seed.0.is_multiple_of(2);
        Observation::Image(Self::view(self.disc_left))
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Discrete(a) = action else {
            return Err(EnvError::NotRunning);
        };
        let right_action = if self.disc_left { 0 } else { 1 };
        Ok(Step {
            observation: Observation::Image(Self::view(self.disc_left)),
            reward: if *a == right_action { 1.0 } else { 0.0 },
            terminated: true,
            truncated: false,
        })
    }
}

/// Local descriptors only: no colour layout and no grid fill-in, which would see the places.
fn arrangement_params(composites: bool) -> RlvcParams {
    let mut params = RlvcParams {
        interactions: 200,
        max_episode_steps: 1,
        composites,
        ..RlvcParams::default()
    };
    params.features.detector = crate::vision::DetectorKind::Dog;
    params.features.appearance = crate::vision::AppearanceConfig::off();
    params.features.dense.fill_below = 0;
    params
}

fn arrangement_percept(disc_left: bool, params: &RlvcParams) -> PerceptFeatures {
    PerceptFeatures::of(
        &Observation::Image(Arrangement::view(disc_left)),
        &params.features,
    )
    .unwrap()
}

#[test]
fn views_that_differ_only_in_their_layout_are_split_by_a_composite_alone() {
    let params = arrangement_params(false);
    // What makes the task: each view's descriptors are all present in the other.
    let (left, right) = (
        arrangement_percept(true, &params),
        arrangement_percept(false, &params),
    );
    let eps2 = params.features.epsilon().powi(2);
    assert!(left.descriptor_count() >= 2, "{}", left.descriptor_count());
    for (a, b) in [(&left, &right), (&right, &left)] {
        let PerceptFeatures::Descriptors { dim, rows, .. } = a else {
            panic!("an image percept")
        };
        for row in rows.chunks_exact(*dim) {
            assert!(b.has(&Feature::Descriptor(row.to_vec()), eps2));
        }
    }

    let learn_with = |params: &RlvcParams| {
        let mut env = Arrangement { disc_left: true };
        learn(
            &mut env,
            params,
            Seed(3),
            &LocalExecutor::new(1).unwrap(),
            &mut |_| {},
        )
        .unwrap()
    };
    let plain = learn_with(&params);
    assert_eq!(plain.model.classifier.n_classes, 1);
    assert!(
        matches!(plain.stopped, StopReason::NoSignificantFeature { .. }),
        "{}",
        plain.stopped
    );

    let with_composites = learn_with(&arrangement_params(true));
    let model = &with_composites.model;
    assert_eq!(with_composites.stopped, StopReason::NoAliasedClass);
    assert!(
        model
            .classifier
            .features
            .iter()
            .all(|f| matches!(f, Feature::Composite(_)))
    );
    assert_eq!(model.act(&left), 0);
    assert_eq!(model.act(&right), 1);
    // `vcp act -v` names the composite and where it was found, in the view that has it.
    let with_composite = if model.classifier.path(&left).0.iter().any(|&(_, hit)| hit) {
        &left
    } else {
        &right
    };
    let (tests, _) = model.classifier.path(with_composite);
    let explained: Vec<String> = tests
        .iter()
        .map(|&(f, _)| model.classifier.features[f].explain(with_composite, &model.features))
        .collect();
    assert!(
        explained
            .iter()
            .any(|e| e.starts_with("the composite [d:") && e.contains("found at (")),
        "{explained:?}"
    );
    // The model file keeps the composite as a tree, and reads back the same.
    model.validate().unwrap();
    let json = serde_json::to_string(model).unwrap();
    assert!(json.contains("\"composite\""), "{json}");
    assert_eq!(&serde_json::from_str::<RlvcModel>(&json).unwrap(), model);
}

#[test]
fn memoised_composite_occurrences_equal_the_direct_computation() {
    let mut rng = Seed(21).rng();
    let dim = 4;
    // Three descriptor kinds, each percept holding some of them at random places.
    let kinds: Vec<Vec<f32>> = (0..3)
        .map(|k| (0..dim).map(|i| (k * dim + i) as f32).collect())
        .collect();
    let percepts: Vec<Arc<PerceptFeatures>> = (0..30)
        .map(|_| {
            let n = rng.random_range(0..8);
            let mut rows = Vec::new();
            let mut positions = Vec::new();
            for _ in 0..n {
                rows.extend(&kinds[rng.random_range(0..3)]);
                positions.push([
                    rng.random_range(0..6) as f32 * 2.0,
                    rng.random_range(0..4) as f32 * 2.0,
                ]);
            }
            Arc::new(PerceptFeatures::Descriptors {
                dim,
                rows,
                positions,
                appearance: Vec::new(),
            })
        })
        .collect();
    let refs: Vec<&PerceptFeatures> = percepts.iter().map(|p| p.as_ref()).collect();
    let pairs = draw_composites(&refs, &[], 40, 1.0, Seed(4));
    assert!(pairs.len() >= 10, "{}", pairs.len());
    // A second level: composites of the drawn ones (and of descriptors) found in the percepts.
    let mut direct = OccurrenceMemo::new(&percepts, None, 0.1);
    let firsts: Vec<(Feature, Arc<Occurrences>)> = pairs
        .iter()
        .take(5)
        .map(|f| (f.clone(), direct.occurrences(f).unwrap()))
        .collect();
    let nested = draw_composites(&refs, &firsts, 40, 1.0, Seed(5));
    assert!(nested.iter().any(|f| match f {
        Feature::Composite(c) => c.depth() >= 2,
        _ => false,
    }));
    let set = PerceptSet::new(percepts.clone());
    for index in [None, set.descriptor_index()] {
        let mut memo = OccurrenceMemo::new(&percepts, index, 0.1);
        for component in pairs
            .iter()
            .chain(&nested)
            .chain(&[Feature::Descriptor(kinds[1].clone())])
        {
            let found = memo.occurrences(component).unwrap();
            for (i, p) in percepts.iter().enumerate() {
                assert_eq!(found.of(i), p.occurrences(component, 0.01).as_slice());
            }
        }
    }
    // Drawn composites are found where they were drawn from, and are a pure function of the seed.
    assert!(pairs.iter().all(|c| refs.iter().any(|p| p.has(c, 0.01))));
    assert_eq!(pairs, draw_composites(&refs, &[], 40, 1.0, Seed(4)));
}

#[test]
fn composite_parameters_and_files_with_broken_composites_are_refused() {
    let bad_tolerance = RlvcParams {
        composite_tolerance: f32::NAN,
        ..RlvcParams::default()
    };
    assert!(
        bad_tolerance
            .validate()
            .unwrap_err()
            .to_string()
            .contains("composite_tolerance")
    );
    let no_pairs = RlvcParams {
        composite_pairs: 0,
        ..RlvcParams::default()
    };
    assert!(
        no_pairs
            .validate()
            .unwrap_err()
            .to_string()
            .contains("composite_pairs")
    );
    let of_a_bit = Feature::Composite(Box::new(Composite {
        first: Feature::Bit(0),
        second: Feature::Descriptor(vec![0.0]),
        offset: [1.0, 0.0],
        tolerance: 1.0,
    }));
    assert!(
        of_a_bit
            .validate()
            .unwrap_err()
            .0
            .contains("bit or a threshold")
    );
    // A vector task has no positions to arrange: composites are refused there.
    let mut env = Corridor { cell: 0 };
    let params = RlvcParams {
        composites: true,
        ..small_params()
    };
    let refused = learn(
        &mut env,
        &params,
        Seed(1),
        &LocalExecutor::new(1).unwrap(),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(refused.to_string().contains("composites"), "{refused}");
}
