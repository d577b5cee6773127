//! Geometry, rendering and world tests of the scene crate.

use aif_scene::*;
use proptest::prelude::*;

/// `r(s)`: the precision layer's redness-weighted centroid of the largest
/// red region, in normalized coordinates (`None` without red).
fn red_centroid(image: &[f32], camera: &Camera) -> Option<[f64; 2]> {
    use aif_precision::{
        GridConvention, PixelGrid, RedRegionCentroid, SalienceLocator, REDNESS_THRESHOLD,
    };
    let grid = PixelGrid::new(camera.width, camera.height, GridConvention::PixelCentres).ok()?;
    let image: Vec<f64> = image.iter().map(|&v| v as f64).collect();
    RedRegionCentroid::new(grid, REDNESS_THRESHOLD).locate(&image)
}

/// Centre of the image ellipse of a sphere (exact perspective): a sphere of
/// angular radius alpha whose centre is theta off the optical axis images to
/// an ellipse centred at f (tan(theta + alpha) + tan(theta - alpha)) / 2 from
/// the principal point, along the radial direction; plus its half major axis.
fn ellipse(cam: &Camera, centre: [f64; 3], o: Orientation) -> (f64, f64, f64) {
    let c = cam.to_camera(centre, o);
    let f = cam.focal_px();
    let dist = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    let theta = c[1].hypot(c[2]).atan2(c[0]);
    let alpha = (0.5 / dist).asin();
    let p = cam.project(centre, o).unwrap().unwrap();
    let (rp, rc) = (
        f * theta.tan(),
        f * ((theta + alpha).tan() + (theta - alpha).tan()) / 2.0,
    );
    let scale = if rp > 1e-9 { rc / rp } else { 1.0 };
    let half_major = f * ((theta + alpha).tan() - (theta - alpha).tan()) / 2.0;
    (
        16.0 + (p.u - 16.0) * scale,
        16.0 + (p.v - 16.0) * scale,
        half_major,
    )
}

/// A red sphere at distance `d` along the ray through pixel `(pu, pv)`.
fn sphere_at_pixel(cam: &Camera, pu: f64, pv: f64, d: f64, o: Orientation) -> [f64; 3] {
    let r = cam.ray(pu, pv, o);
    [
        cam.position[0] + d * r[0],
        cam.position[1] + d * r[1],
        cam.position[2] + d * r[2],
    ]
}

fn centroid_px(image: &[f32], cam: &Camera) -> [f64; 2] {
    let [u, v] = red_centroid(image, cam).expect("red in view");
    cam.to_pixel(u, v)
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(256))]

    /// Whole view, orientations within +-40 deg, fully visible spheres: the
    /// red centroid of the render is the centre of the sphere's image (the
    /// exact perspective ellipse) within 0.1 px, and the projected 3-D centre
    /// within 0.3 px wherever perspective leaves it there (distance >= 4, the
    /// experiments' range, and projected centre within 12 px of the image
    /// centre; farther out the ellipse centre moves outward by up to ~0.45 px:
    /// geometry, not rendering error).
    #[test]
    fn red_centroid_matches_the_projection(
        pu in 0.5f64..31.5, pv in 0.5f64..31.5, d in 3.0f64..7.0,
        pitch in -40.0f64..40.0, yaw in -40.0f64..40.0,
    ) {
        let o = Orientation::new(pitch, yaw).unwrap();
        let mut scene = Scene::paper();
        let cam = scene.camera;
        let c = sphere_at_pixel(&cam, pu, pv, d, o);
        let (eu, ev, r) = ellipse(&cam, c, o);
        prop_assume!(eu - r > 0.5 && eu + r < 31.5 && ev - r > 0.5 && ev + r < 31.5);
        scene.set_position(0, c).unwrap();
        let img = scene.render_image(o).unwrap();
        let [u, v] = centroid_px(&img, &cam);
        prop_assert!((u - eu).hypot(v - ev) < 0.1, "centroid ({u}, {v}) vs ellipse centre ({eu}, {ev})");
        if d >= 4.0 && (pu - 16.0).hypot(pv - 16.0) <= 12.0 {
            prop_assert!((u - pu).hypot(v - pv) < 0.3, "centroid ({u}, {v}) vs projected ({pu}, {pv})");
        }
    }

    /// Turning the camera to the exact gimbal angles of a visible sphere's
    /// pixel centres it within 0.5 px (measured on the render).
    #[test]
    fn turning_to_a_sphere_centres_it(
        pu in 2.0f64..30.0, pv in 2.0f64..30.0, d in 3.5f64..7.0,
        pitch in -40.0f64..40.0, yaw in -40.0f64..40.0,
    ) {
        let o = Orientation::new(pitch, yaw).unwrap();
        let mut scene = Scene::paper();
        let cam = scene.camera;
        let c = sphere_at_pixel(&cam, pu, pv, d, o);
        scene.set_position(0, c).unwrap();
        let turned = cam.turn_to_centre(pu, pv, o);
        let img = scene.render_image(turned).unwrap();
        let [u, v] = centroid_px(&img, &cam);
        prop_assert!((u - 16.0).hypot(v - 16.0) < 0.5, "after the turn the sphere is at ({u}, {v})");
    }
}

/// The reference's independent pitch/yaw offsets (used by the agent) from
/// the zero orientation: exact on the axes, and the residual of about 1 px
/// MODEL.md section 1 mentions elsewhere (at most 1.5 px within 14 px of
/// the centre, the reach task's range).
#[test]
fn independent_offsets_leave_a_small_residual() {
    let cam = Camera::default();
    let o = Orientation::default();
    let mut worst: f64 = 0.0;
    for i in 0..=28 {
        for j in 0..=28 {
            let (pu, pv) = (2.0 + i as f64, 2.0 + j as f64);
            if (pu - 16.0).hypot(pv - 16.0) > 14.0 {
                continue;
            }
            let c = sphere_at_pixel(&cam, pu, pv, 5.0, o);
            let turned = cam.pixel_offset_deg(pu, pv);
            let p = cam.project(c, turned).unwrap().unwrap();
            let residual = (p.u - 16.0).hypot(p.v - 16.0);
            if pu == 16.0 || pv == 16.0 {
                assert!(
                    residual < 1e-9,
                    "on an axis the offsets are exact: {residual}"
                );
            }
            worst = worst.max(residual);
        }
    }
    println!("independent offsets: worst residual {worst:.3} px within 14 px");
    assert!(worst < 1.5, "{worst}");
}

#[test]
fn projection_and_sign_conventions() {
    let cam = Camera::default();
    assert!((cam.focal_px() - 19.07).abs() < 0.005);
    let o = Orientation::default();
    let p = cam.project([4.0, 1.0, 0.0], o).unwrap().unwrap();
    // u = 16 + f (-y)/x, v = 16 + f (-(z - 1))/x
    assert!((p.u - (16.0 - cam.focal_px() / 4.0)).abs() < 1e-12);
    assert!((p.v - (16.0 + cam.focal_px() / 4.0)).abs() < 1e-12);
    assert!(
        cam.project(ABSENT_POSITION, o).unwrap().is_none(),
        "behind the camera"
    );
    // Positive yaw turns left: a point to the left moves right in the image.
    let left = cam
        .project(
            [4.0, 1.0, 1.0],
            Orientation {
                pitch_deg: 0.0,
                yaw_deg: 10.0,
            },
        )
        .unwrap()
        .unwrap();
    assert!(left.u > cam.project([4.0, 1.0, 1.0], o).unwrap().unwrap().u);
    // Positive pitch looks down: a point below moves up in the image.
    let low = cam
        .project(
            [4.0, 0.0, 0.0],
            Orientation {
                pitch_deg: 10.0,
                yaw_deg: 0.0,
            },
        )
        .unwrap()
        .unwrap();
    assert!(low.v < cam.project([4.0, 0.0, 0.0], o).unwrap().unwrap().v);
    // Normalized coordinates.
    assert_eq!(cam.to_normalized(16.0, 0.0), [0.0, -1.0]);
    assert_eq!(cam.to_pixel(1.0, 0.0), [32.0, 16.0]);
    // Offsets: right of centre -> negative yaw; below -> positive pitch.
    let off = cam.pixel_offset_deg(24.0, 24.0);
    assert!(off.yaw_deg < 0.0 && off.pitch_deg > 0.0);
}

/// The intention layer's copy of the pixel -> angle rule agrees with the camera's.
#[test]
fn intentions_pinhole_agrees_with_the_camera() {
    let cam = Camera::default();
    let pinhole = aif_intentions::PinholeAngles::default();
    for i in 0..=20 {
        for j in 0..=20 {
            let (un, vn) = (-1.0 + 0.1 * i as f64, -1.0 + 0.1 * j as f64);
            let [u, v] = cam.to_pixel(un, vn);
            let a = cam.pixel_offset_deg(u, v);
            let [pitch, yaw] = pinhole.offset_deg(un, vn);
            assert!((a.pitch_deg - pitch).abs() < 1e-9 && (a.yaw_deg - yaw).abs() < 1e-9);
        }
    }
}

#[test]
fn absent_sphere_renders_the_empty_background() {
    let scene = Scene::paper();
    let img = scene.render_image(Orientation::default()).unwrap();
    assert!(img.iter().all(|&v| (v - 0.8).abs() < 1e-6));
    assert!(red_centroid(&img, &scene.camera).is_none());
}

/// Anti-aliasing makes the image a continuous function of the position:
/// no pixel jumps when the sphere moves a little. Each sub-sample's coverage
/// ramps over one sub-pixel (0.25 px, 0.052 world units at distance 4), so
/// a move of delta changes a pixel by at most ~delta / 0.052 x (1 - 0.8 + 0.8)
/// = 19 delta; a discontinuity would show as a jump of 1/16 per sub-sample.
#[test]
fn image_is_continuous_in_position() {
    let mut scene = Scene::paper();
    let o = Orientation::default();
    let delta = 1e-3;
    let mut prev: Option<Vec<f32>> = None;
    let mut worst: f32 = 0.0;
    for k in 0..300 {
        let y = 0.3 + delta * k as f64;
        scene.set_position(0, [4.0, y, 1.2]).unwrap();
        let img = scene.render_image(o).unwrap();
        if let Some(p) = &prev {
            let step = p
                .iter()
                .zip(&img)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            worst = worst.max(step);
        }
        prev = Some(img);
    }
    println!("largest pixel change per {delta} move: {worst}");
    assert!(worst > 0.0 && worst < 25.0 * delta as f32, "{worst}");
}

#[test]
fn non_finite_inputs_are_errors() {
    let mut scene = Scene::paper();
    assert!(scene.set_position(0, [f64::NAN, 0.0, 0.0]).is_err());
    assert!(
        scene.set_position(3, [1.0, 0.0, 0.0]).is_err(),
        "no such object"
    );
    assert!(Orientation::new(f64::INFINITY, 0.0).is_err());
    let bad = Orientation {
        pitch_deg: f64::NAN,
        yaw_deg: 0.0,
    };
    assert!(scene.render_image(bad).is_err());
    assert!(scene
        .camera
        .project([f64::NAN, 0.0, 0.0], Orientation::default())
        .is_err());
    let mut small = vec![0.0; 10];
    assert!(scene.render(Orientation::default(), &mut small).is_err());
    scene.objects[0].radius = -1.0;
    assert!(scene.render_image(Orientation::default()).is_err());
    let mut world = SimulatedWorld::new(Scene::paper(), ACTION_NOISE_VARIANCE, 1).unwrap();
    assert!(world.act([f64::NAN, 0.0], 0.4).is_err());
    assert!(world.act([0.0, 0.0], f64::INFINITY).is_err());
    assert!(world
        .set_cue(Cue {
            u_n: f64::NAN,
            v_n: 0.0,
            strength: 1.0
        })
        .is_err());
    assert!(SimulatedWorld::new(Scene::paper(), -1.0, 1).is_err());
}

#[test]
fn world_senses_and_acts_deterministically() {
    let run = |seed| {
        let mut w = SimulatedWorld::new(Scene::paper(), ACTION_NOISE_VARIANCE, seed).unwrap();
        w.set_object_position(0, [4.0, 0.5, 1.0]).unwrap();
        w.set_cue(Cue::at(0.2, -0.1)).unwrap();
        for _ in 0..10 {
            w.act([1.0, -2.0], 0.4).unwrap();
        }
        let s = w.sense().unwrap();
        (s.camera, s.cue, s.image.to_vec())
    };
    let (a, cue, img) = run(5);
    let (b, _, img_b) = run(5);
    assert_eq!(a, b, "same seed, same trajectory");
    assert_eq!(img, img_b);
    assert_eq!(cue.to_array(), [0.2, -0.1, 1.0]);
    // 10 steps of 0.4 x (1, -2) plus small noise.
    assert!(
        (a.pitch_deg - 4.0).abs() < 0.1 && (a.yaw_deg + 8.0).abs() < 0.1,
        "{a:?}"
    );
    assert_ne!(run(6).0, a, "another seed, another noise draw");
    assert_eq!(Cue::off().to_array(), [0.0; 3]);
}

#[test]
fn training_sampler_is_seeded_and_labelled() {
    let cfg = SamplingConfig::default();
    let mut a = TrainingSampler::new(cfg, 11).unwrap();
    let mut b = TrainingSampler::new(cfg, 11).unwrap();
    let (mut ia, mut la, mut ib, mut lb) = (vec![], vec![], vec![], vec![]);
    a.batch(64, &mut ia, &mut la).unwrap();
    b.batch(64, &mut ib, &mut lb).unwrap();
    assert_eq!((ia.clone(), la.clone()), (ib, lb), "same seed, same data");
    let cam = Camera::default();
    let (mut absent, mut checked) = (0, 0);
    for k in 0..64 {
        let img = &ia[k * 3072..(k + 1) * 3072];
        let l = &la[k * 8..(k + 1) * 8];
        assert!(l[3..].iter().all(|&v| v == 0.0));
        let [u, v] = cam.to_pixel(l[0] as f64, l[1] as f64);
        assert!((-2.0..=34.0).contains(&u) && (-2.0..=34.0).contains(&v));
        if l[2] == -1.0 {
            absent += 1;
            assert!(
                img.iter().all(|&v| (v - 0.8).abs() < 1e-6),
                "absent images are empty"
            );
        } else if l[2] < 1.0 {
            continue; // faint spheres: tested below
        } else {
            // A fully visible sphere's centroid is near its label.
            if (4.0..28.0).contains(&u) && (4.0..28.0).contains(&v) {
                let [cu, cv] = {
                    let [a, b] = red_centroid(img, &cam).unwrap();
                    cam.to_pixel(a, b)
                };
                assert!(
                    (cu - u).hypot(cv - v) < 0.6,
                    "label ({u}, {v}) vs centroid ({cu}, {cv})"
                );
                checked += 1;
            }
        }
    }
    assert!(absent > 3 && absent < 30, "{absent} absent of 64");
    assert!(checked > 5);
    assert!(SamplingConfig {
        absent_fraction: 1.5,
        ..cfg
    }
    .validate()
    .is_err());
    assert!(TrainingSampler::new(
        SamplingConfig {
            distance_range: [0.5, 2.0],
            ..cfg
        },
        0
    )
    .is_err());
}

/// Absent images labelled over a range of presence: the labels fall in it,
/// spread over it, and the images stay empty; by default the label is
/// exactly -1; a value outside [-1, 1) is refused.
#[test]
fn absent_presence_range() {
    let ranged = SamplingConfig {
        absent_fraction: 1.0,
        absent_presence_max: -0.5,
        ..SamplingConfig::default()
    };
    let (mut images, mut labels) = (vec![], vec![]);
    TrainingSampler::new(ranged, 4)
        .unwrap()
        .batch(64, &mut images, &mut labels)
        .unwrap();
    let presence: Vec<f32> = labels.chunks_exact(8).map(|l| l[2]).collect();
    assert!(
        presence.iter().all(|p| (-1.0..=-0.5).contains(p)),
        "{presence:?}"
    );
    let (lo, hi) = presence
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &p| (a.min(p), b.max(p)));
    assert!(
        lo < -0.9 && hi > -0.6,
        "spread over the range: {lo} .. {hi}"
    );
    assert!(
        images.iter().all(|&v| (v - 0.8).abs() < 1e-6),
        "absent images are empty"
    );
    // Exactly -1 by default.
    let plain = SamplingConfig {
        absent_fraction: 1.0,
        ..SamplingConfig::default()
    };
    assert_eq!(plain.absent_presence_max, -1.0);
    let (mut i2, mut l2) = (vec![], vec![]);
    TrainingSampler::new(plain, 4)
        .unwrap()
        .batch(8, &mut i2, &mut l2)
        .unwrap();
    assert!(l2.chunks_exact(8).all(|l| l[2] == -1.0));
    for bad in [1.0, -1.5, f64::NAN] {
        let c = SamplingConfig {
            absent_presence_max: bad,
            ..SamplingConfig::default()
        };
        let err = c.validate().unwrap_err();
        assert!(err.to_string().contains("absent_presence_max"), "{err}");
    }
}

#[test]
fn faint_samples_scale_the_sphere_by_their_presence_label() {
    let cfg = SamplingConfig {
        faint_fraction: 1.0,
        absent_fraction: 0.0,
        turned_fraction: 0.0,
        faint_blur_px: 0.0,
        ..Default::default()
    };
    let mut sampler = TrainingSampler::new(cfg, 3).unwrap();
    let mut scene = Scene::paper();
    let mut img = vec![0.0; 3072];
    for _ in 0..20 {
        let info = sampler.next_into(&mut img).unwrap();
        scene.objects[0] = Sphere::red(info.centre);
        let solid = scene.render_image(info.orientation).unwrap();
        let floor = cfg.faint_floor;
        let alpha = (info.label[2] as f64 - floor) / (1.0 - floor);
        assert!(
            (alpha - info.opacity).abs() < 1e-6,
            "label {} opacity {}",
            info.label[2],
            info.opacity
        );
        assert!(info.label[2] as f64 >= floor - 1e-6);
        for (a, s) in img.iter().zip(&solid) {
            let expected = 0.8 + alpha as f32 * (s - 0.8);
            assert!((a - expected).abs() < 1e-5);
        }
    }
}

#[test]
fn faint_samples_are_blurred_more_the_fainter_they_are() {
    // Blur sigma = faint_blur_px (1 - alpha). Mass in view is kept (up to
    // what the blur carries out of the image), and the peak falls faster
    // than alpha as the blob spreads.
    let cfg = SamplingConfig {
        faint_fraction: 1.0,
        absent_fraction: 0.0,
        turned_fraction: 0.0,
        centre_range_px: [12.0, 20.0],
        faint_floor: -1.0,
        faint_blur_px: 4.0,
        ..Default::default()
    };
    let mut sampler = TrainingSampler::new(cfg, 5).unwrap();
    let mut scene = Scene::paper();
    let mut img = vec![0.0; 3072];
    let mut checked = 0;
    for _ in 0..40 {
        let info = sampler.next_into(&mut img).unwrap();
        let alpha = info.opacity;
        assert!(((info.label[2] as f64) - (-1.0 + 2.0 * alpha)).abs() < 1e-6);
        scene.objects[0] = Sphere::red(info.centre);
        let solid = scene.render_image(info.orientation).unwrap();
        let excess = |v: &[f32]| v[..1024].iter().map(|r| (r - 0.8) as f64).sum::<f64>();
        let (m_img, m_solid) = (excess(&img), excess(&solid));
        let sigma = cfg.faint_blur_px * (1.0 - alpha);
        if sigma < 1.5 {
            continue; // the blur's edge loss is not negligible only for wide blobs
        }
        checked += 1;
        assert!(
            (m_img - alpha * m_solid).abs() <= 0.05 * alpha * m_solid + 1e-3,
            "mass {m_img} vs {}",
            alpha * m_solid
        );
        let peak = |v: &[f32]| v[..1024].iter().map(|r| r - 0.8).fold(0.0f32, f32::max) as f64;
        assert!(peak(&img) < alpha * peak(&solid) + 1e-6);
    }
    assert!(checked > 5, "too few wide blobs drawn: {checked}");
}

proptest! {
    #![proptest_config(aif_testkit::proptest_config(128))]

    /// The render skips the rays of pixels whose centre ray proves that no
    /// ray of theirs touches an object; that must change no bit. Scenes of
    /// 1-3 spheres anywhere around the camera (in view, at the image's edge,
    /// behind it, close enough to fill the view, parked), radii 0.05-2,
    /// supersampling 1-5, orientations within +-60 deg: the same bits.
    #[test]
    fn culling_changes_no_pixel(
        spheres in proptest::collection::vec(
            ((-3.0f64..9.0, -8.0f64..8.0, -8.0f64..8.0), 0.05f64..2.0, 0.0f32..1.0),
            1..4,
        ),
        parked in any::<bool>(),
        ss in 1usize..6,
        pitch in -60.0f64..60.0, yaw in -60.0f64..60.0,
    ) {
        let mut scene = Scene { supersample: ss, ..Scene::default() };
        for (k, ((x, y, z), radius, g)) in spheres.into_iter().enumerate() {
            let centre = if parked && k == 0 { ABSENT_POSITION } else { [x, y, z] };
            scene.objects.push(Sphere { centre, radius, colour: [1.0, g, 0.0] });
        }
        let o = Orientation::new(pitch, yaw).unwrap();
        let fast = scene.render_image(o).unwrap();
        let mut reference = vec![f32::NAN; scene.image_len()];
        scene.render_every_ray(o, &mut reference).unwrap();
        for (i, (a, b)) in fast.iter().zip(&reference).enumerate() {
            prop_assert!(a.to_bits() == b.to_bits(), "value {i}: render {a} against every-ray {b}");
        }
    }
}
