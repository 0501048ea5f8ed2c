//! The depth sensor's noise (`[sim.camera.noise]`): on a flat wall facing the camera its
//! statistics are the model's, its parts each do what their field says, it is a function of the
//! episode's seed and step, it changes nothing else, and a bad field is named.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use sim::config::{CameraConfig, DepthNoiseConfig, MissingDepth, SimConfig};
use sim::{DepthNoise, Env, SimModel, TomlConfig};

fn camera(noise: DepthNoiseConfig) -> CameraConfig {
    CameraConfig { noise, ..CameraConfig::default() }
}

/// A wall facing the camera, `depth_m` away: every pixel's depth along the optical axis is the
/// same. `images` images of it through `noise`, each with its own draw.
fn wall(noise: &DepthNoiseConfig, depth_m: f32, images: u64) -> Vec<f32> {
    let camera = camera(noise.clone());
    let model = DepthNoise::new(&camera).expect("the noise is on");
    let pixels = (camera.width_px * camera.height_px) as usize;
    let mut all = Vec::new();
    for seed in 0..images {
        let mut image = vec![depth_m / camera.max_range_m as f32; pixels];
        model.apply(&mut Pcg64::seed_from_u64(seed), camera.width_px as usize, &mut image);
        all.extend(image.iter().map(|&d| d * camera.max_range_m as f32));
    }
    all
}

fn mean_and_deviation(xs: &[f32]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let var = xs.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[test]
fn on_a_flat_wall_the_noise_has_the_models_mean_and_deviation_at_each_depth() {
    let noise = DepthNoiseConfig { sigma_m: 0.01, sigma_per_m: 0.004, ..DepthNoiseConfig::default() };
    for depth in [1.0f32, 3.0, 6.0] {
        let depths = wall(&noise, depth, 16);
        let (mean, deviation) = mean_and_deviation(&depths);
        let sigma = 0.01 + 0.004 * f64::from(depth).powi(2);
        assert!((mean - f64::from(depth)).abs() < 0.05 * sigma, "{depth} m: mean {mean}");
        assert!((deviation / sigma - 1.0).abs() < 0.05, "{depth} m: deviation {deviation}, the model's {sigma}");
        // Gaussian: about 4.6% of draws lie beyond two deviations.
        let beyond = depths.iter().filter(|&&z| (f64::from(z) - f64::from(depth)).abs() > 2.0 * sigma).count();
        let share = beyond as f64 / depths.len() as f64;
        assert!((0.035..0.058).contains(&share), "{depth} m: {share} beyond 2 sigma");
    }
}

#[test]
fn depths_come_in_steps_beyond_the_range_they_are_missing_and_the_sky_stays_the_sky() {
    let stepped = DepthNoiseConfig { sigma_m: 0.05, quantisation_m: 0.02, ..DepthNoiseConfig::default() };
    for z in wall(&stepped, 4.0, 2) {
        let steps = z / 0.02;
        assert!((steps - steps.round()).abs() < 1e-3, "{z} is not a multiple of 2 cm");
    }
    let short = DepthNoiseConfig { dropout_beyond_m: Some(6.0), sigma_m: 0.01, ..DepthNoiseConfig::default() };
    assert!(wall(&short, 7.0, 1).iter().all(|&z| z == 0.0), "beyond 6 m every pixel is missing");
    assert!(wall(&short, 5.0, 1).iter().all(|&z| z > 4.9), "within it none is");
    // Where no ray hits (1), there is no depth to get wrong, unless that is beyond the range.
    let far = CameraConfig::default().max_range_m as f32;
    assert!(wall(&stepped, far, 1).iter().all(|&z| z == far));
    assert!(wall(&short, far, 1).iter().all(|&z| z == 0.0));
    // A driver that reads a missing pixel as nothing near gives the far end instead.
    let short_far = DepthNoiseConfig { missing_reads: MissingDepth::Far, ..short };
    assert!(wall(&short_far, 7.0, 1).iter().all(|&z| z == far), "beyond 6 m every pixel reads the far end");
    assert!(wall(&short_far, 5.0, 1).iter().all(|&z| z > 4.9 && z < 5.1), "within it none does");
}

#[test]
fn noisy_depths_stay_within_the_cameras_range() {
    let camera = CameraConfig::default();
    let (near, far) = (camera.min_range_m as f32, camera.max_range_m as f32);
    let wide =
        DepthNoiseConfig { sigma_m: 0.05, sigma_per_m: 0.02, quantisation_m: 0.01, ..DepthNoiseConfig::default() };
    // With the range cut short, a noisy depth can pass the range's end only where the cut is
    // close to it; the loop is compiled without the clamp where it cannot.
    let cut = |m| DepthNoiseConfig { dropout_beyond_m: Some(m), ..wide.clone() };
    for noise in [wide.clone(), cut(9.5), cut(6.0), DepthNoiseConfig { quantisation_m: 0.0, ..cut(9.5) }] {
        for depth in [near, 0.12, 1.0, 5.5, 5.99, 9.4, 9.9, far] {
            for z in wall(&noise, depth, 2) {
                // (A micrometre of slack for the normalisation's rounding on the way back to metres.)
                assert!(z == 0.0 || (near - 1e-6..=far).contains(&z), "{noise:?}: {z} m from a wall {depth} m away");
            }
        }
    }
}

#[test]
fn pixels_at_a_depth_edge_go_missing_at_the_configured_rate_and_no_others() {
    let camera = camera(DepthNoiseConfig { edge_dropout: 0.4, edge_jump_m: 0.5, ..DepthNoiseConfig::default() });
    let (width, height) = (camera.width_px as usize, camera.height_px as usize);
    let model = DepthNoise::new(&camera).unwrap();
    let (mut at_edge, mut missing_at_edge) = (0, 0);
    for seed in 0..200 {
        // A far wall on the left half, a near one on the right: the left half's last column is
        // 3 m further than its right neighbour, and the near wall's first column is nearer than
        // its left one, which does not make it an edge.
        let mut image: Vec<f32> = (0..width * height).map(|i| if i % width < width / 2 { 0.5 } else { 0.2 }).collect();
        model.apply(&mut Pcg64::seed_from_u64(seed), width, &mut image);
        for (i, &d) in image.iter().enumerate() {
            if i % width == width / 2 - 1 {
                at_edge += 1;
                missing_at_edge += usize::from(d == 0.0);
            } else {
                assert!(d > 0.0, "pixel {i} (not at the edge) is missing");
            }
        }
    }
    let share = missing_at_edge as f64 / at_edge as f64;
    assert!((share - 0.4).abs() < 0.04, "{share} of the edge's pixels are missing, not 0.4");
}

/// The pixels missing from a `width` x `height` image of a wall `wall_m` away with one pixel
/// `pixel_m` away at `at`, through noise that drops every pixel at an edge.
fn missing_around_one_pixel(
    width: u32,
    height: u32,
    at: (usize, usize),
    wall_m: f32,
    pixel_m: f32,
) -> Vec<(usize, usize)> {
    let noise = DepthNoiseConfig { sigma_m: 0.01, edge_dropout: 1.0, edge_jump_m: 0.5, ..DepthNoiseConfig::default() };
    let camera = CameraConfig { width_px: width, height_px: height, ..camera(noise) };
    let (w, far) = (width as usize, camera.max_range_m as f32);
    let mut image = vec![wall_m / far; w * height as usize];
    image[at.1 * w + at.0] = pixel_m / far;
    DepthNoise::new(&camera).unwrap().apply(&mut Pcg64::seed_from_u64(7), w, &mut image);
    image.iter().enumerate().filter(|&(_, &d)| d == 0.0).map(|(i, _)| (i % w, i / w)).collect()
}

#[test]
fn at_every_image_size_the_pixels_just_left_of_a_nearer_surface_and_only_those_go_missing() {
    // Widths around the noise loop's vectors of 8 pixels, and the camera's own.
    for (width, height) in [(1, 1), (1, 3), (3, 2), (7, 2), (8, 3), (9, 2), (15, 2), (16, 2), (17, 3), (64, 2)] {
        for y in 0..height as usize {
            for x in 0..width as usize {
                // A hole 5 m deep in a wall 2 m away is further than its right neighbour, where
                // it has one (a row's last pixel is its own right neighbour).
                let hole = if x + 1 < width as usize { vec![(x, y)] } else { vec![] };
                let missing = missing_around_one_pixel(width, height, (x, y), 2.0, 5.0);
                assert_eq!(missing, hole, "{width} x {height} image, a hole at ({x}, {y})");
                // A post 2 m away before a wall 5 m away: the wall's pixel left of it is further
                // than its right neighbour, the post's own pixel is not.
                let left_of_post = if x > 0 { vec![(x - 1, y)] } else { vec![] };
                let missing = missing_around_one_pixel(width, height, (x, y), 5.0, 2.0);
                assert_eq!(missing, left_of_post, "{width} x {height} image, a post at ({x}, {y})");
            }
        }
    }
}

#[test]
fn the_noise_is_the_episodes_and_steps_own_and_changes_nothing_else() {
    let noisy_config = |on: bool| {
        let mut config = SimConfig::default();
        if on {
            config.camera.noise =
                DepthNoiseConfig { sigma_m: 0.05, edge_dropout: 0.3, edge_jump_m: 0.5, ..Default::default() };
        }
        SimModel::new(config).unwrap()
    };
    let (plain, noisy) = (noisy_config(false), noisy_config(true));
    assert!(plain.depth_noise.is_none(), "off by default");
    let (mut a, mut b, mut twin) = (Env::new(&plain, 3, 0), Env::new(&noisy, 3, 0), Env::new(&noisy, 3, 0));
    let pixels = plain.camera.pixels();
    let (mut exact, mut image, mut again) = (vec![0.0; pixels], vec![0.0; pixels], vec![0.0; pixels]);
    let mut previous = vec![0.0; pixels];
    let action = plain.quadrotor.hover_action();
    for step in 0..20 {
        a.render_depth(&plain, &mut exact);
        b.render_depth(&noisy, &mut image);
        twin.render_depth(&noisy, &mut again);
        assert_eq!(image, again, "step {step}: the same seed and step, the same noise");
        assert_ne!(image, exact, "step {step}: noise");
        assert_ne!(image, previous, "step {step}: each step its own noise");
        previous.clone_from(&image);
        let (sa, sb) = (a.step(&plain, &action), b.step(&noisy, &action));
        twin.step(&noisy, &action);
        assert_eq!((a.quad, sa), (b.quad, sb), "the noise changes no flight and no reward");
    }
}

#[test]
fn a_bad_noise_field_is_named() {
    let check = crate::assert_refused::<SimConfig>;
    check("[camera.noise]\nsigma_m = -0.1", "camera.noise.sigma_m");
    check("[camera.noise]\nedge_dropout = 1.5", "camera.noise.edge_dropout");
    check("[camera.noise]\nedge_dropout = 0.5\nedge_jump_m = 0.0", "camera.noise.edge_jump_m");
    check("[camera.noise]\ndropout_beyond_m = 0.05", "camera.noise.dropout_beyond_m");
    check("[camera.noise]\nsigma = 0.1", "unknown field");
    check("[camera.noise]\nmissing_reads = \"near\"", "unknown variant `near`, expected `zero` or `far`");
    assert!(SimConfig::from_toml_str("[camera.noise]\nsigma_m = 0.01\nquantisation_m = 0.001").is_ok());
}
