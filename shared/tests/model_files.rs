//! Model files are checked whole when loaded: every shape and range a hand-edited or damaged
//! `model.json` can get wrong is an error naming the file, never a panic later in `vcp act`.

mod mutate;
mod seeds;

use serde_json::{Value, json};
use std::path::Path;
use vcp_core::policy::{MODEL_FORMAT_VERSION, Policy, RlvcModelFile, VapiModelFile, load_model};
use vcp_core::rl::QTable;
use vcp_core::rlvc::{Feature, PerceptClassifier, RlvcModel};
use vcp_core::vapi::VapiModel;
use vcp_core::vision::FeatureConfig;

/// A valid RLVC model file: two classes split by one SIFT descriptor, four actions.
pub fn rlvc_model() -> Value {
    let features = FeatureConfig::default();
    let mut classifier = PerceptClassifier::single_class(features.epsilon());
    classifier.split(0, Feature::Descriptor(vec![0.1; features.feature_dim()]));
    let mut q = QTable::new(2, 4, 0.0);
    q.set(1, 2, 1.0);
    let file = RlvcModelFile {
        kind: "rlvc".into(),
        format_version: MODEL_FORMAT_VERSION,
        n_actions: 4,
        model: RlvcModel {
            classifier,
            q,
            features,
        },
    };
    serde_json::to_value(file).unwrap()
}

/// A valid V-API model file whose actions have no forest (their featureless values).
pub fn vapi_model() -> Value {
    let features = FeatureConfig::default();
    let model = VapiModel::new(
        features,
        features.feature_dim(),
        vec![None, None],
        vec![0.0, 1.0],
    )
    .unwrap();
    let (file, forests) = VapiModelFile::of(&model);
    assert!(forests.is_empty());
    serde_json::to_value(file).unwrap()
}

fn load(value: &Value) -> Result<Policy, String> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.json");
    std::fs::write(&path, serde_json::to_string(value).unwrap()).unwrap();
    load_model(&path).map_err(|e| {
        let message = e.to_string();
        assert!(
            message.contains("model.json") || message.contains(".forest"),
            "{message}"
        );
        message
    })
}

/// `model` with the value at the JSON pointer `at` replaced by `by`.
fn with(model: &Value, at: &str, by: Value) -> Value {
    let mut changed = model.clone();
    *changed
        .pointer_mut(at)
        .unwrap_or_else(|| panic!("no {at} in {model}")) = by;
    changed
}

/// Valid models load (and are seeds of the `model_file` fuzz target).
#[test]
fn valid_models_load_the_fuzz_seeds() {
    assert!(matches!(load(&rlvc_model()), Ok(Policy::Rlvc(_))));
    assert!(matches!(load(&vapi_model()), Ok(Policy::Vapi(_))));
    assert!(Path::new(env!("CARGO_MANIFEST_DIR")).exists());
    seeds::write(
        "model_file",
        "rlvc.json",
        rlvc_model().to_string().as_bytes(),
    );
    seeds::write(
        "model_file",
        "vapi.json",
        vapi_model().to_string().as_bytes(),
    );
}

#[test]
fn a_q_table_shorter_than_classes_times_actions_is_refused() {
    let model = rlvc_model();
    let values = model
        .pointer("/model/q/values")
        .unwrap()
        .as_array()
        .unwrap();
    let short = with(&model, "/model/q/values", json!(values[..5]));
    let message = load(&short).unwrap_err();
    assert!(message.contains("2 states × 4 actions"), "{message}");
    let message = load(&with(&model, "/model/q/n_actions", json!(3))).unwrap_err();
    assert!(message.contains("2 states × 3 actions"), "{message}");
    // A count that would size an allocation is checked against the data behind it first.
    let huge = with(&model, "/model/classifier/n_classes", json!(1u64 << 60));
    let message = load(&huge).unwrap_err();
    assert!(message.contains("classes"), "{message}");
}

#[test]
fn rlvc_shapes_and_ranges_are_checked() {
    let model = rlvc_model();
    for (at, by, says) in [
        ("/n_actions", json!(0), "n_actions"),
        ("/n_actions", json!(7), "n_actions"),
        (
            "/model/classifier/features/0/descriptor",
            json!([0.5]),
            "1 floats",
        ),
        ("/model/classifier/epsilon", json!(-1.0), "epsilon"),
        (
            "/model/features/scale_space/intervals",
            json!(0),
            "features.scale_space.intervals",
        ),
        (
            "/model/features/scale_space/sigma0",
            json!(-1.0),
            "features.scale_space.sigma0",
        ),
        (
            "/model/classifier/nodes/0/test/present",
            json!(0),
            "not a later node",
        ),
        (
            "/model/classifier/nodes/0/test/feature",
            json!(5),
            "feature 5",
        ),
    ] {
        let message = load(&with(&model, at, by.clone()))
            .err()
            .unwrap_or_else(|| panic!("{at} = {by} was accepted"));
        assert!(message.contains(says), "{at} = {by}: {message}");
    }
    let mut no_actions = with(&model, "/n_actions", json!(0));
    no_actions["model"]["q"] =
        json!({"n_states": 2, "n_actions": 0, "values": [], "available": []});
    let message = load(&no_actions).unwrap_err();
    assert!(message.contains("no action"), "{message}");
}

#[test]
fn vapi_shapes_and_ranges_are_checked() {
    let model = vapi_model();
    for (at, by, says) in [
        ("/n_actions", json!(0), "forests"),
        ("/feature_dim", json!(0), "feature_dim"),
        ("/featureless", json!([0.0]), "featureless"),
        ("/features/scale_space/intervals", json!(0), "intervals"),
        (
            "/features/max_keypoints",
            json!(1u64 << 40),
            "max_keypoints",
        ),
        ("/forests/0", json!("../../etc/passwd"), "plain name"),
        ("/forests/0", json!("missing.forest"), "missing.forest"),
    ] {
        let message = load(&with(&model, at, by.clone()))
            .err()
            .unwrap_or_else(|| panic!("{at} = {by} was accepted"));
        assert!(message.contains(says), "{at} = {by}: {message}");
    }
    let mut none = model.clone();
    none["n_actions"] = json!(0);
    none["forests"] = json!([]);
    none["featureless"] = json!([]);
    let message = load(&none).unwrap_err();
    assert!(message.contains("none"), "{message}");
}

/// An image that has features under the default settings: a bright square on grey.
fn percept() -> vcp_core::env::Observation {
    let image = image::RgbImage::from_fn(64, 64, |x, y| {
        let inside = (20..44).contains(&x) && (20..44).contains(&y);
        image::Rgb(if inside { [230; 3] } else { [40; 3] })
    });
    vcp_core::env::Observation::Image(image)
}

proptest::proptest! {
    #![proptest_config(mutate::config())]

    /// A damaged model file is refused or, if it still parses, chooses an action without a
    /// panic.
    #[test]
    fn mutated_model_files_are_refused_or_act(
        rlvc in proptest::prelude::any::<bool>(),
        edits in proptest::collection::vec(mutate::edit(), 1..6),
    ) {
        let model = if rlvc { rlvc_model() } else { vapi_model() };
        let text = mutate::apply(&serde_json::to_string_pretty(&model).unwrap(), &edits);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.json");
        std::fs::write(&path, text).unwrap();
        if let Ok(policy) = load_model(&path) {
            let _ = policy.act(&percept());
        }
    }
}

/// A valid `q-learning` model file, as `vcp run` writes it: 2 states, 4 actions.
fn tabular_model() -> Value {
    json!({
        "kind": "q-learning",
        "format_version": 1,
        "n_states": 2,
        "n_actions": 4,
        "q": [[0.0, 0.5, 0.1, 0.0], [1.0, 0.0, 0.0, 0.0]],
        "policy": [1, null],
    })
}

#[test]
fn tabular_shapes_and_ranges_are_checked() {
    let model = tabular_model();
    assert!(matches!(load(&model), Ok(Policy::Tabular(_))));
    let cases = [
        ("/q", json!([[0.0, 0.5, 0.1, 0.0]]), "q has 1 rows"),
        (
            "/q/1",
            json!([1.0, 0.0, 0.0]),
            "q row 1 has 3 values for 4 actions",
        ),
        (
            "/n_states",
            json!(1_000_000_000_000u64),
            "n_states is 1000000000000",
        ),
        ("/n_actions", json!(0), "n_actions is 0"),
        (
            "/n_actions",
            json!(1u64 << 40),
            "n_actions is 1099511627776",
        ),
        ("/policy/0", json!(7), "policy of state 0 is action 7"),
        ("/q/0/0", json!("NaN"), "expected f64"),
    ];
    for (at, by, expected) in cases {
        let message = load(&with(&model, at, by)).unwrap_err();
        assert!(message.contains(expected), "{at}: {message}");
    }
}

/// A value of the wrong type is refused naming its key, not only a line and column.
#[test]
fn a_badly_typed_value_is_refused_naming_its_key() {
    let model = rlvc_model();
    let message = load(&with(&model, "/format_version", json!(-1))).unwrap_err();
    assert!(message.contains("`format_version`"), "{message}");
    let message = load(&with(&model, "/model/q/n_actions", json!("four"))).unwrap_err();
    assert!(message.contains("`model.q.n_actions`"), "{message}");
}
