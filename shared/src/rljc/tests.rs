use super::*;
use crate::env::{Action, EnvError, Environment, Observation, Space, Step};
use crate::exec::LocalExecutor;
use crate::rlvc::{Feature, Node, PerceptFeatures, StopReason};
use crate::seed::Seed;
use rand::RngExt;

/// A one-cell corridor with a continuous push a ∈ [0, 1]: a push of at least `threshold`
/// reaches the goal (reward 1, terminal), a weaker one leaves the agent where it is. The
/// percept never changes, so only the action can explain the value.
struct PushCorridor {
    threshold: f32,
}

impl Environment for PushCorridor {
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![0.0],
            high: vec![1.0],
        }
    }
    fn action_space(&self) -> Space {
        Space::Box {
            low: vec![0.0],
            high: vec![1.0],
        }
    }
    fn reset(&mut self, _seed: Seed) -> Observation {
        Observation::Vector(vec![0.5])
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Continuous(a) = action else {
            return Err(EnvError::NotRunning);
        };
        let reached = a[0] >= self.threshold;
        Ok(Step::towards_goal(
            Observation::Vector(vec![0.5]),
            reached,
            1.0,
            0.0,
        ))
    }
}

fn corridor_params() -> RljcParams {
    RljcParams {
        interactions: 400,
        // Every midpoint of the observed pushes is a candidate: the true cut is among them.
        action_thresholds: 1000,
        ..RljcParams::default()
    }
}

#[test]
fn a_continuous_corridor_is_split_once_on_the_action_at_the_true_threshold() {
    let threshold = 0.3;
    let run = learn_observed(
        &mut PushCorridor { threshold },
        &corridor_params(),
        Seed(11),
        &LocalExecutor::new(2).unwrap(),
        &mut |_, _| Ok(()),
    )
    .unwrap();
    let classifier = &run.model.classifier;
    assert_eq!(classifier.n_classes, 2, "{classifier:?}");
    let [
        JointFeature::ActionBelow {
            dim: 0,
            threshold: t,
        },
    ] = classifier.features[..]
    else {
        panic!("expected one action split, got {:?}", classifier.features);
    };
    assert!((t - threshold).abs() < 0.02, "split at {t}");
    assert_eq!(run.stopped, StopReason::NoAliasedClass);
    // Below the cut the agent stays (Q = γ·1), above it reaches the goal (Q = 1).
    let percept = PerceptFeatures::Vector(vec![0.5]);
    let below = classifier.classify(&percept, &[t - 0.01]);
    let above = classifier.classify(&percept, &[t + 0.01]);
    assert!((run.model.q[above] - 1.0).abs() < 1e-9);
    assert!((run.model.q[below] - 0.9).abs() < 1e-9);
    let greedy = run.model.greedy(&percept);
    assert_eq!(greedy.class, above);
    assert!(greedy.action[0] >= threshold, "{greedy:?}");
}

#[test]
fn value_iteration_on_joint_classes_matches_a_hand_solved_case() {
    let discount = 0.9;
    // Class 0: one sample reaches the goal (+1), one stays in a percept whose only compatible
    // class is 0: Q0 = (1 + γ·Q0) / 2 = 1 / (2 − γ).
    // Class 1: a step cost of −1 to a percept compatible with classes 1 and 2, where class 2
    // has no sample and must not count: Q1 = −1 + γ·Q1 = −1 / (1 − γ) (not −1, which
    // counting class 2's empty 0 would give).
    let samples = [
        JointSample {
            class: 0,
            reward: 1.0,
            next: None,
        },
        JointSample {
            class: 0,
            reward: 0.0,
            next: Some(0),
        },
        JointSample {
            class: 1,
            reward: -1.0,
            next: Some(1),
        },
    ];
    let compatible = vec![vec![0], vec![1, 2]];
    let solution = solve_joint_classes(&samples, &compatible, 3, discount);
    assert!(
        (solution.q[0] - 1.0 / (2.0 - discount)).abs() < 1e-8,
        "{solution:?}"
    );
    assert!(
        (solution.q[1] + 1.0 / (1.0 - discount)).abs() < 1e-8,
        "{solution:?}"
    );
    assert_eq!(solution.samples, vec![2, 1, 0]);
    assert!((solution.values[1] - solution.q[1]).abs() < 1e-12);
    assert!(solution.iterations > 10, "converged suspiciously fast");
}

/// A joint classifier over [0, 2π) × [0, 1] with percept tests on a value and action tests on
/// both components, its Q drawn at random.
fn sample_model(seed: u64) -> RljcModel {
    let mut classifier = JointClassifier::single_class(
        0.1,
        ActionBox {
            low: vec![0.0, 0.0],
            high: vec![std::f32::consts::TAU, 1.0],
        },
    );
    let mut rng = Seed(seed).rng();
    for _ in 0..12 {
        let class = rng.random_range(0..classifier.n_classes);
        let feature = match rng.random_range(0..3) {
            0 => JointFeature::Percept(Feature::Below {
                index: 0,
                threshold: rng.random_range(0.0..1.0),
            }),
            1 => JointFeature::ActionBelow {
                dim: 0,
                threshold: rng.random_range(0.1..6.2),
            },
            _ => JointFeature::ActionBelow {
                dim: 1,
                threshold: rng.random_range(0.05..0.95),
            },
        };
        classifier.split(class, feature);
    }
    let n = classifier.n_classes;
    RljcModel {
        q: (0..n).map(|_| rng.random_range(-1.0..1.0)).collect(),
        // Some classes without samples: they must never be chosen.
        samples: (0..n).map(|c| if c % 5 == 4 { 0 } else { 3 }).collect(),
        classifier,
        features: crate::vision::FeatureConfig::default(),
    }
}

#[test]
fn the_greedy_action_lies_in_the_optimal_compatible_leaf_box() {
    for seed in 0..20 {
        let model = sample_model(seed);
        model.classifier.validate().unwrap();
        let mut rng = Seed(1000 + seed).rng();
        for _ in 0..50 {
            let percept = PerceptFeatures::Vector(vec![rng.random_range(0.0..1.0)]);
            let greedy = model.greedy(&percept);
            let leaves = model.classifier.compatible(&percept);
            let best = leaves
                .iter()
                .filter(|l| model.samples[l.class] > 0)
                .map(|l| model.q[l.class])
                .fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(greedy.value, Some(best), "seed {seed}");
            assert!(
                greedy.region.contains(&greedy.action),
                "seed {seed}: {:?} outside {:?}",
                greedy.action,
                greedy.region
            );
            assert!(model.samples[greedy.class] > 0);
            // The action seeker's action is classified into the very leaf it was sought in.
            assert_eq!(
                model.classifier.classify(&percept, &greedy.action),
                greedy.class,
                "seed {seed}"
            );
            assert_eq!(model.value(&percept), Some(best));
        }
    }
}

#[test]
fn compatible_leaves_partition_the_action_box() {
    let model = sample_model(3);
    let percept = PerceptFeatures::Vector(vec![0.4]);
    let leaves = model.classifier.compatible(&percept);
    let mut rng = Seed(5).rng();
    for _ in 0..500 {
        let a = [
            rng.random_range(0.0..std::f32::consts::TAU),
            rng.random_range(0.0..1.0),
        ];
        let holding: Vec<usize> = leaves
            .iter()
            .filter(|l| l.region.contains(&a))
            .map(|l| l.class)
            .collect();
        assert_eq!(holding, vec![model.classifier.classify(&percept, &a)]);
    }
}

#[test]
fn ties_between_leaves_go_to_the_lowest_actions() {
    let mut classifier = JointClassifier::single_class(
        0.1,
        ActionBox {
            low: vec![0.0],
            high: vec![1.0],
        },
    );
    classifier.split(
        0,
        JointFeature::ActionBelow {
            dim: 0,
            threshold: 0.5,
        },
    );
    let model = RljcModel {
        q: vec![0.7, 0.7],
        samples: vec![4, 4],
        classifier,
        features: crate::vision::FeatureConfig::default(),
    };
    let greedy = model.greedy(&PerceptFeatures::Vector(vec![0.0]));
    assert_eq!(greedy.action, vec![0.25]);
    assert_eq!(greedy.class, 1, "the new class holds the actions below 0.5");
}

#[test]
fn a_malformed_model_is_refused_with_the_reason() {
    let mut model = sample_model(1);
    model.q.pop();
    assert!(model.validate().unwrap_err().0.contains("values of Q"));
    let mut model = sample_model(1);
    model.classifier.features.push(JointFeature::ActionBelow {
        dim: 7,
        threshold: 0.5,
    });
    assert!(
        model
            .validate()
            .unwrap_err()
            .0
            .contains("action component 7")
    );
    let mut model = sample_model(1);
    model.classifier.nodes[0] = Node::Leaf { class: 99 };
    assert!(model.validate().is_err());
}

#[test]
fn learning_refuses_discrete_actions() {
    let mut grid = crate::env::GridworldParams {
        layout: "#####\n#S.G#\n#####".into(),
        ..Default::default()
    }
    .build()
    .unwrap();
    let err = learn_observed(
        &mut grid,
        &RljcParams::default(),
        Seed(0),
        &LocalExecutor::new(1).unwrap(),
        &mut |_, _| Ok(()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("box"), "{err}");
}

#[test]
fn the_model_is_the_same_with_any_number_of_threads() {
    let run = |threads| {
        learn_observed(
            &mut PushCorridor { threshold: 0.6 },
            &corridor_params(),
            Seed(4),
            &LocalExecutor::new(threads).unwrap(),
            &mut |_, _| Ok(()),
        )
        .unwrap()
        .model
    };
    assert_eq!(run(1), run(3));
}
