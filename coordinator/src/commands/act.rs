//! `vcp act MODEL IMAGE`: the action a learned model chooses for one image.

use crate::UsageError;
use crate::cli::ActArgs;
use vcp_core::env::Observation;
use vcp_core::policy::{Policy, load_model};
use vcp_core::rlvc::PerceptFeatures;
use vcp_core::vapi::RawFeatures;

pub fn act(args: ActArgs) -> anyhow::Result<()> {
    let policy = load_model(&args.model).map_err(|e| UsageError(e.to_string()))?;
    let picture = vcp_core::vision::load(&args.image).map_err(|e| UsageError(e.to_string()))?;
    match &policy {
        Policy::Rlvc(model) => {
            let percept = PerceptFeatures::of(&Observation::Image(picture.rgb), &model.features)
                .map_err(anyhow::Error::msg)?;
            let class = model.classifier.classify(&percept);
            let action = model.act(&percept);
            println!("{action}");
            if args.verbose {
                println!("visual class {class} of {}", model.classifier.n_classes);
                println!("{} local features in the image", percept.descriptor_count());
                let (tests, _) = model.classifier.path(&percept);
                for (feature, hit) in tests {
                    let asked = model.classifier.features.get(feature).map_or_else(
                        || "a feature the model does not have".to_string(),
                        |f| f.explain(&percept, &model.features),
                    );
                    let answer = if hit { "yes" } else { "no" };
                    println!("test of feature {feature}: {asked}? {answer}");
                }
                if class < model.q.n_states() {
                    for (a, q) in model.q.row(class).iter().enumerate() {
                        let mark = if a == action { "  ← chosen" } else { "" };
                        let shown = if model.q.is_available(class, a) {
                            format!("{q:.6}")
                        } else {
                            "(never tried in this class)".into()
                        };
                        println!("Q(class {class}, action {a}) = {shown}{mark}");
                    }
                }
            }
            Ok(())
        }
        Policy::Vapi(model) => {
            let raw = RawFeatures::of(&Observation::Image(picture.rgb), &model.features)
                .map_err(anyhow::Error::msg)?;
            if !raw.is_empty() && raw.dim != model.feature_dim {
                return Err(UsageError(format!(
                    "{} reads features of {} floats (a state-vector model?), the image gives {}",
                    args.model.display(),
                    model.feature_dim,
                    raw.dim
                ))
                .into());
            }
            let q = model.q_values(&raw).map_err(anyhow::Error::msg)?;
            let action = model.act(&raw).map_err(anyhow::Error::msg)?;
            println!("{action}");
            if args.verbose {
                println!("{} local features in the image", raw.len());
                for (a, value) in q.iter().enumerate() {
                    let mark = if a == action { "  ← chosen" } else { "" };
                    println!("Q(image, action {a}) = {value:.6}{mark}");
                }
            }
            Ok(())
        }
        Policy::Rljc(model) => {
            let percept = PerceptFeatures::of(&Observation::Image(picture.rgb), &model.features)
                .map_err(anyhow::Error::msg)?;
            let greedy = model.greedy(&percept);
            let components: Vec<String> = greedy.action.iter().map(|a| format!("{a:.6}")).collect();
            println!("{}", components.join(" "));
            println!(
                "joint class {} of {}, actions {}",
                greedy.class,
                model.classifier.tree.n_classes,
                describe_box(&greedy.region)
            );
            if args.verbose {
                println!("{} local features in the image", percept.descriptor_count());
                for leaf in model.classifier.compatible(&percept) {
                    let mark = if leaf.class == greedy.class {
                        "  ← chosen"
                    } else {
                        ""
                    };
                    let shown = match model.samples.get(leaf.class) {
                        Some(&n) if n > 0 => {
                            format!("{:.6} ({n} interactions)", model.q[leaf.class])
                        }
                        _ => "(no interaction in this class)".into(),
                    };
                    println!(
                        "Q(joint class {}, actions {}) = {shown}{mark}",
                        leaf.class,
                        describe_box(&leaf.region)
                    );
                }
            }
            Ok(())
        }
        Policy::Tabular(_) => Err(UsageError(format!(
            "{} is a tabular (q-learning) model: it acts on state indices, not images",
            args.model.display()
        ))
        .into()),
    }
}

/// An action box as `[low, high) × …`, one interval per component.
fn describe_box(region: &vcp_core::rljc::ActionBox) -> String {
    region
        .low
        .iter()
        .zip(&region.high)
        .map(|(l, h)| format!("[{l:.4}, {h:.4})"))
        .collect::<Vec<_>>()
        .join(" × ")
}
