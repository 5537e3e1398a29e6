use super::*;
use crate::env::{Action, EnvError, Environment, Observation, Space, Step};
use crate::exec::LocalExecutor;
use crate::rlvc::{Feature, Node, PerceptFeatures, StopReason};
use crate::seed::Seed;
use rand::RngExt;

/// [0, 1]: the percepts and the pushes of the test tasks below.
fn unit_box() -> Space {
    Space::Box {
        low: vec![0.0],
        high: vec![1.0],
    }
}

/// A one-cell corridor with a continuous push a ∈ [0, 1]: a push of at least `threshold`
/// reaches the goal (reward 1, terminal), a weaker one leaves the agent where it is. The
/// percept never changes, so only the action can explain the value.
struct PushCorridor {
    threshold: f32,
}

impl Environment for PushCorridor {
    fn observation_space(&self) -> Space {
        unit_box()
    }
    fn action_space(&self) -> Space {
        unit_box()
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
    assert_eq!(classifier.tree.n_classes, 2, "{classifier:?}");
    let [
        JointFeature::ActionBelow {
            dim: 0,
            threshold: t,
        },
    ] = classifier.tree.features[..]
    else {
        panic!(
            "expected one action split, got {:?}",
            classifier.tree.features
        );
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
        let class = rng.random_range(0..classifier.tree.n_classes);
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
    // The heading wraps around: the seeker looks across its ends.
    classifier.periodic = Some(vec![true, false]);
    let n = classifier.tree.n_classes;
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
                greedy
                    .region
                    .holds(&greedy.action, &model.classifier.actions),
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
            .filter(|l| l.region.holds(&a, &model.classifier.actions))
            .map(|l| l.class)
            .collect();
        assert_eq!(holding, vec![model.classifier.classify(&percept, &a)]);
    }
}

#[test]
fn the_action_seeker_finds_the_peak_of_q_across_the_boxes_and_a_periodic_components_ends() {
    // Four parts of [0, 4): Q of [0, 1), [1, 2), [2, 3), [3, 4).
    let model = |q: Vec<f64>, periodic: bool| {
        let mut classifier = JointClassifier::action_grid(
            0.1,
            ActionBox {
                low: vec![0.0],
                high: vec![4.0],
            },
            &[4],
        );
        classifier.periodic = Some(if periodic { vec![true] } else { Vec::new() });
        let mut by_class = vec![0.0; 4];
        for (part, q) in q.into_iter().enumerate() {
            let centre = part as f32 + 0.5;
            by_class[classifier.classify(&PerceptFeatures::Vector(vec![0.0]), &[centre])] = q;
        }
        RljcModel {
            q: by_class,
            samples: vec![3; 4],
            classifier,
            features: crate::vision::FeatureConfig::default(),
        }
    };
    let act = |m: &RljcModel| m.greedy(&PerceptFeatures::Vector(vec![0.0])).action[0];
    // Level neighbours: the centre.
    assert_eq!(act(&model(vec![0.5, 1.0, 0.5, 0.0], false)), 1.5);
    // A better neighbour above pulls the action towards it: the parabola through the
    // centres (0.5, 0.6), (1.5, 1.0), (2.5, 0.9) peaks at 1.5 + 0.5 · 0.3 / 0.5 = 1.8.
    let pulled = act(&model(vec![0.6, 1.0, 0.9, 0.0], false));
    assert!((pulled - 1.8).abs() < 1e-5, "{pulled}");
    // A model written before this seeker (no `periodic` key) keeps acting at the centre.
    let mut old = model(vec![0.6, 1.0, 0.9, 0.0], false);
    old.classifier.periodic = None;
    assert_eq!(act(&old), 1.5);
    // A peak beyond the box stops at its border.
    let at_border = act(&model(vec![0.0, 1.0, 1.0, 0.0], false));
    assert_eq!(at_border, 2.0f32.next_down());
    // At the end of the space, Q falling away from it puts the action at the end...
    assert_eq!(act(&model(vec![1.0, 0.9, 0.0, 0.2], false)), 0.0);
    assert_eq!(act(&model(vec![0.0, 0.1, 0.5, 1.0], false)), 4.0);
    // ...unless the component wraps: then [3, 4) is [0, 1)'s neighbour below, and the
    // parabola through (−0.5, 0.2), (0.5, 1.0), (1.5, 0.9) peaks at 0.5 + 0.35 / 0.9.
    let wrapped = act(&model(vec![1.0, 0.9, 0.0, 0.2], true));
    assert!((wrapped - (0.5 + 0.35 / 0.9)).abs() < 1e-5, "{wrapped}");
    // Level across the wrap: the peak is the shared end, 0 (the same heading as 4).
    assert_eq!(act(&model(vec![1.0, 0.2, 0.0, 1.0], true)), 0.0);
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
    model
        .classifier
        .tree
        .features
        .push(JointFeature::ActionBelow {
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
    model.classifier.tree.nodes[0] = Node::Leaf { class: 99 };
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

#[test]
fn an_action_grid_cuts_each_component_into_equal_parts_for_every_percept() {
    let actions = ActionBox {
        low: vec![0.0, -1.0],
        high: vec![4.0, 1.0],
    };
    let classifier = JointClassifier::action_grid(0.1, actions.clone(), &[4, 2]);
    classifier.validate().unwrap();
    assert_eq!(classifier.tree.n_classes, 8);
    // Three heading cuts and one cut of the second component, shared by the four parts.
    assert_eq!(classifier.action_features(), 4);
    assert_eq!(classifier.tree.nodes.len(), 15, "7 tests, 8 leaves");
    let leaves = classifier.compatible(&PerceptFeatures::Vector(vec![0.3]));
    assert_eq!(leaves.len(), 8);
    // Walk order is the lowest actions first, heading by heading part, then the second
    // component's halves.
    let boxes: Vec<(Vec<f32>, Vec<f32>)> = leaves
        .iter()
        .map(|l| (l.region.low.clone(), l.region.high.clone()))
        .collect();
    let mut expected = Vec::new();
    for part in 0..4 {
        for half in 0..2 {
            let (a, b) = (part as f32, -1.0 + half as f32);
            expected.push((vec![a, b], vec![a + 1.0, b + 1.0]));
        }
    }
    assert_eq!(boxes, expected);
    let classes: std::collections::BTreeSet<usize> = leaves.iter().map(|l| l.class).collect();
    assert_eq!(classes.len(), 8, "one class per part");
    // No entries: the thesis's single class; a component without an entry is not cut.
    assert_eq!(
        JointClassifier::action_grid(0.1, actions.clone(), &[]),
        JointClassifier::single_class(0.1, actions.clone())
    );
    assert_eq!(
        JointClassifier::action_grid(0.1, actions, &[3])
            .tree
            .n_classes,
        3
    );
}

#[test]
fn learning_starts_from_the_initial_action_parts_and_refuses_bad_ones() {
    // The push corridor's true cut 0.5 is the middle of two initial parts: they explain every
    // residual, and nothing is left to split.
    let params = RljcParams {
        initial_action_parts: vec![2],
        ..corridor_params()
    };
    let run = learn_observed(
        &mut PushCorridor { threshold: 0.5 },
        &params,
        Seed(2),
        &LocalExecutor::new(1).unwrap(),
        &mut |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!(run.model.classifier.tree.n_classes, 2);
    assert_eq!(
        run.model.classifier.tree.features,
        vec![JointFeature::ActionBelow {
            dim: 0,
            threshold: 0.5
        }]
    );
    assert_eq!(run.stopped, StopReason::NoAliasedClass);
    // The upper class reaches the goal: where Q falls away from the end of the box, the
    // action seeker goes to the end.
    let greedy = run.model.greedy(&PerceptFeatures::Vector(vec![0.5]));
    assert_eq!(greedy.action, vec![1.0]);

    for (parts, what) in [
        (vec![0], "in 1..=64"),
        (vec![2, 2], "one entry per action component"),
        (vec![64, 64], "at most max_classes"),
    ] {
        let err = learn_observed(
            &mut PushCorridor { threshold: 0.5 },
            &RljcParams {
                initial_action_parts: parts.clone(),
                ..corridor_params()
            },
            Seed(2),
            &LocalExecutor::new(1).unwrap(),
            &mut |_, _| Ok(()),
        )
        .unwrap_err();
        assert!(err.is_bad_input(), "{parts:?}: {err}");
        assert!(err.to_string().contains("initial_action_parts"), "{err}");
        assert!(err.to_string().contains(what), "{parts:?}: {err}");
    }
}

#[test]
fn a_shared_perceptual_split_copies_the_regions_action_partition() {
    let actions = ActionBox {
        low: vec![0.0],
        high: vec![4.0],
    };
    let mut classifier = JointClassifier::action_grid(0.1, actions, &[4]);
    // A finer cut of one part first (class 0 holds [3, 4)): the region holds five classes.
    let finer = classifier
        .split(
            0,
            JointFeature::ActionBelow {
                dim: 0,
                threshold: 3.5,
            },
        )
        .unwrap();
    let boxes_of = |c: &JointClassifier, x: f32| {
        c.compatible(&PerceptFeatures::Vector(vec![x]))
            .into_iter()
            .map(|l| (l.region.low[0], l.region.high[0], l.class))
            .collect::<Vec<_>>()
    };
    let before = boxes_of(&classifier, 0.2);
    assert_eq!(classifier.region_root(finer), Some(0));
    assert_eq!(classifier.region_classes(finer), Some(5));
    let below = Feature::Below {
        index: 0,
        threshold: 0.5,
    };
    assert_eq!(
        classifier.split_percept_region(finer, below.clone()),
        Some(5)
    );
    classifier.validate().unwrap();
    assert_eq!(classifier.tree.n_classes, 10);
    // Views without the feature keep their classes; views with it get the same boxes, as new
    // classes.
    assert_eq!(boxes_of(&classifier, 0.7), before);
    let split: Vec<_> = boxes_of(&classifier, 0.2);
    assert_eq!(
        split.iter().map(|b| (b.0, b.1)).collect::<Vec<_>>(),
        before.iter().map(|b| (b.0, b.1)).collect::<Vec<_>>()
    );
    assert_eq!(
        split.iter().map(|b| b.2).collect::<Vec<_>>(),
        (5..10).collect::<Vec<_>>()
    );
    // The next region split of a class below the perceptual test divides only its side.
    assert_eq!(classifier.region_classes(7), Some(5));
    assert_eq!(classifier.region_root(0), classifier.region_root(finer));
    assert_ne!(classifier.region_root(0), classifier.region_root(7));
    let other = Feature::Below {
        index: 0,
        threshold: 0.1,
    };
    assert_eq!(classifier.split_percept_region(7, other), Some(5));
    classifier.validate().unwrap();
    assert_eq!(boxes_of(&classifier, 0.7), before);
    assert_eq!(
        boxes_of(&classifier, 0.05)
            .iter()
            .map(|b| b.2)
            .collect::<Vec<_>>(),
        (10..15).collect::<Vec<_>>()
    );
    for x in [0.05, 0.2, 0.7] {
        for leaf in classifier.compatible(&PerceptFeatures::Vector(vec![x])) {
            let a = leaf.region.centre();
            assert_eq!(
                classifier.classify(&PerceptFeatures::Vector(vec![x]), &a),
                leaf.class
            );
        }
    }
}

/// Two rooms and a continuous push a ∈ [0, 1]: in room 0 a push of at least 0.5 reaches the
/// goal, in room 1 one below 0.5 does; any other push leaves the agent where it is. The room
/// and the push together explain the value.
struct TwoRooms {
    room: usize,
}

impl Environment for TwoRooms {
    fn observation_space(&self) -> Space {
        unit_box()
    }
    fn action_space(&self) -> Space {
        unit_box()
    }
    fn reset(&mut self, seed: Seed) -> Observation {
        self.room = seed.rng().random_range(0..2);
        Observation::Vector(vec![self.room as f32])
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let Action::Continuous(a) = action else {
            return Err(EnvError::NotRunning);
        };
        let reached = (a[0] >= 0.5) == (self.room == 0);
        Ok(Step::towards_goal(
            Observation::Vector(vec![self.room as f32]),
            reached,
            1.0,
            0.0,
        ))
    }
}

#[test]
fn shared_perceptual_splits_keep_every_views_classes_on_one_set_of_percepts() {
    let params = RljcParams {
        initial_action_parts: vec![2],
        shared_percept_splits: true,
        max_episode_steps: 5,
        ..corridor_params()
    };
    let run = learn_observed(
        &mut TwoRooms { room: 0 },
        &params,
        Seed(3),
        &LocalExecutor::new(1).unwrap(),
        &mut |_, _| Ok(()),
    )
    .unwrap();
    let model = &run.model;
    model.validate().unwrap();
    // One split of the rooms, over both halves of the pushes: four classes, each room's best
    // push in the half that reaches its goal.
    assert_eq!(model.classifier.tree.n_classes, 4, "{:?}", model.classifier);
    let tests_on_percepts = model
        .classifier
        .tree
        .nodes
        .iter()
        .filter(|n| {
            matches!(n, Node::Test { feature, .. }
                if !model.classifier.tree.features[*feature].is_action())
        })
        .count();
    assert_eq!(
        tests_on_percepts, 1,
        "one split of the rooms for both halves"
    );
    assert!(
        matches!(&model.classifier.tree.nodes[0], Node::Test { feature, .. }
            if !model.classifier.tree.features[*feature].is_action()),
        "the rooms' test comes before the pushes' cut"
    );
    // Each room's best push is an end of the box, where Q falls away from it.
    for (room, best_half) in [(0.0f32, 1.0f32), (1.0, 0.0)] {
        let percept = PerceptFeatures::Vector(vec![room]);
        let leaves = model.classifier.compatible(&percept);
        assert_eq!(leaves.len(), 2);
        assert_eq!(
            model.greedy(&percept).action,
            vec![best_half],
            "room {room}"
        );
    }
    assert_eq!(run.stopped, StopReason::NoAliasedClass);

    // With room for one class more, the rooms' split (two classes more, one per half) is held
    // back: refinement stopped at the cap, not for want of a significant feature.
    let capped = learn_observed(
        &mut TwoRooms { room: 0 },
        &RljcParams {
            max_classes: 3,
            ..params
        },
        Seed(3),
        &LocalExecutor::new(1).unwrap(),
        &mut |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!(capped.model.classifier.tree.n_classes, 2);
    assert_eq!(capped.stopped, StopReason::ClassCap);
}

#[test]
fn a_joint_classifier_file_keeps_the_tree_keys_beside_the_action_box() {
    let actions = ActionBox {
        low: vec![0.0],
        high: vec![1.0],
    };
    let mut classifier = JointClassifier::single_class(0.25, actions);
    let bit = JointFeature::Percept(Feature::Bit(3));
    classifier.split(0, bit).unwrap();
    let text = serde_json::to_string(&classifier).unwrap();
    // The keys model files have always had, in their order: the tree's, then the box.
    let at = |key: &str| text.find(&format!("\"{key}\":")).unwrap();
    let order = ["features", "epsilon", "nodes", "n_classes", "actions"].map(at);
    assert!(order.is_sorted(), "{text}");
    assert!(text.contains("\"epsilon\":0.25,") && text.contains("\"n_classes\":2,"));
    let read: JointClassifier = serde_json::from_str(&text).unwrap();
    assert_eq!(read, classifier);
    // A file written before the key: no periodic flags at all.
    let before = text.replace(",\"periodic\":[]", "");
    assert_ne!(before, text);
    let read: JointClassifier = serde_json::from_str(&before).unwrap();
    assert_eq!(read.periodic, None);
    // On the wire (postcard), the same six fields in a row, and back.
    let tree = &classifier.tree;
    let flat = (
        &tree.features,
        tree.epsilon,
        &tree.nodes,
        tree.n_classes,
        &classifier.actions,
        &classifier.periodic,
    );
    let bytes = postcard::to_allocvec(&classifier).unwrap();
    assert_eq!(bytes, postcard::to_allocvec(&flat).unwrap());
    let read: JointClassifier = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(read, classifier);
}
