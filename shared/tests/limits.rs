//! Bounds: a job asking for more than vcp can hold is refused when it is read, naming the key,
//! the value and the bound; images are decoded strictly; model files are checked whole.

use std::path::{Path, PathBuf};
use vcp_core::job::{JobError, parse_job};
use vcp_core::limits;
use vcp_core::vision::{self, VisionError};

mod common;

use common::MAZE_JOB as Q_LEARNING;

const RLVC: &str = r#"
name = "bits"
kind = "rlvc"
seed = 1

[task.binary-gridworld]
layout = """
#####
#S.G#
#####
"""

[rlvc]
interactions = 100
"#;

const VAPI: &str = r#"
name = "car"
kind = "vapi"
seed = 1

[task.car-on-the-hill]
observation = "state"

[vapi]
interactions = 100
"#;

fn asset(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(name)
}

/// The key and the message of a refusal; panics if the job was accepted.
fn refusal(text: &str) -> (String, String) {
    match parse_job(text, Path::new("big.toml"), Path::new(".")) {
        Ok(job) => panic!("accepted {job:?}"),
        Err(error @ JobError::Invalid { .. }) => {
            let message = error.to_string();
            let JobError::Invalid { key, .. } = error else {
                unreachable!()
            };
            (key, message)
        }
        Err(other) => panic!("refused for another reason: {other}"),
    }
}

/// Asserts the job is refused at `key`, naming `value` and `bound`.
fn assert_bounded(text: &str, key: &str, value: &str, bound: impl std::fmt::Display) {
    let (found, message) = refusal(text);
    assert_eq!(found, key, "{message}");
    assert!(message.contains("big.toml"), "{message}");
    assert!(message.contains(value), "{message}");
    assert!(message.contains(&bound.to_string()), "{message}");
}

#[test]
fn huge_episode_counts_are_refused_with_the_key_value_and_bound() {
    for value in ["1000000000000", "18446744073709551615"] {
        let text = Q_LEARNING.replace("episodes = 50", &format!("episodes = {value}"));
        assert_bounded(&text, "q_learning.episodes", value, limits::MAX_EPISODES);
        let text = Q_LEARNING.replace(
            "[evaluation]\nepisodes = 10",
            &format!("[evaluation]\nepisodes = {value}"),
        );
        assert_bounded(
            &text,
            "evaluation.episodes",
            value,
            limits::MAX_EVALUATION_EPISODES,
        );
    }
    let text = Q_LEARNING.replace("episodes = 50", "episodes = 50\nmax_steps = 100000000");
    assert_bounded(
        &text,
        "q_learning.max_steps",
        "100000000",
        limits::MAX_EPISODE_STEPS,
    );
    // Each within its bound, but together a run of days.
    let text = Q_LEARNING.replace("episodes = 50", "episodes = 10000000\nmax_steps = 1000000");
    assert_bounded(
        &text,
        "q_learning.max_steps",
        "10000000000000",
        limits::MAX_TOTAL_STEPS,
    );
}

#[test]
fn rlvc_counts_are_bounded() {
    let text = RLVC.replace("interactions = 100", "interactions = 1000000000000");
    assert_bounded(
        &text,
        "rlvc.interactions",
        "1000000000000",
        limits::MAX_INTERACTIONS,
    );
    for (key, value, bound) in [
        ("max_stages", "10000000000", limits::MAX_STAGES),
        ("max_classes", "10000000000", limits::MAX_CLASSES),
        ("candidate_budget", "10000000000", limits::MAX_CANDIDATES),
        ("candidates_per_task", "10000000000", limits::MAX_CANDIDATES),
        (
            "max_episode_steps",
            "10000000000",
            limits::MAX_EPISODE_STEPS,
        ),
        ("min_samples", "101", 100),
    ] {
        let text = RLVC.replace(
            "interactions = 100",
            &format!("interactions = 100\n{key} = {value}"),
        );
        assert_bounded(&text, &format!("rlvc.{key}"), value, bound);
    }
    let text = RLVC.replace(
        "interactions = 100",
        "interactions = 100\n[rlvc.features]\nmax_keypoints = 10000000000",
    );
    assert_bounded(
        &text,
        "rlvc.features.max_keypoints",
        "10000000000",
        limits::MAX_KEYPOINTS,
    );
}

#[test]
fn vapi_counts_are_bounded() {
    for (key, value, bound) in [
        ("trees", "10000000000", limits::MAX_TREES),
        ("iterations", "10000000000", limits::MAX_ITERATIONS),
        ("backups", "10000000000", limits::MAX_ITERATIONS),
        ("interactions", "10000000000", limits::MAX_INTERACTIONS),
        (
            "selection_episodes",
            "18446744073709551615",
            limits::MAX_EVALUATION_EPISODES as usize,
        ),
        (
            "selection_max_steps",
            "10000000000",
            limits::MAX_EPISODE_STEPS,
        ),
    ] {
        let text = VAPI
            .replace(
                "interactions = 100",
                &format!("interactions = 100\n{key} = {value}"),
            )
            .replace("interactions = 100\ninteractions", "interactions");
        assert_bounded(&text, &format!("vapi.{key}"), value, bound);
    }
}

#[test]
fn feature_settings_that_cannot_work_are_refused_by_key() {
    for (section, key, value, says) in [
        ("scale_space", "intervals", "0", "at least 1"),
        ("scale_space", "intervals", "1000", "at most"),
        ("scale_space", "sigma0", "-1.0", "(0, 16]"),
        ("scale_space", "sigma0", "nan", "(0, 16]"),
        ("scale_space", "assumed_blur", "5.0", "sigma0"),
        ("scale_space", "max_octaves", "1000", "at most"),
        ("dog", "edge_ratio", "0.5", "≥ 1"),
        ("dog", "contrast_threshold", "-0.1", "≥ 0"),
        ("harris", "sigma_i", "1e30", "(0, 32]"),
        ("harris", "kappa", "2.0", "[0, 0.25]"),
        ("harris", "relative_threshold", "-1.0", "[0, 1]"),
    ] {
        let text = format!("{RLVC}\n[rlvc.features.{section}]\n{key} = {value}\n");
        let (found, message) = refusal(&text);
        assert_eq!(found, format!("rlvc.features.{section}.{key}"), "{message}");
        assert!(message.contains(says), "{key}: {message}");
    }
}

#[test]
fn task_sizes_are_bounded() {
    let wide = format!("S{}G", ".".repeat(limits::MAX_LAYOUT_CELLS));
    let text = Q_LEARNING.replace("#####\n#S.G#\n#####", &wide);
    let (key, message) = refusal(&text);
    assert_eq!(key, "task.gridworld.layout", "{message}");
    assert!(
        message.contains(&limits::MAX_LAYOUT_CELLS.to_string()),
        "{message}"
    );
    let text = RLVC.replace("[rlvc]", "distractor_bits = 100000\n[rlvc]");
    assert_bounded(
        &text,
        "task.binary-gridworld.distractor_bits",
        "100000",
        limits::MAX_DISTRACTOR_BITS,
    );
    let text = VAPI.replace(
        "observation = \"state\"",
        "observation = \"image\"\nwidth = 100000",
    );
    assert_bounded(
        &text,
        "task.car-on-the-hill.width",
        "100000",
        limits::MAX_VIEW_SIDE,
    );
}

#[test]
fn a_layout_file_that_never_ends_is_refused() {
    if !Path::new("/dev/zero").exists() {
        return;
    }
    let text = Q_LEARNING.replace(
        "layout = \"\"\"\n#####\n#S.G#\n#####\n\"\"\"",
        "layout_file = \"/dev/zero\"",
    );
    let (key, message) = refusal(&text);
    assert_eq!(key, "task.gridworld.layout_file", "{message}");
    assert!(message.contains("larger than"), "{message}");
}

#[test]
fn a_truncated_jpeg_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["rocket.jpg", "hubble_deep_field.jpg"] {
        let bytes = std::fs::read(asset(name)).unwrap();
        vision::decode_image(&bytes, Path::new(name)).expect("the whole file decodes");
        let cut = dir.path().join(format!("cut-{name}"));
        std::fs::write(&cut, &bytes[..20_000]).unwrap();
        let error = vision::load(&cut).expect_err("a truncated JPEG must not load");
        let message = error.to_string();
        assert!(matches!(error, VisionError::Decode { .. }), "{message}");
        assert!(message.contains(&cut.display().to_string()), "{message}");
        assert!(message.contains("truncated"), "{message}");
    }
}

#[test]
fn a_truncated_png_is_an_error() {
    for name in ["coffee.png", "camera.png"] {
        let bytes = std::fs::read(asset(name)).unwrap();
        for keep in [bytes.len() / 2, bytes.len() - 20] {
            let error = vision::decode_image(&bytes[..keep], Path::new(name))
                .expect_err("a truncated PNG must not decode");
            assert!(error.to_string().contains(name), "{error}");
        }
    }
}

/// rocket.jpg with the frame header (SOF0) declaring `width × height`.
fn jpeg_declaring(width: u16, height: u16) -> Vec<u8> {
    let mut bytes = std::fs::read(asset("rocket.jpg")).unwrap();
    let sof = bytes
        .windows(2)
        .position(|w| w == [0xFF, 0xC0])
        .expect("a baseline frame header");
    // FF C0, length (2), precision (1), height (2), width (2).
    bytes[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
    bytes[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
    bytes
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// coffee.png with its header (IHDR) declaring `width × height`, checksum fixed.
fn png_declaring(width: u32, height: u32) -> Vec<u8> {
    let mut bytes = std::fs::read(asset("coffee.png")).unwrap();
    // Signature (8), IHDR length (4), "IHDR" (4), width (4), height (4), 5 more bytes, CRC.
    bytes[16..20].copy_from_slice(&width.to_be_bytes());
    bytes[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    bytes
}

#[test]
fn decompression_bombs_are_refused_from_their_header() {
    let bombs = [
        ("bomb.jpg", jpeg_declaring(60_000, 60_000)),
        ("bomb.png", png_declaring(100_000, 100_000)),
        // Within the side bound, beyond the pixel bound.
        ("flat.png", png_declaring(16_000, 16_000)),
    ];
    for (name, bytes) in bombs {
        let error = vision::decode_image(&bytes, Path::new(name)).expect_err(name);
        assert!(
            matches!(error, VisionError::Dimensions { .. }),
            "{name}: {error}"
        );
        assert!(error.to_string().contains(name), "{error}");
        // The refusal says which bound the image breaks.
        assert!(
            error
                .to_string()
                .contains("16384 pixels a side and at most 64 Mpx"),
            "{error}"
        );
    }
}

#[test]
fn memory_estimates_grow_with_the_counts_that_drive_them_and_every_example_fits_a_small_machine() {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    for entry in std::fs::read_dir(&examples).unwrap() {
        let path = entry.unwrap().path();
        let Ok(job) = vcp_core::job::load_job(&path) else {
            continue; // extra-trees and other kinds the coordinator crate reads
        };
        let estimate = job.memory_estimate().map_or(0, |e| e.bytes);
        assert!(estimate < 8 << 30, "{}: {estimate}", path.display());
    }
    let estimate = |text: &str| {
        parse_job(text, Path::new("v.toml"), Path::new("."))
            .unwrap()
            .memory_estimate()
            .unwrap()
    };
    // A rendered car: every percept is new, so the percepts grow with the interactions.
    let car = RLVC.replace(
        "[task.binary-gridworld]\nlayout = \"\"\"\n#####\n#S.G#\n#####\n\"\"\"",
        "[task.car-on-the-hill]\nwidth = 64\nheight = 64",
    );
    let (few, many) = (
        estimate(&car),
        estimate(&car.replace("interactions = 100", "interactions = 10000")),
    );
    assert!(
        many.bytes > few.bytes + 99 * (64 * 64 * 3 * 100),
        "{few:?} {many:?}"
    );
    assert!(many.drivers.contains("10000"), "{}", many.drivers);
    assert!(many.keys.contains("rlvc.interactions"), "{}", many.keys);
    // More keypoints kept per image: more descriptors per percept.
    let more_keypoints = car.replace(
        "interactions = 100",
        "interactions = 10000\n[rlvc.features]\nmax_keypoints = 600",
    );
    assert!(estimate(&more_keypoints).bytes > many.bytes);
    // No detector: a view is its colour layout alone, whatever max_keypoints says.
    let layout_alone = car.replace(
        "interactions = 100",
        "interactions = 10000\n[rlvc.features]\ndetector = \"none\"\nmax_keypoints = 600",
    );
    let layout_alone = estimate(&layout_alone);
    assert!(
        layout_alone.drivers.contains("colour layout of 48 floats"),
        "{}",
        layout_alone.drivers
    );
    assert!(layout_alone.keys.contains("rlvc.features.appearance.grid"));
    assert!(layout_alone.bytes < many.bytes, "{layout_alone:?} {many:?}");
    // The small visual gridworld has 16 views: a larger database holds no more percepts, and
    // costs only its interactions.
    let small = estimate(VISUAL);
    let large = estimate(&VISUAL.replace("interactions = 100", "interactions = 100000"));
    assert!(
        large.drivers.contains("16 distinct percepts"),
        "{}",
        large.drivers
    );
    assert!(large.bytes > small.bytes);
    assert!(
        large.bytes < small.bytes + 100_000 * 4096,
        "{small:?} {large:?}"
    );
    // 2,000,000 rendered images of 1024² pixels: far beyond any machine's memory.
    let huge = car
        .replace("width = 64\nheight = 64", "width = 1024\nheight = 1024")
        .replace("interactions = 100", "interactions = 2000000");
    assert!(estimate(&huge).bytes > 1 << 40);
    let all = VISUAL.replace(
        "interactions = 100",
        "interactions = 100\n[rlvc.features]\nmax_keypoints = 0",
    );
    let all = parse_job(&all, Path::new("v.toml"), Path::new(".")).unwrap();
    assert_eq!(all.memory_estimate(), None, "every keypoint: no bound");
}

const VISUAL: &str = r#"
name = "views"
kind = "rlvc"
seed = 1

[task.visual-gridworld]
preset = "small"
photo = "coffee"
view = 64

[rlvc]
interactions = 100
"#;
