//! Tests of the thesis's tasks: dynamics, noise statistics, terminal states, solvers and
//! determinism under a seed.

use super::*;
use crate::seed::Seed;

fn all_default_tasks() -> Vec<TaskSpec> {
    vec![
        TaskSpec::BinaryGridworld(BinaryGridworldParams::default()),
        TaskSpec::VisualGridworld(VisualGridworldParams::default()),
        TaskSpec::VisualGridworld(VisualGridworldParams {
            preset: "large".into(),
            slip: 0.2,
            ..VisualGridworldParams::default()
        }),
        TaskSpec::Navigation(NavigationParams::default()),
        TaskSpec::ContinuousNavigation(NavigationParams::default()),
        TaskSpec::ContinuousNavigation(NavigationParams {
            actions: Some(NavigationActions::HeadingAndLength),
            ..NavigationParams::default()
        }),
        TaskSpec::Campus(CampusParams::default()),
        TaskSpec::Campus(photographed_campus()),
        TaskSpec::CarOnTheHill(CarOnHillParams::default()),
        TaskSpec::CarOnTheHill(CarOnHillParams {
            observation: CarObservation::State,
            start: None,
            ..CarOnHillParams::default()
        }),
    ]
}

#[test]
fn every_task_is_deterministic_under_a_seed_and_stays_in_its_spaces() {
    for spec in all_default_tasks() {
        spec.validate()
            .unwrap_or_else(|e| panic!("{}: {e:?}", spec.name()));
        check_environment(|| spec.build().unwrap(), Seed(21), 60)
            .unwrap_or_else(|e| panic!("{}: {e}", spec.name()));
    }
}

#[test]
fn binary_percepts_encode_row_and_column_then_random_bits() {
    let mut env = BinaryGridworldParams::default().build().unwrap();
    assert_eq!(
        env.informative_bits(),
        6,
        "7×7 grid: 3 row bits and 3 column bits"
    );
    let Observation::Vector(bits) = env.reset(Seed(0)) else {
        panic!()
    };
    assert_eq!(bits.len(), 10);
    // The start is at row 1, column 1: 001 001.
    assert_eq!(&bits[..6], &[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    let mut distractors = std::collections::BTreeSet::new();
    for _ in 0..20 {
        let step = env.step(&Action::Discrete(0)).unwrap();
        let Observation::Vector(bits) = step.observation else {
            panic!()
        };
        assert_eq!(
            &bits[..6],
            &[0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
            "blocked upwards: same cell"
        );
        distractors.insert(bits[6..].iter().map(|&b| b as u8).collect::<Vec<_>>());
    }
    assert!(
        distractors.len() > 4,
        "distractor bits must change from step to step"
    );
}

#[test]
fn visual_gridworld_presets_and_views() {
    let large = GridLayout::parse(layout_preset("large").unwrap()).unwrap();
    assert_eq!(
        large.n_states(),
        47,
        "the thesis's large topology has 47 empty cells"
    );
    let env = VisualGridworldParams::default().build().unwrap();
    let n = env.layout().n_states();
    let views: Vec<_> = (0..n).map(|s| env.view_of(s).unwrap().clone()).collect();
    for a in 0..n {
        assert_eq!(views[a].dimensions(), (48, 48));
        for b in a + 1..n {
            assert_ne!(views[a], views[b], "cells {a} and {b} look the same");
        }
    }
    let mut env = VisualGridworldParams::default().build().unwrap();
    let Observation::Image(first) = env.reset(Seed(3)) else {
        panic!()
    };
    assert_eq!(&first, &views[env.layout().starts()[0]]);
    // Too large a view for the photo is refused, naming the key.
    let err = VisualGridworldParams {
        view: 500,
        ..VisualGridworldParams::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(err.key, "view");
    assert!(
        err.expected.contains("coffee") && err.expected.contains("600×400"),
        "{}",
        err.expected
    );
}

#[test]
fn navigation_moves_by_the_step_with_the_configured_noise() {
    let params = NavigationParams {
        start: Some([0.5, 0.5]),
        noise: 0.02,
        ..NavigationParams::default()
    };
    let mut env = params.build(NavigationActions::Moves).unwrap();
    let (mut sum, mut sum_sq, mut dy_sq) = (0.0, 0.0, 0.0);
    let n = 2000;
    for i in 0..n {
        env.reset(Seed(i));
        env.step(&Action::Discrete(1)).unwrap();
        let TrueState::Position { x, y } = env.true_state() else {
            panic!()
        };
        let dx = x - 0.5;
        sum += dx;
        sum_sq += dx * dx;
        dy_sq += (y - 0.5) * (y - 0.5);
    }
    let mean = sum / n as f64;
    let sd = (sum_sq / n as f64 - mean * mean).sqrt();
    assert!((mean - 0.05).abs() < 0.002, "mean move {mean}");
    assert!((sd - 0.02).abs() < 0.002, "deviation along the move {sd}");
    assert!(
        ((dy_sq / n as f64).sqrt() - 0.02).abs() < 0.002,
        "deviation across the move"
    );
}

#[test]
fn navigation_ends_in_the_goal_and_knows_its_optimum() {
    let params = NavigationParams {
        start: Some([0.5, 0.9]),
        noise: 0.0,
        ..NavigationParams::default()
    };
    let mut env = params.build(NavigationActions::Moves).unwrap();
    env.reset(Seed(0));
    // x must go from 0.5 to 0.85: 7 moves of 0.05 to the right.
    assert_eq!(env.optimal_steps_to_go(), Some(7.0));
    assert_eq!(env.optimal_action(0.5, 0.9), Action::Discrete(1));
    // Below the goal's top edge only "right" helps; beside its left edge only "down"; far from
    // it both; the optimal action is always among the optimal moves.
    assert_eq!(env.optimal_moves(0.5, 0.9), vec![1]);
    assert_eq!(env.optimal_moves(0.9, 0.3), vec![2]);
    assert_eq!(env.optimal_moves(0.2, 0.2), vec![1, 2]);
    for (x, y) in [(0.5, 0.9), (0.9, 0.3), (0.2, 0.2), (0.03, 0.97)] {
        let Action::Discrete(best) = env.optimal_action(x, y) else {
            panic!()
        };
        assert!(env.optimal_moves(x, y).contains(&best), "({x}, {y})");
    }
    for k in 1..=7 {
        let step = env.step(&Action::Discrete(1)).unwrap();
        assert_eq!(step.terminated, k == 7, "step {k}");
        if k == 7 {
            assert_eq!(step.reward, 1.0);
        }
    }
    assert!(env.succeeded());

    let mut continuous = params.build(NavigationActions::Heading).unwrap();
    continuous.reset(Seed(0));
    continuous.step(&Action::Continuous(vec![0.0])).unwrap();
    let TrueState::Position { x, y } = continuous.true_state() else {
        panic!()
    };
    assert!((x - 0.55).abs() < 1e-9 && (y - 0.9).abs() < 1e-9);
    assert_eq!(continuous.optimal_steps_from(0.5, 0.9), Some(7.0));
    assert!(
        continuous.step(&Action::Discrete(1)).is_err(),
        "a discrete action is refused"
    );
}

#[test]
fn a_window_larger_than_the_photo_is_refused() {
    let err = NavigationParams {
        window: 900,
        ..NavigationParams::default()
    }
    .validate(NavigationActions::Moves)
    .unwrap_err();
    assert_eq!(err.key, "window");
    let err = NavigationParams {
        actions: Some(NavigationActions::Heading),
        ..NavigationParams::default()
    }
    .validate(NavigationActions::Moves)
    .unwrap_err();
    assert_eq!(err.key, "actions");
}

#[test]
fn a_resampled_photo_is_the_world_the_agent_sees() {
    let coffee = |photo_size| NavigationParams {
        photo: Photo::Bundled("coffee".into()),
        photo_size,
        window: 64,
        ..NavigationParams::default()
    };
    let square = coffee(Some([600, 600]))
        .build(NavigationActions::Moves)
        .unwrap();
    assert_eq!(square.photo().dimensions(), (600, 600));
    let as_is = coffee(None).build(NavigationActions::Moves).unwrap();
    assert_eq!(as_is.photo().dimensions(), (600, 400));
    // The same point, stretched: the square world's window covers less of the photo's height.
    assert_eq!(square.view_at(0.5, 0.5).dimensions(), (64, 64));
    assert_ne!(square.view_at(0.5, 0.5), as_is.view_at(0.5, 0.5));
    // Resampling is a pure function of the photo and the size.
    let again = coffee(Some([600, 600]))
        .build(NavigationActions::Moves)
        .unwrap();
    assert_eq!(again.view_at(0.3, 0.7), square.view_at(0.3, 0.7));
    for bad in [[8, 600], [600, 100_000]] {
        let err = coffee(Some(bad))
            .validate(NavigationActions::Moves)
            .unwrap_err();
        assert_eq!(err.key, "photo_size");
    }
    // The window must still fit the resampled photo.
    let err = coffee(Some([60, 600]))
        .validate(NavigationActions::Moves)
        .unwrap_err();
    assert_eq!(err.key, "window");
}

/// Car-on-the-hill's dynamics written again independently, integrated with a 0.1 ms step.
fn rk4_decision(p: f64, s: f64, u: f64) -> (f64, f64) {
    let accel = |p: f64, s: f64| {
        let (d1, d2) = if p < 0.0 {
            (2.0 * p + 1.0, 2.0)
        } else {
            let q = 1.0 + 5.0 * p * p;
            (1.0 / q.powf(1.5), -15.0 * p / q.powf(2.5))
        };
        (u - 9.81 * d1 - s * s * d1 * d2) / (1.0 + d1 * d1)
    };
    let (mut p, mut s) = (p, s);
    let h = 1e-4;
    for _ in 0..1000 {
        (p, s) = super::car_on_hill::runge_kutta_step(p, s, h, &accel);
    }
    (p, s)
}

#[test]
fn car_physics_matches_an_independent_integrator() {
    let mut env = CarOnHillParams {
        observation: CarObservation::State,
        ..CarOnHillParams::default()
    }
    .build()
    .unwrap();
    env.reset(Seed(0));
    let (mut p, mut s) = (-0.5, 0.0);
    // Push right 5 times, then left 5 times.
    for k in 0..10 {
        let (action, u) = if k < 5 { (1, 4.0) } else { (0, -4.0) };
        let step = env.step(&Action::Discrete(action)).unwrap();
        (p, s) = rk4_decision(p, s, u);
        let Observation::Vector(v) = step.observation else {
            panic!()
        };
        // Observations are f32: agreement to float precision.
        assert!(
            (f64::from(v[0]) - p).abs() < 1e-5,
            "step {k}: position {} vs {p}",
            v[0]
        );
        assert!(
            (f64::from(v[1]) - s).abs() < 1e-5,
            "step {k}: speed {} vs {s}",
            v[1]
        );
        assert!(!step.terminated);
    }
}

#[test]
fn car_terminal_states_and_reference_policy() {
    let at = |position, speed| CarState { position, speed };
    assert_eq!(at(-1.05, 0.0).outcome(), (-1.0, true));
    assert_eq!(at(0.0, 3.2).outcome(), (-1.0, true));
    assert_eq!(at(1.01, 2.0).outcome(), (1.0, true));
    assert_eq!(at(0.3, 1.0).outcome(), (0.0, false));
    assert!((hill(-0.5) + 0.25).abs() < 1e-12 && hill(0.0) == 0.0);
    let mut env = CarOnHillParams::default().build().unwrap();
    env.reset(Seed(0));
    // From the bottom the car cannot climb directly: the optimum first swings back.
    let steps = env
        .optimal_steps_to_go()
        .expect("the reference policy reaches the top");
    assert!((10.0..60.0).contains(&steps), "{steps}");
    // Following the reference policy on the real dynamics reaches the goal.
    let mut n = 0;
    loop {
        let TrueState::Car { position, speed } = env.true_state() else {
            panic!()
        };
        let a = env.reference_action(CarState { position, speed });
        let step = env.step(&Action::Discrete(a)).unwrap();
        n += 1;
        if step.terminated {
            assert_eq!(step.reward, 1.0);
            break;
        }
        assert!(n < 200);
    }
    assert_eq!(n as f64, steps);
}

#[test]
fn campus_moves_between_places_and_knows_shortest_routes() {
    let mut env = CampusParams::default().build().unwrap();
    let names = env.place_names();
    let gate = names.iter().position(|&n| n == "gate").unwrap();
    // gate→court (forward), court→hall (forward), turn right, hall→library (forward).
    assert_eq!(env.distance(gate, 0), Some(4));
    assert_eq!(env.optimal_actions(gate, 0), vec![0]);
    // Facing south at the gate: turn twice first.
    assert_eq!(env.distance(gate, 2), Some(6));
    env.reset(Seed(5));
    let TrueState::Pose { place, .. } = env.true_state() else {
        panic!()
    };
    assert_eq!(place, gate, "the default start is the gate");
    // Turning left from north faces west; every view differs by heading.
    assert_ne!(env.views(gate, 0), env.views(gate, 1));
    // An unknown link target is refused, naming the place.
    let mut params = CampusParams::default();
    params.places[0].north = Some("nowhere".into());
    let err = params.validate().unwrap_err();
    assert!(err.expected.contains("nowhere"), "{err}");
    let mut params = CampusParams::default();
    params.places[1].north = None;
    params.places[1].east = None;
    assert_eq!(
        params.validate().unwrap_err().key,
        "goal",
        "an unreachable goal is refused"
    );
}

/// A campus photographed as the thesis's: several varied views per pose, some held out.
fn photographed_campus() -> CampusParams {
    CampusParams {
        views_per_pose: 4,
        test_views_per_pose: 3,
        shift: 0.05,
        zoom: 0.1,
        light: 0.2,
        noise: 4.0,
        views_seed: 7,
        ..CampusParams::default()
    }
}

#[test]
fn campus_test_views_are_distinct_from_the_training_views_and_episodes_show_their_set() {
    let params = photographed_campus();
    let training = params.build().unwrap();
    let test_spec = params.with_test_views().expect("it holds views out");
    let test = test_spec.build().unwrap();
    let poses: Vec<(usize, usize)> = (0..params.places.len())
        .flat_map(|place| (0..4).map(move |heading| (place, heading)))
        .collect();
    let every_training_view: Vec<&image::RgbImage> = poses
        .iter()
        .flat_map(|&(p, h)| training.views(p, h))
        .collect();
    for &(place, heading) in &poses {
        let (seen, held_out) = (training.views(place, heading), test.views(place, heading));
        assert_eq!((seen.len(), held_out.len()), (4, 3));
        for (i, view) in seen.iter().enumerate() {
            assert!(
                !seen[..i].contains(view),
                "two training views of a pose are equal"
            );
        }
        for view in held_out {
            assert!(
                !every_training_view.contains(&view),
                "a test view of ({place}, {heading}) is a training view"
            );
        }
    }
    // The same settings draw the same views, and one set does not move with the other's count.
    assert_eq!(
        params.build().unwrap().views(2, 1),
        training.views(2, 1),
        "views are a function of the task's parameters"
    );
    let more_training = CampusParams {
        views_per_pose: 6,
        ..params.clone()
    };
    let test_again = more_training.with_test_views().unwrap().build().unwrap();
    assert_eq!(test_again.views(3, 2), test.views(3, 2));
    assert_eq!(
        &more_training.build().unwrap().views(3, 2)[..4],
        training.views(3, 2)
    );
    // Every observation of an episode is one of its pose's views from the set shown.
    for (mut env, set) in [(training, "training"), (test, "test")] {
        let mut rng = Seed(3).rng();
        let mut observation = env.reset(Seed(11));
        for _ in 0..40 {
            let TrueState::Pose { place, heading } = env.true_state() else {
                panic!()
            };
            let Observation::Image(image) = &observation else {
                panic!()
            };
            assert!(
                env.views(place, heading).contains(image),
                "an observation outside its pose's {set} views"
            );
            let step = env
                .step(&Action::Discrete(rand::RngExt::random_range(
                    &mut rng,
                    0..3,
                )))
                .unwrap();
            if step.terminated {
                observation = env.reset(Seed(12));
            } else {
                observation = step.observation;
            }
        }
    }
}

#[test]
fn a_campus_with_one_view_per_pose_shows_the_cut_itself() {
    let params = CampusParams::default();
    let env = params.build().unwrap();
    // The garden's east view: the second quarter of the rocket photograph, resized.
    let garden = env
        .place_names()
        .iter()
        .position(|&n| n == "garden")
        .unwrap();
    let photo = params.places[garden].photo.load().unwrap();
    let quarter = photo.width() / 4;
    let cut = crop(&photo, i64::from(quarter), 0, quarter, photo.height());
    let expected = image::imageops::resize(
        &cut,
        params.view_width,
        params.view_height,
        image::imageops::FilterType::Triangle,
    );
    assert_eq!(env.views(garden, 1), [expected]);
    assert!(params.with_test_views().is_none());
    assert!(TaskSpec::Campus(params).with_test_views().is_none());
}

#[test]
fn bad_campus_view_settings_are_refused_naming_the_key() {
    let refused = |params: CampusParams| {
        TaskSpec::Campus(params)
            .validate()
            .expect_err("the settings are refused")
    };
    let err = refused(CampusParams {
        views_per_pose: 0,
        ..photographed_campus()
    });
    assert_eq!(err.key, "task.campus.views_per_pose");
    assert!(err.expected.contains("at least 1"), "{err}");
    for too_many in [
        CampusParams {
            views_per_pose: crate::limits::MAX_VIEWS_PER_POSE + 1,
            ..photographed_campus()
        },
        CampusParams {
            test_views_per_pose: crate::limits::MAX_VIEWS_PER_POSE + 1,
            ..photographed_campus()
        },
    ] {
        let key = if too_many.views_per_pose > 4 {
            "task.campus.views_per_pose"
        } else {
            "task.campus.test_views_per_pose"
        };
        let err = refused(too_many);
        assert_eq!(err.key, key);
        assert!(err.expected.contains("at most 256"), "{err}");
    }
    // 200 places of 4 × 256 views of 1024 × 768 pixels would be 450 GiB to hold.
    let err = refused(CampusParams {
        places: (0..200)
            .map(|i| PlaceSpec {
                name: format!("place {i}"),
                north: (i + 1 < 200).then(|| format!("place {}", i + 1)),
                ..photographed_campus().places[5].clone()
            })
            .collect(),
        start: vec!["place 0".into()],
        goal: "place 199".into(),
        view_width: 1024,
        view_height: 768,
        views_per_pose: 256,
        ..photographed_campus()
    });
    assert_eq!(err.key, "task.campus.views_per_pose");
    assert!(err.expected.contains("bytes of pixels"), "{err}");
    // Without variation, several views of a pose would be copies of one another.
    let unvaried = CampusParams {
        shift: 0.0,
        zoom: 0.0,
        light: 0.0,
        noise: 0.0,
        ..photographed_campus()
    };
    let err = refused(CampusParams {
        test_views_per_pose: 0,
        ..unvaried.clone()
    });
    assert_eq!(err.key, "task.campus.views_per_pose");
    assert!(err.expected.contains("the same cut"), "{err}");
    let err = refused(CampusParams {
        views_per_pose: 1,
        ..unvaried
    });
    assert_eq!(err.key, "task.campus.test_views_per_pose");
    let err = refused(CampusParams {
        noise: -1.0,
        ..photographed_campus()
    });
    assert_eq!(err.key, "task.campus.noise");
    let err = refused(CampusParams {
        shift: f64::NAN,
        ..photographed_campus()
    });
    assert_eq!(err.key, "task.campus.shift");
    let err = refused(CampusParams {
        test_views_per_pose: 0,
        shown_views: ViewSet::Test,
        ..photographed_campus()
    });
    assert_eq!(err.key, "task.campus.shown_views");
}

#[test]
fn every_bundled_photo_resolves_by_name_and_decodes() {
    let names = bundled_photos();
    assert!(names.contains(&"hubble"), "{names:?}");
    for name in names {
        let mut photo = Photo::Unresolved(name.into());
        photo.resolve(std::path::Path::new("/nonexistent")).unwrap();
        assert_eq!(photo, Photo::Bundled(name.into()));
        let image = photo.load().unwrap();
        assert!(image.width() >= 300 && image.height() >= 300, "{name}");
    }
    // `vcp tasks` lists them by name (its text is written out, so it must keep up).
    for task in catalog() {
        for param in task.params.iter().filter(|p| p.name == "photo") {
            for name in bundled_photos() {
                assert!(param.doc.contains(name), "{}: {name}", task.name);
            }
        }
    }
}

#[test]
fn photos_resolve_from_files_and_bad_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut good = Photo::Unresolved("coffee".into());
    good.resolve(dir.path()).unwrap();
    assert_eq!(good, Photo::Bundled("coffee".into()));
    std::fs::write(dir.path().join("notes.png"), b"not an image").unwrap();
    let mut bad = Photo::Unresolved("notes.png".into());
    let err = bad.resolve(dir.path()).unwrap_err();
    assert!(
        matches!(err, crate::env::PhotoError::NotAnImage(_)),
        "{err:?}"
    );
    let err = err.to_string();
    assert!(
        err.contains("notes.png") && err.contains("not a readable"),
        "{err}"
    );
    let mut missing = Photo::Unresolved("gone.jpg".into());
    assert!(
        missing
            .resolve(dir.path())
            .unwrap_err()
            .to_string()
            .contains("gone.jpg")
    );
    // A user's photo travels as bytes on the wire and decodes to the same pixels.
    let img = image::RgbImage::from_fn(80, 60, |x, y| image::Rgb([x as u8, y as u8, 7]));
    img.save(dir.path().join("mine.png")).unwrap();
    let mut mine = Photo::Unresolved("mine.png".into());
    mine.resolve(dir.path()).unwrap();
    let wire = postcard::to_stdvec(&mine).unwrap();
    let back: Photo = postcard::from_bytes(&wire).unwrap();
    assert_eq!(back.load().unwrap(), img);
    // A resolved job written as TOML (what `vcp submit` sends) keeps the photo's content.
    let spec = TaskSpec::VisualGridworld(VisualGridworldParams {
        photo: mine.clone(),
        ..VisualGridworldParams::default()
    });
    let text = toml::to_string(&spec).unwrap();
    let again: TaskSpec = toml::from_str(&text).unwrap();
    assert_eq!(again, spec);
    let mut resolved = again.clone();
    resolved
        .resolve_files(std::path::Path::new("/nonexistent"))
        .unwrap();
    assert_eq!(resolved, spec, "an embedded photo needs no file");
}

#[test]
fn previews_show_each_task() {
    for spec in all_default_tasks() {
        let pictures = task_pictures(&spec).unwrap();
        assert!(!pictures.is_empty(), "{}", spec.name());
        let samples = sample_observations(&spec, 2, 3, Seed(1)).unwrap();
        assert!(
            samples.len() >= 2 && samples[0].step == 0,
            "{}",
            spec.name()
        );
    }
}

#[test]
fn slip_replaces_moves_at_the_configured_rate() {
    // In an open room, with slip 0.4 a move goes astray with probability 0.4 · 3/4 = 0.3.
    let params = GridworldParams {
        layout: "#######\n#.....#\n#..S..#\n#.....#\n#....G#\n#######".into(),
        slip: 0.4,
        ..GridworldParams::default()
    };
    let mut env = params.build().unwrap();
    let n = 4000;
    let mut astray = 0;
    for i in 0..n {
        env.reset(Seed(i));
        let step = env.step(&Action::Discrete(0)).unwrap();
        let TrueState::Cell { row, column } = env.true_state() else {
            panic!()
        };
        if (row, column) != (1, 3) {
            astray += 1;
        }
        assert!(!step.terminated);
    }
    let rate = f64::from(astray) / n as f64;
    assert!((rate - 0.3).abs() < 0.025, "astray rate {rate}");
}

#[test]
fn the_car_grid_score_takes_a_continuous_force_as_the_two_forces_it_equals() {
    // A bang-bang rule on the state: push with the speed, or right when stopped.
    let push_right = |o: &Observation| match o {
        Observation::Vector(x) => x[1] >= 0.0,
        _ => panic!("a state observation"),
    };
    let state = CarOnHillParams {
        observation: CarObservation::State,
        ..CarOnHillParams::default()
    };
    let two = state
        .grid_score(&mut |o: &Observation| {
            Ok::<_, EnvError>(Action::Discrete(usize::from(push_right(o))))
        })
        .unwrap();
    let continuous = CarOnHillParams {
        forces: CarForces::Continuous,
        ..state.clone()
    }
    .grid_score(&mut |o: &Observation| {
        let u = if push_right(o) { 4.0 } else { -4.0 };
        Ok::<_, EnvError>(Action::Continuous(vec![u]))
    })
    .unwrap();
    assert_eq!(two, continuous);
    assert_eq!(two.starts, 289);
    assert!(two.goal_missed < two.starts, "{two:?}");

    // The reference optimum pushes with the same forces either way, and does better than the
    // rule.
    let reference = state.reference_grid_score().unwrap();
    assert_eq!(
        reference,
        CarOnHillParams {
            forces: CarForces::Continuous,
            ..state.clone()
        }
        .reference_grid_score()
        .unwrap()
    );
    assert!(reference.j > two.j, "{reference:?} against {two:?}");

    // Scored on one build of the task, the policy and the reference give the same figures.
    let both = state
        .grid_score_beside_reference(&mut |o: &Observation| {
            Ok::<_, EnvError>(Action::Discrete(usize::from(push_right(o))))
        })
        .unwrap();
    assert_eq!(both, (two, reference));
}
