//! Behaviour of `vcp_core::vision` on synthetic scenes (exact ground truth) and on the
//! photographs in `assets/`.

mod seeds;

// One module, so that `cargo test -p vcp-core vision` selects these tests by name.
mod vision {
    use std::f32::consts::PI;
    use std::path::{Path, PathBuf};

    use rand::RngExt;
    use vcp_core::seed::Seed;
    use vcp_core::vision::harris::{self, HarrisParams};
    use vcp_core::vision::presence::within;
    use vcp_core::vision::{
        self as vision, DescriptorKind, DescriptorSet, DetectorKind, FeatureConfig,
        FeatureGenerator, Features, GrayF32, Keypoint, PresenceIndex, VisionError,
    };

    fn asset(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../assets")
            .join(name)
    }

    /// An anisotropic Gaussian blob of a synthetic scene.
    #[derive(Clone, Copy)]
    struct Blob {
        x: f32,
        y: f32,
        sigma_u: f32,
        sigma_v: f32,
        theta: f32,
        amplitude: f32,
    }

    /// A smooth random scene: grey background plus seeded blobs, defined everywhere in the plane
    /// so that warped views can be rendered exactly rather than resampled.
    fn scene(seed: u64, count: usize, extent: f32) -> Vec<Blob> {
        let mut rng = Seed::job(seed).child("scene").rng();
        (0..count)
            .map(|_| Blob {
                x: rng.random_range(-0.2 * extent..1.2 * extent),
                y: rng.random_range(-0.2 * extent..1.2 * extent),
                sigma_u: rng.random_range(2.0..7.0),
                sigma_v: rng.random_range(1.5..4.0),
                theta: rng.random_range(0.0..PI),
                amplitude: rng.random_range(-0.35..0.35),
            })
            .collect()
    }

    fn intensity(blobs: &[Blob], x: f32, y: f32) -> f32 {
        let mut v = 0.5;
        for b in blobs {
            let (dx, dy) = (x - b.x, y - b.y);
            let (c, s) = (b.theta.cos(), b.theta.sin());
            let (u, w) = (c * dx + s * dy, -s * dx + c * dy);
            v += b.amplitude
                * (-0.5 * (u * u / (b.sigma_u * b.sigma_u) + w * w / (b.sigma_v * b.sigma_v)))
                    .exp();
        }
        v
    }

    /// The similarity that maps original pixel coordinates to the warped view: rotation by `angle`
    /// and scaling by `scale` about the image centre.
    #[derive(Clone, Copy)]
    struct Similarity {
        angle: f32,
        scale: f32,
        centre: f32,
    }

    impl Similarity {
        fn forward(&self, x: f32, y: f32) -> (f32, f32) {
            let (c, s) = (self.angle.cos(), self.angle.sin());
            let (dx, dy) = (x - self.centre, y - self.centre);
            (
                self.centre + self.scale * (c * dx - s * dy),
                self.centre + self.scale * (s * dx + c * dy),
            )
        }

        fn inverse(&self, x: f32, y: f32) -> (f32, f32) {
            let (c, s) = (self.angle.cos(), self.angle.sin());
            let (dx, dy) = (
                (x - self.centre) / self.scale,
                (y - self.centre) / self.scale,
            );
            (self.centre + c * dx + s * dy, self.centre - s * dx + c * dy)
        }
    }

    fn render(blobs: &[Blob], size: usize, warp: Option<Similarity>) -> GrayF32 {
        GrayF32::from_fn(size, size, |x, y| {
            let (sx, sy) = match warp {
                Some(w) => w.inverse(x as f32, y as f32),
                None => (x as f32, y as f32),
            };
            intensity(blobs, sx, sy)
        })
    }

    fn distance(a: (f32, f32), b: (f32, f32)) -> f32 {
        ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
    }

    fn white_square() -> GrayF32 {
        GrayF32::from_fn(64, 64, |x, y| {
            if (20..44).contains(&x) && (20..44).contains(&y) {
                1.0
            } else {
                0.0
            }
        })
    }

    #[test]
    fn harris_finds_the_four_corners_of_a_white_square() {
        let corners = harris::detect(
            &white_square(),
            &HarrisParams::default().relative_threshold(0.1),
        );
        assert_eq!(corners.len(), 4, "{corners:?}");
        // The square covers pixels 20..=43, so its corners lie at 19.5 and 43.5.
        for truth in [(19.5, 19.5), (43.5, 19.5), (19.5, 43.5), (43.5, 43.5)] {
            let nearest = corners
                .iter()
                .map(|k| distance((k.x, k.y), truth))
                .fold(f32::INFINITY, f32::min);
            assert!(
                nearest <= 2.0,
                "corner {truth:?}: nearest keypoint {nearest} px away"
            );
        }
    }

    #[test]
    fn harris_finds_nothing_on_a_flat_image() {
        assert!(
            harris::detect(&GrayF32::filled(48, 40, 0.37), &HarrisParams::default()).is_empty()
        );
    }

    #[test]
    fn dog_recovers_the_scale_of_a_gaussian_blob_within_ten_percent() {
        for sigma in [3.0f32, 5.0, 8.0] {
            let size = 128;
            let c = size as f32 / 2.0;
            let image = GrayF32::from_fn(size, size, |x, y| {
                let r2 = (x as f32 - c).powi(2) + (y as f32 - c).powi(2);
                0.2 + 0.6 * (-r2 / (2.0 * sigma * sigma)).exp()
            });
            let config = FeatureConfig {
                max_keypoints: 0,
                ..FeatureConfig::default()
            };
            let features = vision::extract(&image, &config);
            let centre = features
                .keypoints
                .iter()
                .filter(|k| distance((k.x, k.y), (c, c)) < 1.0)
                .max_by(|a, b| a.response.total_cmp(&b.response))
                .unwrap_or_else(|| {
                    panic!(
                        "no keypoint at the centre of a σ={sigma} blob: {:?}",
                        features.keypoints
                    )
                });
            let error = (centre.scale - sigma).abs() / sigma;
            assert!(
                error <= 0.10,
                "σ={sigma}: found scale {} ({:.1} % off)",
                centre.scale,
                100.0 * error
            );
        }
    }

    /// The keypoints of the original whose mapped position has a warped keypoint within `tolerance`
    /// pixels and a scale within 30 %: pairs (original index, warped index).
    fn correspondences(
        original: &[Keypoint],
        warped: &[Keypoint],
        warp: Similarity,
        tolerance: f32,
    ) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        for (i, k) in original.iter().enumerate() {
            let mapped = warp.forward(k.x, k.y);
            let best = warped
                .iter()
                .enumerate()
                .filter(|(_, w)| ((w.scale / (k.scale * warp.scale)).ln()).abs() < 0.3f32.ln_1p())
                .map(|(j, w)| (j, distance(mapped, (w.x, w.y))))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((j, d)) = best
                && d <= tolerance
            {
                pairs.push((i, j));
            }
        }
        pairs
    }

    fn in_view(k: &Keypoint, warp: Similarity, size: usize) -> bool {
        let (x, y) = warp.forward(k.x, k.y);
        let margin = 8.0;
        x > margin && y > margin && x < size as f32 - margin && y < size as f32 - margin
    }

    /// A 160×160 crop of the camera photograph (at half resolution) and the same view rotated by
    /// 30° and scaled by 0.8 about its centre, resampled bilinearly from the surrounding photograph
    /// so that no border is missing; with their features.
    fn warped_pair(origin: (usize, usize)) -> (Features, Features, Similarity, usize) {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let g = &picture.gray;
        let half = GrayF32::from_fn(256, 256, |x, y| {
            0.25 * (g.at(2 * x, 2 * y)
                + g.at(2 * x + 1, 2 * y)
                + g.at(2 * x, 2 * y + 1)
                + g.at(2 * x + 1, 2 * y + 1))
        });
        let size = 160;
        let (ox, oy) = origin;
        let warp = Similarity {
            angle: 30f32.to_radians(),
            scale: 0.8,
            centre: size as f32 / 2.0,
        };
        let original = GrayF32::from_fn(size, size, |x, y| half.at(x + ox, y + oy));
        let warped = GrayF32::from_fn(size, size, |x, y| {
            let (sx, sy) = warp.inverse(x as f32, y as f32);
            half.sample(sx + ox as f32, sy + oy as f32)
        });
        let config = FeatureConfig {
            detector: DetectorKind::Dog,
            max_keypoints: 0,
            ..FeatureConfig::default()
        };
        (
            vision::extract(&original, &config),
            vision::extract(&warped, &config),
            warp,
            size,
        )
    }

    #[test]
    fn dog_keypoints_are_repeatable_under_rotation_and_scaling() {
        let (a, b, warp, size) = warped_pair((48, 48));
        let visible: Vec<Keypoint> = a
            .keypoints
            .iter()
            .copied()
            .filter(|k| in_view(k, warp, size))
            .collect();
        assert!(
            visible.len() >= 60,
            "too few keypoints to judge: {}",
            visible.len()
        );
        let repeated = correspondences(&visible, &b.keypoints, warp, 2.5).len();
        let rate = repeated as f32 / visible.len() as f32;
        assert!(
            rate >= 0.6,
            "repeatability {rate:.2} ({repeated}/{})",
            visible.len()
        );
    }

    #[test]
    fn sift_descriptors_match_across_rotation_and_scaling_under_the_ratio_test() {
        let (a, b, warp, size) = warped_pair((90, 30));
        let visible: Vec<usize> = (0..a.len())
            .filter(|&i| in_view(&a.keypoints[i], warp, size))
            .collect();
        let kps: Vec<Keypoint> = visible.iter().map(|&i| a.keypoints[i]).collect();
        let pairs = correspondences(&kps, &b.keypoints, warp, 2.5);
        assert!(
            pairs.len() >= 40,
            "too few repeated keypoints: {}",
            pairs.len()
        );
        let mut correct = 0;
        for &(i, _) in &pairs {
            let query = a.descriptor(visible[i]);
            let mut d: Vec<(f32, usize)> = (0..b.len())
                .map(|j| {
                    (
                        query
                            .iter()
                            .zip(b.descriptor(j))
                            .map(|(x, y)| (x - y) * (x - y))
                            .sum::<f32>()
                            .sqrt(),
                        j,
                    )
                })
                .collect();
            d.sort_by(|x, y| x.0.total_cmp(&y.0));
            let (best, j) = d[0];
            let passes_ratio = d.len() < 2 || best < 0.8 * d[1].0;
            let mapped = warp.forward(kps[i].x, kps[i].y);
            if passes_ratio && distance(mapped, (b.keypoints[j].x, b.keypoints[j].y)) <= 3.0 {
                correct += 1;
            }
        }
        let rate = correct as f32 / pairs.len() as f32;
        assert!(
            rate >= 0.7,
            "ratio-test matches {rate:.2} ({correct}/{})",
            pairs.len()
        );
    }

    #[test]
    fn jet_invariants_do_not_change_under_rotation() {
        let blobs = scene(3, 60, 96.0);
        let warp = Similarity {
            angle: 30f32.to_radians(),
            scale: 1.0,
            centre: 48.0,
        };
        let (plain, turned) = (render(&blobs, 96, None), render(&blobs, 96, Some(warp)));
        let space = |img: &GrayF32| {
            vision::scale_space::ScaleSpace::build(
                img,
                vision::scale_space::ScaleSpaceParams::default(),
            )
        };
        let (sa, sb) = (space(&plain), space(&turned));
        let mut worst_ratio = 0.0f32;
        for (x, y) in [(40.0, 44.0), (52.0, 50.0), (48.0, 36.0), (36.0, 56.0)] {
            let k = Keypoint {
                x,
                y,
                scale: 3.0,
                angle: 0.0,
                response: 0.0,
            };
            let (wx, wy) = warp.forward(x, y);
            let kw = Keypoint { x: wx, y: wy, ..k };
            let da = vision::jet::describe(&sa, &[k]);
            let db = vision::jet::describe(&sb, &[kw]);
            let norm = da.iter().map(|v| v * v).sum::<f32>().sqrt();
            let diff = da
                .iter()
                .zip(&db)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f32>()
                .sqrt();
            worst_ratio = worst_ratio.max(diff / norm);
        }
        assert!(
            worst_ratio < 0.05,
            "relative change of the jet under rotation: {worst_ratio}"
        );
    }

    fn random_set(seed: u64, images: usize, per_image: usize, dim: usize) -> DescriptorSet {
        let mut rng = Seed::job(seed).child("descriptors").rng();
        // Clustered data, so that near neighbours exist at realistic ε.
        let centres: Vec<Vec<f32>> = (0..20)
            .map(|_| (0..dim).map(|_| rng.random_range(0.0..1.0)).collect())
            .collect();
        let mut set = DescriptorSet::new(dim);
        for _ in 0..images {
            let mut rows = Vec::new();
            for _ in 0..per_image {
                let c = &centres[rng.random_range(0..centres.len())];
                rows.extend(c.iter().map(|v| v + rng.random_range(-0.1..0.1)));
            }
            set.push_image(&rows).expect("rows are a multiple of dim");
        }
        set
    }

    #[test]
    fn presence_is_monotone_in_epsilon() {
        let set = random_set(1, 40, 12, 16);
        let candidate = set.row(5).to_vec();
        let mut previous = set.presence(&candidate, 0.0).expect("matching dims");
        assert!(
            previous.get(0),
            "a descriptor is present in its own image at ε = 0"
        );
        for eps in [0.1, 0.2, 0.3, 0.4, 0.6, 1.0] {
            let bits = set.presence(&candidate, eps).expect("matching dims");
            assert!(
                previous.is_subset(&bits),
                "presence at a smaller ε is not contained in ε={eps}"
            );
            previous = bits;
        }
        assert!(
            previous.count_ones() > 1,
            "ε = 1 should find the candidate's cluster elsewhere"
        );
    }

    #[test]
    fn brute_force_and_indexed_presence_agree() {
        for (dim, eps) in [(16usize, 0.25f32), (128, 1.0), (5, 0.05)] {
            let set = random_set(dim as u64, 60, 25, dim);
            let index = PresenceIndex::build(&set);
            let candidates: Vec<f32> = (0..set.rows())
                .step_by(7)
                .flat_map(|r| set.row(r).to_vec())
                .collect();
            let brute = set.presence_many(&candidates, eps).expect("matching dims");
            let indexed = index
                .presence_many(&candidates, eps)
                .expect("matching dims");
            assert_eq!(brute, indexed, "dim {dim}, ε {eps}");
            let hits: usize = brute.iter().map(|b| b.count_ones()).sum();
            assert!(
                hits > brute.len(),
                "dim {dim}: the test needs hits beyond the candidates' own images"
            );
        }
    }

    #[test]
    fn early_exit_distance_agrees_with_the_full_sum() {
        let mut rng = Seed::job(5).rng();
        for _ in 0..500 {
            let a: Vec<f32> = (0..37).map(|_| rng.random_range(0.0..1.0)).collect();
            let b: Vec<f32> = (0..37).map(|_| rng.random_range(0.0..1.0)).collect();
            let full: f32 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
            let eps2 = rng.random_range(0.0..6.0f32);
            if (full - eps2).abs() > 1e-4 {
                assert_eq!(within(&a, &b, eps2), full <= eps2);
            }
        }
    }

    #[test]
    fn presence_rejects_a_candidate_of_the_wrong_dimension() {
        let set = random_set(2, 3, 4, 8);
        assert!(matches!(
            set.presence(&[0.0; 7], 0.1),
            Err(VisionError::DimensionMismatch {
                expected: 8,
                got: 7
            })
        ));
    }

    #[test]
    fn loading_png_and_jpeg_keeps_size_and_colour() {
        let camera = vision::load(&asset("camera.png")).expect("camera.png decodes");
        assert_eq!((camera.gray.width, camera.gray.height), (512, 512));
        let rocket = vision::load(&asset("rocket.jpg")).expect("rocket.jpg decodes");
        assert_eq!((rocket.rgb.width(), rocket.rgb.height()), (640, 427));
        assert!(rocket.gray.pixels.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    /// Small PNG (grey, colour, with alpha) and JPEG images decode to their size; they are the
    /// seeds of the `image` fuzz target.
    #[test]
    fn small_images_decode_the_fuzz_seeds() {
        let rgb =
            image::RgbImage::from_fn(12, 8, |x, y| image::Rgb([x as u8 * 20, y as u8 * 30, 90]));
        let images = [
            (
                "grey.png",
                image::DynamicImage::ImageLuma8(
                    image::DynamicImage::ImageRgb8(rgb.clone()).to_luma8(),
                ),
                image::ImageFormat::Png,
            ),
            (
                "colour.png",
                image::DynamicImage::ImageRgb8(rgb.clone()),
                image::ImageFormat::Png,
            ),
            (
                "alpha.png",
                image::DynamicImage::ImageRgba8(
                    image::DynamicImage::ImageRgb8(rgb.clone()).to_rgba8(),
                ),
                image::ImageFormat::Png,
            ),
            (
                "colour.jpg",
                image::DynamicImage::ImageRgb8(rgb),
                image::ImageFormat::Jpeg,
            ),
        ];
        for (name, picture, format) in images {
            let mut bytes = Vec::new();
            picture
                .write_to(&mut std::io::Cursor::new(&mut bytes), format)
                .unwrap();
            let decoded = vision::decode(&bytes, Path::new(name)).unwrap();
            assert_eq!(
                (decoded.rgb.width(), decoded.rgb.height()),
                (12, 8),
                "{name}"
            );
            super::seeds::write("image", name, &bytes);
        }
    }

    #[test]
    fn loading_errors_name_the_path() {
        let dir = tempfile::tempdir().expect("temporary directory");
        let missing = dir.path().join("no-such-image.png");
        let truncated = dir.path().join("truncated.png");
        let text = dir.path().join("notes.png");
        let bytes = std::fs::read(asset("camera.png")).expect("asset exists");
        std::fs::write(&truncated, &bytes[..bytes.len() / 3]).expect("write");
        std::fs::write(&text, "these are not pixels").expect("write");
        for (path, kind) in [
            (&missing, "read"),
            (&truncated, "decode"),
            (&text, "decode"),
        ] {
            let error = vision::load(path).expect_err("must not load");
            let message = error.to_string();
            assert!(
                message.contains(&path.display().to_string()),
                "{kind}: {message}"
            );
            match (kind, &error) {
                ("read", VisionError::Read { .. }) | ("decode", VisionError::Decode { .. }) => {}
                _ => panic!("{kind}: unexpected variant {error:?}"),
            }
        }
    }

    #[test]
    fn the_generator_computes_each_image_once_and_persists_it() {
        let dir = tempfile::tempdir().expect("temporary directory");
        let config = FeatureConfig {
            detector: DetectorKind::Harris,
            ..FeatureConfig::default()
        };
        let image = render(&scene(9, 30, 64.0), 64, None);
        let first = FeatureGenerator::with_disk_cache(config, dir.path());
        let a = first.features_of_gray(&image).expect("features");
        let again = first.features_of_gray(&image).expect("features");
        assert!(
            std::sync::Arc::ptr_eq(&a, &again),
            "the second call must come from memory"
        );
        assert_eq!(first.cached(), 1);
        let second = FeatureGenerator::with_disk_cache(config, dir.path());
        assert_eq!(*second.features_of_gray(&image).expect("features"), *a);
        // A corrupt entry is recomputed, not trusted.
        for entry in walk(dir.path()) {
            std::fs::write(entry, b"garbage").expect("write");
        }
        let third = FeatureGenerator::with_disk_cache(config, dir.path());
        assert_eq!(*third.features_of_gray(&image).expect("features"), *a);
        // Another configuration does not see these entries.
        let jet = FeatureConfig {
            descriptor: DescriptorKind::Jet,
            ..config
        };
        let other = FeatureGenerator::with_disk_cache(jet, dir.path())
            .features_of_gray(&image)
            .expect("features");
        assert_eq!(other.dim, 5 + vision::colour::COLOUR_DIM);
    }

    fn walk(dir: &Path) -> Vec<PathBuf> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).expect("readable").flatten() {
            let path = entry.path();
            if path.is_dir() {
                files.extend(walk(&path));
            } else {
                files.push(path);
            }
        }
        files
    }

    #[test]
    fn a_job_file_section_deserialises_with_defaults_and_rejects_typos() {
        let config: FeatureConfig = toml::from_str(
            "detector = \"harris\"\ndescriptor = \"jet\"\nmax_keypoints = 50\n[harris]\nsigma_i = 3.0\n",
        )
        .expect("valid section");
        assert_eq!(config.detector, DetectorKind::Harris);
        assert_eq!(config.harris.sigma_i, 3.0);
        assert_eq!(config.harris.kappa, HarrisParams::default().kappa);
        assert_eq!(config.epsilon(), DescriptorKind::Jet.default_epsilon());
        assert!(toml::from_str::<FeatureConfig>("max_keypoint = 5").is_err());
        assert!(toml::from_str::<FeatureConfig>("[dog]\ncontrast = 0.1").is_err());
    }

    #[test]
    fn positions_appended_to_descriptors_are_the_keypoints_places_scaled_by_the_weight() {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let small = GrayF32::from_fn(128, 96, |x, y| picture.gray.at(4 * x, 4 * y));
        let plain = FeatureConfig {
            max_keypoints: 30,
            ..FeatureConfig::default()
        };
        let placed = FeatureConfig {
            position_weight: 2.0,
            ..plain
        };
        let (a, b) = (
            vision::extract(&small, &plain),
            vision::extract(&small, &placed),
        );
        assert!(!a.is_empty());
        assert_eq!(b.dim, a.dim + 2);
        assert_eq!(placed.feature_dim(), b.dim);
        assert_eq!(a.keypoints, b.keypoints);
        for (i, k) in b.keypoints.iter().enumerate() {
            let row = b.descriptor(i);
            assert_eq!(&row[..a.dim], a.descriptor(i));
            assert!((row[a.dim] - 2.0 * k.x / 128.0).abs() < 1e-6);
            assert!((row[a.dim + 1] - 2.0 * k.y / 96.0).abs() < 1e-6);
        }
        assert_ne!(plain.digest(), placed.digest());
        let negative = FeatureConfig {
            position_weight: -1.0,
            ..plain
        };
        assert_eq!(
            negative.validate().unwrap_err().key,
            "features.position_weight"
        );
    }

    #[test]
    fn every_detector_and_descriptor_works_on_a_photograph() {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let small = GrayF32::from_fn(128, 128, |x, y| picture.gray.at(4 * x, 4 * y));
        for detector in [
            DetectorKind::Auto,
            DetectorKind::Dog,
            DetectorKind::Harris,
            DetectorKind::Dense,
        ] {
            for descriptor in [DescriptorKind::Sift, DescriptorKind::Jet] {
                let config = FeatureConfig {
                    detector,
                    descriptor,
                    max_keypoints: 40,
                    ..FeatureConfig::default()
                };
                let f = vision::extract(&small, &config);
                assert!(
                    !f.is_empty() && f.len() <= 40,
                    "{detector:?}/{descriptor:?}: {} keypoints",
                    f.len()
                );
                assert_eq!(f.dim, descriptor.dim() + vision::colour::COLOUR_DIM);
                assert_eq!(f.descriptors.len(), f.len() * f.dim);
                assert!(f.descriptors.iter().all(|v| v.is_finite()));
                if descriptor == DescriptorKind::Sift {
                    let grey = &f.descriptor(0)[..descriptor.dim()];
                    let norm: f32 = grey.iter().map(|v| v * v).sum::<f32>().sqrt();
                    assert!((norm - 1.0).abs() < 1e-4);
                }
            }
        }
    }

    #[test]
    fn drawing_marks_the_image_and_writing_errors_name_the_path() {
        let mut rgb = image::RgbImage::new(40, 40);
        let k = Keypoint {
            x: 20.0,
            y: 20.0,
            scale: 4.0,
            angle: 0.0,
            response: 1.0,
        };
        vision::draw_keypoints(&mut rgb, &[k]);
        assert_ne!(rgb.get_pixel(28, 20).0, [0, 0, 0], "circle of radius 2σ");
        assert_ne!(rgb.get_pixel(24, 20).0, [0, 0, 0], "orientation tick");
        assert_eq!(
            rgb.get_pixel(20, 26).0,
            [0, 0, 0],
            "nothing inside the circle off the tick"
        );
        let bad = Path::new("/nonexistent-dir/out.png");
        let error = vision::save_png(&rgb, bad).expect_err("directory does not exist");
        assert!(error.to_string().contains("/nonexistent-dir/out.png"));
    }

    #[test]
    fn a_reused_workspace_changes_nothing() {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let g = &picture.gray;
        let large = GrayF32::from_fn(200, 150, |x, y| g.at(2 * x + 50, 2 * y + 100));
        let small = GrayF32::from_fn(90, 120, |x, y| g.at(x + 300, y + 200));
        for detector in DETECTORS {
            let config = FeatureConfig {
                detector,
                max_keypoints: 0,
                ..FeatureConfig::default()
            };
            let mut workspace = vision::Workspace::default();
            for image in [&large, &small, &large] {
                let reused = vision::extract_with(image, &config, &mut workspace);
                assert_eq!(reused, vision::extract(image, &config), "{detector:?}");
            }
        }
    }

    const DETECTORS: [DetectorKind; 5] = [
        DetectorKind::Auto,
        DetectorKind::Dog,
        DetectorKind::Harris,
        DetectorKind::Dense,
        DetectorKind::None,
    ];

    #[test]
    fn detector_none_keeps_the_colour_layout_alone_and_needs_it() {
        use vcp_core::env::Observation;
        use vcp_core::rlvc::PerceptFeatures;
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let config = FeatureConfig {
            detector: DetectorKind::None,
            ..FeatureConfig::default()
        };
        config.validate().expect("none with the layout on is valid");
        assert!(vision::extract_picture(&picture, &config).is_empty());
        let percept =
            PerceptFeatures::of(&Observation::Image(picture.rgb.clone()), &config).unwrap();
        assert_eq!(percept.descriptor_count(), 0);
        let layout = vision::colour_layout(&picture.rgb, &config.appearance);
        assert_eq!(percept.values(), layout.as_slice());
        assert!(!layout.is_empty());
        let blind = FeatureConfig {
            appearance: vision::AppearanceConfig::off(),
            ..config
        };
        let vcp_core::param_error::ParamError { key, expected: why } =
            blind.validate().unwrap_err();
        assert_eq!(key, "features.detector");
        assert!(why.contains("appearance"), "{why}");
    }

    #[test]
    fn tiny_and_empty_images_have_no_features_and_do_not_panic() {
        for (w, h) in [(0, 0), (1, 1), (2, 7), (3, 3), (5, 4), (17, 9)] {
            let image = GrayF32::from_fn(w, h, |x, y| ((x + 2 * y) % 3) as f32 / 2.0);
            for detector in DETECTORS {
                let config = FeatureConfig {
                    detector,
                    ..FeatureConfig::default()
                };
                let f = vision::extract(&image, &config);
                assert_eq!(f.descriptors.len(), f.len() * f.dim, "{w}×{h} {detector:?}");
                if w < vision::features::MIN_SIDE || h < vision::features::MIN_SIDE {
                    assert!(f.is_empty(), "{w}×{h} {detector:?}");
                }
            }
        }
    }

    fn plain(rgb: [u8; 3]) -> vision::Picture {
        vision::Picture::from_dynamic(image::DynamicImage::ImageRgb8(image::RgbImage::from_pixel(
            48,
            48,
            image::Rgb(rgb),
        )))
    }

    /// Whether some descriptor of `a` is within ε of some descriptor of `b`.
    fn shares_a_feature(a: &Features, b: &Features, epsilon: f32) -> bool {
        (0..a.len()).any(|i| {
            (0..b.len()).any(|j| within(a.descriptor(i), b.descriptor(j), epsilon * epsilon))
        })
    }

    #[test]
    fn plain_colour_views_get_grid_keypoints_whose_colour_tells_them_apart() {
        let config = FeatureConfig::default();
        let colours = [
            [200, 40, 40],
            [40, 160, 40],
            [60, 60, 220],
            [120, 120, 120],
            [200, 200, 200],
        ];
        let features: Vec<Features> = colours
            .iter()
            .map(|&c| vision::extract_picture(&plain(c), &config))
            .collect();
        for (f, c) in features.iter().zip(colours) {
            // No interest point on a flat image: every keypoint is a grid point.
            assert!(
                f.len() >= config.dense.fill_below,
                "{c:?}: {} keypoints",
                f.len()
            );
            assert!(
                f.keypoints
                    .iter()
                    .all(|k| k.response == 0.0 && k.angle == 0.0)
            );
            assert_eq!(f.dim, 128 + vision::colour::COLOUR_DIM);
        }
        for i in 0..colours.len() {
            // The same colour elsewhere is recognised …
            let again = vision::extract_picture(&plain(colours[i]), &config);
            assert!(shares_a_feature(&features[i], &again, config.epsilon()));
            // … and no other colour is (two greys included: intensity counts too).
            for j in 0..colours.len() {
                if i != j {
                    assert!(
                        !shares_a_feature(&features[i], &features[j], config.epsilon()),
                        "{:?} and {:?} share a feature",
                        colours[i],
                        colours[j]
                    );
                }
            }
        }
        // Without colour, flat views all have the same (zero) descriptor.
        let grey = FeatureConfig {
            colour_weight: 0.0,
            ..config
        };
        let a = vision::extract_picture(&plain(colours[0]), &grey);
        let b = vision::extract_picture(&plain(colours[1]), &grey);
        assert!(shares_a_feature(&a, &b, grey.epsilon()));
    }

    #[test]
    fn the_dense_detector_alone_covers_the_image_upright() {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let config = FeatureConfig {
            detector: DetectorKind::Dense,
            max_keypoints: 0,
            ..FeatureConfig::default()
        };
        let f = vision::extract_picture(&picture, &config);
        let expected = vision::dense::grid(512, 512, &config.dense, 0);
        assert_eq!(f.keypoints, expected);
        assert!(f.keypoints.iter().all(|k| k.angle == 0.0));
        // A textured photograph: the grid's SIFT parts are not empty.
        assert!((0..f.len()).all(|i| f.descriptor(i)[..128].iter().any(|&v| v > 0.0)));
    }

    #[test]
    fn a_sparse_view_is_filled_in_up_to_its_budget_and_a_rich_one_is_not() {
        let picture = vision::load(&asset("camera.png")).expect("asset");
        let rich = FeatureConfig {
            detector: DetectorKind::Dog,
            max_keypoints: 60,
            ..FeatureConfig::default()
        };
        let f = vision::extract_picture(&picture, &rich);
        assert!(
            f.keypoints.iter().all(|k| k.response > 0.0),
            "no grid point in a rich view"
        );
        // One blob: one or two DoG keypoints, then the grid up to the budget.
        let blob = GrayF32::from_fn(64, 64, |x, y| {
            let d2 = (x as f32 - 32.0).powi(2) + (y as f32 - 32.0).powi(2);
            0.3 + 0.5 * (-d2 / 50.0).exp()
        });
        let sparse = vision::extract(&blob, &rich);
        let detected = sparse.keypoints.iter().filter(|k| k.response > 0.0).count();
        assert!(
            detected >= 1 && detected < rich.dense.fill_below,
            "{detected} detected"
        );
        assert_eq!(
            sparse.len(),
            detected + vision::dense::grid(64, 64, &rich.dense, 60 - detected).len()
        );
        let off = FeatureConfig {
            dense: vision::dense::DenseParams {
                fill_below: 0,
                ..rich.dense
            },
            ..rich
        };
        assert_eq!(vision::extract(&blob, &off).len(), detected);
    }

    #[test]
    fn auto_calibration_keeps_the_target_in_the_median_view_and_is_seeded() {
        let picture = vision::load(&asset("coffee.png")).expect("asset");
        let views: Vec<image::RgbImage> = (0..12)
            .map(|i| {
                image::imageops::crop_imm(&picture.rgb, 40 * i, 30 * (i % 5), 96, 96).to_image()
            })
            .collect();
        let mut config = FeatureConfig {
            max_keypoints: 40,
            ..FeatureConfig::default()
        };
        config.auto.target_keypoints = 12;
        let resolved = config.calibrated_on(&views, Seed(7));
        assert_eq!(resolved.detector, DetectorKind::Dog);
        let t = resolved.dog.contrast_threshold;
        assert!(
            (config.auto.min_contrast..=config.auto.max_contrast).contains(&t),
            "{t}"
        );
        assert_eq!(
            resolved,
            config.calibrated_on(&views, Seed(7)),
            "same seed, same threshold"
        );
        // All 12 views are sampled (fewer than `auto.sample`): at the threshold, the median
        // view has the target number of DoG keypoints.
        let mut counts: Vec<usize> = views
            .iter()
            .map(|v| {
                let gray = vision::calibrate::gray_of(v);
                let space = vision::scale_space::ScaleSpace::build(&gray, resolved.scale_space);
                vision::dog::detect(&space, &resolved.dog).len()
            })
            .collect();
        counts.sort();
        assert!(
            t > config.auto.min_contrast && t < config.auto.max_contrast,
            "{t}"
        );
        assert!(counts[4] < 12 && counts[5] >= 12, "{counts:?} at {t}");
        // A resolved configuration is left alone.
        assert_eq!(resolved.calibrated_on(&views[..1], Seed(8)), resolved);
    }

    #[test]
    fn epsilon_does_not_change_the_cache_key() {
        let config = FeatureConfig::default();
        let other = FeatureConfig {
            epsilon: Some(0.2),
            ..config
        };
        assert_eq!(config.digest(), other.digest());
        let harris = FeatureConfig {
            detector: DetectorKind::Harris,
            ..config
        };
        assert_ne!(config.digest(), harris.digest());
    }
}
