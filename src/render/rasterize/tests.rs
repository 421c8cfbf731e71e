use super::*;

/// C0 of the reference, for writing colours as DC coefficients by hand.
const C0: f64 = 0.28209479177387814;

/// A small scene built by hand, in the layout `SplatInput` borrows.
#[derive(Default, Clone)]
pub(crate) struct Scene {
    pub(crate) positions: Vec<Vec3>,
    pub(crate) covariances: Vec<Covariance>,
    pub(crate) opacities: Vec<f32>,
    pub(crate) sh_degree: u32,
    pub(crate) sh: Vec<f32>,
    pub(crate) view_rotations: Option<Vec<Mat3>>,
}

impl Scene {
    pub(crate) fn with_degree(sh_degree: u32) -> Self {
        Self { sh_degree, ..Self::default() }
    }

    /// Adds a Gaussian whose DC term alone gives `rgb`; higher coefficients are zero.
    pub(crate) fn push(
        &mut self,
        p: Vec3,
        variance: f32,
        opacity: f32,
        rgb: [f64; 3],
    ) -> &mut Self {
        let k = ((self.sh_degree + 1) * (self.sh_degree + 1)) as usize;
        let mut sh = vec![0.0f32; k * 3];
        for c in 0..3 {
            sh[c] = ((rgb[c] - 0.5) / C0) as f32;
        }
        self.push_sh(p, Covariance::new(variance, 0.0, 0.0, variance, 0.0, variance), opacity, &sh)
    }

    pub(crate) fn push_sh(
        &mut self,
        p: Vec3,
        cov: Covariance,
        opacity: f32,
        sh: &[f32],
    ) -> &mut Self {
        self.positions.push(p);
        self.covariances.push(cov);
        self.opacities.push(opacity);
        self.sh.extend_from_slice(sh);
        self
    }

    pub(crate) fn input(&self) -> SplatInput<'_> {
        SplatInput {
            positions: &self.positions,
            covariances: &self.covariances,
            opacities: &self.opacities,
            sh_degree: self.sh_degree,
            sh: &self.sh,
            view_rotations: self.view_rotations.as_deref(),
            keys: InputKeys::default(),
        }
    }

    /// The same Gaussians in reverse index order.
    fn reversed(&self) -> Self {
        let k = self.sh.len() / self.positions.len().max(1);
        let mut out = self.clone();
        out.positions.reverse();
        out.covariances.reverse();
        out.opacities.reverse();
        if let Some(r) = &mut out.view_rotations {
            r.reverse();
        }
        out.sh = self.sh.chunks(k).rev().flatten().copied().collect();
        out
    }
}

/// A camera at the origin looking along +z (identity extrinsics).
pub(crate) fn camera(width: u32, height: u32, f: f32, cx: f32, cy: f32) -> Camera {
    Camera {
        rotation: Mat3::IDENTITY,
        translation: Vec3::ZERO,
        fx: f,
        fy: f,
        cx,
        cy,
        width,
        height,
    }
}

fn with_background(bg: [f32; 3]) -> RenderOptions {
    RenderOptions { background: Vec3::from_array(bg), ..RenderOptions::default() }
}

fn assert_close(got: f32, want: f64, tol: f64, what: &str) {
    assert!((got as f64 - want).abs() <= tol, "{what}: got {got}, want {want}");
}

/// Checks a pixel against α·c + (1 − α)·bg and alpha α.
fn assert_single(img: &Image, px: (u32, u32), alpha: f64, rgb: [f64; 3], bg: [f32; 3]) {
    let p = img.pixel(px.0, px.1);
    for c in 0..3 {
        let want = alpha * rgb[c] + (1.0 - alpha) * bg[c] as f64;
        assert_close(p[c], want, 1e-5, &format!("pixel {px:?} channel {c}"));
    }
    assert_close(p[3], alpha, 1e-6, &format!("pixel {px:?} alpha"));
}

fn bits(img: &Image) -> Vec<u32> {
    img.rgba.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn isotropic_gaussian_peak_and_falloff() {
    // Centre projects to u = 32.5, v = 24.5: the centre of pixel (32, 24).
    let cam = camera(64, 48, 50.0, 32.5, 24.5);
    let (sigma, z, o) = (0.2f64, 5.0f64, 0.8f64);
    let rgb = [0.9, 0.5, 0.2];
    let bg = [0.1, 0.2, 0.3];
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.0, 0.0, z as f32), (sigma * sigma) as f32, o as f32, rgb);
    let img = rasterize(&s.input(), &cam, &with_background(bg));
    // On the optical axis J = diag(f/z, f/z), so σ'² = (f·σ/z)² + 0.3.
    let var = (50.0 * sigma / z).powi(2) + 0.3;
    for (dx, dy) in [(0i32, 0i32), (1, 0), (-2, 0), (0, 2), (3, 4), (-1, -1), (4, -2)] {
        let alpha = o * (-0.5 * (dx * dx + dy * dy) as f64 / var).exp();
        assert!(alpha >= 1.0 / 255.0);
        assert_single(&img, ((32 + dx) as u32, (24 + dy) as u32), alpha, rgb, bg);
    }
    // The peak is opacity · colour over (1 − opacity) · background.
    assert_single(&img, (32, 24), o, rgb, bg);
    // Far away: the background, untouched.
    assert_eq!(img.pixel(0, 0), [0.1, 0.2, 0.3, 0.0]);
}

#[test]
fn two_gaussians_blend_front_to_back() {
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let bg = [0.2, 0.2, 0.2];
    let (o1, o2) = (0.6f64, 0.7f64);
    let (c1, c2) = ([0.9, 0.1, 0.1], [0.1, 0.1, 0.9]);
    let mut s = Scene::with_degree(0);
    // Index 0 is the back one: the order must come from depth, not from the arrays.
    s.push(Vec3::new(0.0, 0.0, 8.0), 0.04, o2 as f32, c2);
    s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, o1 as f32, c1);
    let img = rasterize(&s.input(), &cam, &with_background(bg));
    let p = img.pixel(16, 16);
    for c in 0..3 {
        let want = o1 * c1[c] + o2 * (1.0 - o1) * c2[c] + (1.0 - o1) * (1.0 - o2) * 0.2;
        assert_close(p[c], want, 1e-6, "front-to-back colour");
    }
    assert_close(p[3], 1.0 - (1.0 - o1) * (1.0 - o2), 1e-6, "alpha = 1 − T");

    // Swapping the index order changes nothing, bit for bit.
    let swapped = rasterize(&s.reversed().input(), &cam, &with_background(bg));
    assert_eq!(bits(&img), bits(&swapped));

    // Moving the blue one to the front changes the weights accordingly.
    s.positions.swap(0, 1);
    let img = rasterize(&s.input(), &cam, &with_background(bg));
    let p = img.pixel(16, 16);
    for c in 0..3 {
        let want = o2 * c2[c] + o1 * (1.0 - o2) * c1[c] + (1.0 - o1) * (1.0 - o2) * 0.2;
        assert_close(p[c], want, 1e-6, "swapped depths");
    }
}

#[test]
fn equal_depths_are_ordered_by_index() {
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let (oa, ob) = (0.5f64, 0.8f64);
    let (ca, cb) = ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.0, 0.0, 5.0), 0.01, oa as f32, ca);
    s.push(Vec3::new(0.0, 0.0, 5.0), 0.02, ob as f32, cb);
    let p = rasterize(&s.input(), &cam, &RenderOptions::default()).pixel(16, 16);
    assert_close(p[0], oa, 1e-6, "index 0 in front");
    assert_close(p[1], ob * (1.0 - oa), 1e-6, "index 1 behind");
    let p = rasterize(&s.reversed().input(), &cam, &RenderOptions::default()).pixel(16, 16);
    assert_close(p[1], ob, 1e-6, "index 0 in front after the swap");
    assert_close(p[0], oa * (1.0 - ob), 1e-6, "index 1 behind after the swap");
}

#[test]
fn alpha_below_one_255th_is_skipped() {
    // f/z = 1, so σ'² = 3.7 + 0.3 = 4 pixels²; pixel 21 is 5 px right of the centre pixel 16.
    let cam = camera(32, 32, 20.0, 16.5, 16.5);
    let var = 4.0f64;
    let edge = (1.0 / 255.0) / (-0.5 * 25.0 / var).exp();
    for (factor, visible) in [(1.0 - 1e-3, false), (1.0 + 1e-3, true)] {
        let o = edge * factor;
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 20.0), 3.7, o as f32, [1.0, 1.0, 1.0]);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        let alpha = o * (-0.5 * 25.0 / var).exp();
        if visible {
            assert_single(&img, (21, 16), alpha, [1.0; 3], [0.0; 3]);
        } else {
            assert_eq!(img.pixel(21, 16), [0.0; 4], "α = {alpha} < 1/255 must be skipped");
        }
        // The centre gets α = opacity either way.
        assert_single(&img, (16, 16), o, [1.0; 3], [0.0; 3]);
    }
    // The same threshold at a Gaussian's centre: α = opacity.
    for (o, visible) in [(0.999 / 255.0, false), (1.001 / 255.0, true)] {
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 20.0), 3.7, o as f32, [1.0, 1.0, 1.0]);
        let p = rasterize(&s.input(), &cam, &RenderOptions::default()).pixel(16, 16);
        assert_eq!(p[3] > 0.0, visible, "opacity {o}");
    }
}

#[test]
fn alpha_is_clamped_to_0_99() {
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let bg = [0.0, 0.0, 1.0];
    for o in [1.0f32, 3.0] {
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, o, [1.0, 0.5, 0.0]);
        let img = rasterize(&s.input(), &cam, &with_background(bg));
        assert_single(&img, (16, 16), 0.99, [1.0, 0.5, 0.0], bg);
    }
}

#[test]
fn pixels_stop_once_transmittance_would_fall_below_1e_4() {
    // Eight Gaussians of opacity 0.8 on the axis: T after k blends is 0.2^k; the sixth would
    // leave 0.2^6 = 6.4e-5 < 1e-4, so only the first five count.
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let bg = [0.0, 0.0, 1.0];
    let mut s = Scene::with_degree(0);
    for k in 0..8 {
        let rgb = if k < 5 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        s.push(Vec3::new(0.0, 0.0, 2.0 + k as f32), 0.01, 0.8, rgb);
    }
    let p = rasterize(&s.input(), &cam, &with_background(bg)).pixel(16, 16);
    let red: f64 = (0..5).map(|k| 0.8 * 0.2f64.powi(k)).sum();
    let t = 0.2f64.powi(5);
    assert_close(p[0], red, 1e-6, "the first five blend");
    assert_eq!(p[1], 0.0, "the sixth and later never blend");
    assert_close(p[2], t, 1e-7, "background weighted by the last T");
    assert_close(p[3], 1.0 - t, 1e-7, "alpha");
}

#[test]
fn pixel_centres_follow_3dgs() {
    // u = 10.5, v = 7.5 is the centre of pixel (10, 7): the image is symmetric around it.
    let cam = camera(24, 16, 40.0, 10.5, 7.5);
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.0, 0.0, 4.0), 0.01, 0.7, [1.0, 1.0, 1.0]);
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    assert_single(&img, (10, 7), 0.7, [1.0; 3], [0.0; 3]);
    for k in 1..4 {
        assert_eq!(img.pixel(10 + k, 7), img.pixel(10 - k, 7));
        assert_eq!(img.pixel(10, 7 + k), img.pixel(10, 7 - k));
        assert!(img.pixel(10 + k, 7)[3] < img.pixel(10, 7)[3]);
    }
    // u = 10.0 lies between pixels 9 and 10, each half a pixel away.
    let cam = camera(24, 16, 40.0, 10.0, 7.5);
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    for k in 0..3 {
        assert_eq!(img.pixel(10 + k, 7), img.pixel(9 - k, 7));
    }
    // σ'² = (40·0.1/4)² + 0.3 = 1.3.
    let alpha = 0.7 * (-0.5 * 0.25 / 1.3f64).exp();
    assert_single(&img, (9, 7), alpha, [1.0; 3], [0.0; 3]);
    assert_single(&img, (10, 7), alpha, [1.0; 3], [0.0; 3]);
}

/// Degree-1 SH with the x coefficient (−C1·x) on red and the z coefficient (+C1·z) on green.
fn degree1_scene(p: Vec3) -> Scene {
    let mut sh = vec![0.0f32; 12];
    // C0·dc = 0.3 on every channel, so the base colour is 0.8.
    for c in sh.iter_mut().take(3) {
        *c = (0.3 / C0) as f32;
    }
    sh[3 * 3] = 1.0;
    sh[2 * 3 + 1] = 1.0;
    let mut s = Scene::with_degree(1);
    s.push_sh(p, Covariance::new(0.01, 0.0, 0.0, 0.01, 0.0, 0.01), 0.5, &sh);
    s
}

#[test]
fn sh_colour_uses_the_direction_from_the_camera() {
    let c1 = 0.4886025119029199f64;
    // Camera at the origin, Gaussian at (1, 0, 4): d = (1, 0, 4)/√17, projected to pixel 30.
    let cam = camera(40, 32, 40.0, 20.5, 16.5);
    let s = degree1_scene(Vec3::new(1.0, 0.0, 4.0));
    let n = 17f64.sqrt();
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    let want = [0.8 - c1 / n, 0.8 + c1 * 4.0 / n, 0.8];
    assert_single(&img, (30, 16), 0.5, want, [0.0; 3]);
    // Capped at degree 0 only the DC term is left.
    let opts = RenderOptions { max_sh_degree: Some(0), ..RenderOptions::default() };
    let img = rasterize(&s.input(), &cam, &opts);
    assert_single(&img, (30, 16), 0.5, [0.8; 3], [0.0; 3]);
}

#[test]
fn view_rotation_rotates_the_sh_direction() {
    let c1 = 0.4886025119029199f64;
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let mut s = degree1_scene(Vec3::new(0.0, 0.0, 4.0));
    // d = +z: no x component, full z component.
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    assert_single(&img, (16, 16), 0.5, [0.8, 0.8 + c1, 0.8], [0.0; 3]);
    // R = rotation about y by −90° maps x to z, so d' = Rᵀ·(0, 0, 1) = (1, 0, 0): −C1 on red.
    s.view_rotations = Some(vec![Mat3::from_rotation_y(-std::f32::consts::FRAC_PI_2)]);
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    assert_single(&img, (16, 16), 0.5, [0.8 - c1, 0.8, 0.8], [0.0; 3]);
    // +90° gives d' = (−1, 0, 0): +C1 on red.
    s.view_rotations = Some(vec![Mat3::from_rotation_y(std::f32::consts::FRAC_PI_2)]);
    let img = rasterize(&s.input(), &cam, &RenderOptions::default());
    assert_single(&img, (16, 16), 0.5, [0.8 + c1, 0.8, 0.8], [0.0; 3]);
}

#[test]
fn near_plane_culls() {
    let cam = camera(32, 32, 40.0, 16.5, 16.5);
    let shown = |z: f32, near: f32| {
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new(0.0, 0.0, z), 0.0001, 0.9, [1.0; 3]);
        let opts = RenderOptions { near_plane: near, ..RenderOptions::default() };
        let (img, stats) = rasterize_with_stats(&s.input(), &cam, &opts);
        assert_eq!(stats.visible > 0, img.rgba.iter().any(|&v| v > 0.0));
        stats.visible
    };
    assert_eq!(RenderOptions::default().near_plane, 0.2);
    assert_eq!(shown(0.19, 0.2), 0);
    assert_eq!(shown(0.2, 0.2), 0, "depth equal to the near plane is culled");
    assert_eq!(shown(0.21, 0.2), 1);
    assert_eq!(shown(0.19, 0.01), 1);
    assert_eq!(shown(-1.0, 0.01), 0);
}

#[test]
fn background_and_alpha_of_empty_images() {
    let bg = [0.25, 0.5, 0.75];
    let s = Scene::with_degree(0);
    let img = rasterize(&s.input(), &camera(20, 10, 10.0, 10.0, 5.0), &with_background(bg));
    assert_eq!((img.width, img.height, img.rgba.len()), (20, 10, 800));
    assert!(img.rgba.chunks(4).all(|p| p == [0.25, 0.5, 0.75, 0.0]));
    for (w, h) in [(0, 10), (10, 0), (0, 0), (1, 1), (17, 33)] {
        let img = rasterize(&s.input(), &camera(w, h, 10.0, 0.5, 0.5), &with_background(bg));
        assert_eq!(img.rgba.len(), (w * h * 4) as usize);
    }
}

#[test]
fn only_tiles_inside_the_3_sigma_square_are_touched() {
    // σ'² = 99.7 + 0.3 = 100; λ_max = 100 + √0.1 gives radius ceil(3·√λ) = 31. The centre sits
    // at pixel 64, so the rectangle starts at tile (64 − 31)/16 → 2, i.e. pixel 32.
    let cam = camera(96, 16, 20.0, 64.5, 8.5);
    let mut s = Scene::with_degree(0);
    s.push(Vec3::new(0.0, 0.0, 20.0), 99.7, 0.99, [1.0; 3]);
    let (img, stats) = rasterize_with_stats(&s.input(), &cam, &RenderOptions::default());
    let radius = (3.0 * (100.0 + 0.1f64.sqrt()).sqrt()).ceil();
    assert_eq!(radius, 31.0);
    let alpha = |d: f64| 0.99 * (-0.5 * d * d / 100.0).exp();
    // Pixel 31 would get α ≥ 1/255 but its tile is outside the rectangle.
    assert!(alpha(33.0) >= 1.0 / 255.0);
    assert_eq!(img.pixel(31, 8), [0.0; 4]);
    assert_single(&img, (32, 8), alpha(32.0), [1.0; 3], [0.0; 3]);
    assert_single(&img, (95, 8), alpha(31.0), [1.0; 3], [0.0; 3]);
    // Tiles 2..6 across, one row.
    assert_eq!(
        stats,
        RenderStats { gaussians: 1, visible: 1, non_finite: 0, tile_gaussian_pairs: 4 }
    );
}

#[test]
fn jacobian_uses_the_clamped_mean() {
    // 64×64, f = 32: tan_fovx = 1. Gaussians at x/z = ±2, outside the clamp range, whose
    // tails reach into the image; σ'² along x comes from the clamped x/z.
    let (f, z, o) = (32.0f64, 4.0f64, 0.9f64);
    for (cx, ratio, var) in [(32.0f64, 2.0f64, 0.9f64), (48.0, -2.0, 0.9), (48.0, 2.0, 2.5)] {
        let cam = camera(64, 64, f as f32, cx as f32, 32.0);
        let mut s = Scene::with_degree(0);
        s.push(Vec3::new((ratio * z) as f32, 0.0, z as f32), var as f32, o as f32, [1.0; 3]);
        let img = rasterize(&s.input(), &cam, &RenderOptions::default());
        // gsplat limits: (W − cx)/f + 0.3·tan_fovx on the right, cx/f + 0.3·tan_fovx on the left.
        let lim_pos = (64.0 - cx) / f + 0.3;
        let lim_neg = cx / f + 0.3;
        let clamped = ratio.max(-lim_neg).min(lim_pos);
        assert!(clamped != ratio);
        // J = [f/z, 0, −f·x/z²; 0, f/z, 0] with x/z clamped; Σ = var·I.
        let var_x = var * (f / z).powi(2) * (1.0 + clamped * clamped) + 0.3;
        let var_y = var * (f / z).powi(2) + 0.3;
        // The unclamped mean gives the centre: u − 0.5 = f·x/z + cx − 0.5.
        let (gx, gy) = (f * ratio + cx - 0.5, 31.5);
        let px = if ratio > 0.0 { [63u32, 60] } else { [0, 3] };
        let mut seen = 0;
        for x in px {
            for y in [31u32, 34] {
                let (dx, dy) = (gx - x as f64, gy - y as f64);
                let alpha = o * (-0.5 * (dx * dx / var_x + dy * dy / var_y)).exp();
                if alpha >= 1.1 / 255.0 {
                    assert_single(&img, (x, y), alpha, [1.0; 3], [0.0; 3]);
                    seen += 1;
                }
            }
        }
        assert!(seen >= 2, "case cx {cx} ratio {ratio} checks too few pixels");
    }
}

/// A splitmix64 generator for reproducible random scenes.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next()
    }
    fn rotation(&mut self) -> Mat3 {
        let q = glam::Quat::from_xyzw(
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
            self.range(-1.0, 1.0),
        );
        Mat3::from_quat(q.normalize())
    }
}

/// Gaussians of many sizes, needles and large blobs included, SH degree 3 and view rotations.
pub(crate) fn random_scene(n: usize, seed: u64) -> Scene {
    let mut rng = Rng(seed);
    let mut s = Scene::with_degree(3);
    let mut rotations = Vec::new();
    for i in 0..n {
        let p = Vec3::new(rng.range(-1.5, 1.5), rng.range(-1.2, 1.2), rng.range(-1.5, 1.5));
        let scale = match i % 10 {
            0 => Vec3::new(rng.range(0.2, 3.0), 0.002, 0.003),
            1 => Vec3::splat(rng.range(0.2, 0.6)),
            _ => Vec3::new(rng.range(0.005, 0.08), rng.range(0.005, 0.08), rng.range(0.005, 0.08)),
        };
        let cov = Covariance::from_scale_rotation(scale, rng.rotation());
        let sh: Vec<f32> = (0..48)
            .map(|k| if k < 3 { rng.range(-1.5, 1.5) } else { rng.range(-0.4, 0.4) })
            .collect();
        s.push_sh(p, cov, rng.next(), &sh);
        rotations.push(rng.rotation());
    }
    s.view_rotations = Some(rotations);
    s
}

pub(crate) fn random_camera() -> Camera {
    Camera::look_at(Vec3::new(0.4, -0.3, -4.0), Vec3::ZERO, Vec3::Y, 55.0, 150, 100)
}

#[test]
fn output_is_bitwise_independent_of_thread_count() {
    let s = random_scene(3000, 7);
    let cam = random_camera();
    let opts = with_background([0.1, 0.2, 0.3]);
    let render = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| rasterize_with_stats(&s.input(), &cam, &opts))
    };
    let (one, stats) = render(1);
    assert!(stats.visible > 1000 && stats.tile_gaussian_pairs > stats.visible, "{stats:?}");
    for threads in [2, 3] {
        let (img, st) = render(threads);
        assert_eq!(bits(&one), bits(&img), "{threads} threads");
        assert_eq!(stats, st);
    }
}

/// 3DGS `renderCUDA` written per pixel over every splat, without tiles lists or reach boxes.
fn naive_render(splats: &Projected, grid: &TileGrid, bg: Vec3) -> (Image, usize) {
    let mut order: Vec<usize> = (0..splats.splats.len()).collect();
    order.sort_by(|&i, &j| splats.depths[i].total_cmp(&splats.depths[j]).then(i.cmp(&j)));
    let mut img = Image::new(grid.width, grid.height);
    let mut stopped = 0;
    for py in 0..grid.height {
        for px in 0..grid.width {
            let (tx, ty) = (px / TILE_SIZE, py / TILE_SIZE);
            let (mut t, mut c) = (1.0f32, [0.0f32; 3]);
            for &i in &order {
                let r = splats.rects[i];
                if !(r[0] <= tx && tx < r[2] && r[1] <= ty && ty < r[3]) {
                    continue;
                }
                let g = &splats.splats[i];
                let (dx, dy) = (g.x - px as f32, g.y - py as f32);
                let power =
                    -0.5 * (g.conic_a * dx * dx + g.conic_c * dy * dy) - g.conic_b * dx * dy;
                if power > 0.0 {
                    continue;
                }
                let alpha = (g.opacity * power.exp()).min(0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                let test_t = t * (1.0 - alpha);
                if test_t < 0.0001 {
                    stopped += 1;
                    break;
                }
                for (c, rgb) in c.iter_mut().zip(g.rgb) {
                    *c += rgb * alpha * t;
                }
                t = test_t;
            }
            let o = (py as usize * grid.width as usize + px as usize) * 4;
            for (k, c) in c.iter().enumerate() {
                img.rgba[o + k] = c + t * bg[k];
            }
            img.rgba[o + 3] = 1.0 - t;
        }
    }
    (img, stopped)
}

#[test]
fn tiled_renderer_equals_the_per_pixel_loop() {
    let s = random_scene(2000, 11);
    let cam = random_camera();
    let opts = with_background([0.3, 0.0, 0.6]);
    let grid = TileGrid::new(cam.width, cam.height);
    let splats = project_input(&s.input(), &cam, &opts, &grid);
    // Make sure the reach boxes are exercised both ways.
    assert!(splats.splats.iter().any(|g| g.reach_x.is_infinite()));
    assert!(splats.splats.iter().any(|g| g.reach_x < 8.0));
    let (want, stopped) = naive_render(&splats, &grid, opts.background);
    let got = rasterize(&s.input(), &cam, &opts);
    assert_eq!(bits(&want), bits(&got));
    // Some pixels saturate, so the early stop is exercised too.
    assert!(stopped > 100, "{stopped}");
}

#[test]
fn non_finite_gaussians_are_culled() {
    let cam = camera(48, 32, 40.0, 24.5, 16.5);
    let bg = [0.1, 0.1, 0.1];
    let mut good = Scene::with_degree(1);
    let sh_good = [0.5f32, 0.2, -0.1, 0.1, 0.0, 0.3, 0.0, 0.1, 0.0, -0.2, 0.0, 0.1];
    let cov = Covariance::new(0.02, 0.005, 0.0, 0.03, 0.0, 0.02);
    let at = |x: f32| Vec3::new(x, 0.1, 4.0);
    for x in [-1.0f32, 0.0, 1.0] {
        good.push_sh(at(x), cov, 0.8, &sh_good);
    }
    good.view_rotations = Some(vec![Mat3::IDENTITY; 3]);

    let mut bad = good.clone();
    let mut rot = good.view_rotations.clone().unwrap();
    let mut add = |s: &mut Scene, p: Vec3, c: Covariance, o: f32, sh: &[f32], r: Mat3| {
        s.push_sh(p, c, o, sh);
        rot.push(r);
    };
    let (nan, inf) = (f32::NAN, f32::INFINITY);
    let mut sh_nan = sh_good;
    sh_nan[4] = nan;
    let mut sh_inf = sh_good;
    sh_inf[0] = inf;
    let id = Mat3::IDENTITY;
    add(&mut bad, Vec3::new(nan, 0.0, 4.0), cov, 0.8, &sh_good, id);
    add(&mut bad, Vec3::new(0.0, 0.0, inf), cov, 0.8, &sh_good, id);
    add(&mut bad, Vec3::new(0.0, 0.0, nan), cov, 0.8, &sh_good, id);
    add(&mut bad, at(0.2), Covariance::new(nan, 0.0, 0.0, 0.02, 0.0, 0.02), 0.8, &sh_good, id);
    add(&mut bad, at(0.2), Covariance::new(0.02, inf, 0.0, 0.02, 0.0, 0.02), 0.8, &sh_good, id);
    add(&mut bad, at(0.2), cov, nan, &sh_good, id);
    add(&mut bad, at(0.2), cov, inf, &sh_good, id);
    add(&mut bad, at(0.2), cov, 0.8, &sh_nan, id);
    add(&mut bad, at(0.2), cov, 0.8, &sh_inf, id);
    add(&mut bad, at(0.2), cov, 0.8, &sh_good, Mat3::from_diagonal(Vec3::new(nan, 1.0, 1.0)));
    bad.view_rotations = Some(rot);
    // Interleave the bad ones between the good ones.
    let bad = bad.reversed();

    let opts = with_background(bg);
    let want = rasterize(&good.input(), &cam, &opts);
    let (got, stats) = rasterize_with_stats(&bad.input(), &cam, &opts);
    assert_eq!(bits(&want), bits(&got));
    assert_eq!(stats.non_finite, 10);
    assert_eq!(stats.visible, 3);
    assert!(got.rgba.iter().all(|v| v.is_finite()));

    // Extreme but finite values render without panicking and stay finite.
    let mut wild = good.clone();
    let big = 1e30f32;
    wild.push_sh(Vec3::new(big, -big, big), cov, 0.8, &sh_good);
    wild.push_sh(Vec3::new(0.0, 0.0, big), cov, 0.8, &sh_good);
    wild.push_sh(at(0.0), Covariance::isotropic(1e18), 0.9, &sh_good);
    wild.push_sh(at(0.0), Covariance::new(1e30, 1e30, 0.0, 1e30, 0.0, 1e-30), 0.9, &sh_good);
    wild.push_sh(at(0.0), Covariance::isotropic(-5.0), 0.9, &sh_good);
    wild.push_sh(at(0.0), cov, 1e30, &[1e30; 12]);
    wild.view_rotations = Some(vec![Mat3::IDENTITY; wild.positions.len()]);
    let img = rasterize(&wild.input(), &cam, &opts);
    assert!(img.rgba.iter().all(|v| v.is_finite()));
}

#[test]
fn check_reports_mismatched_lengths() {
    let mut s = Scene::with_degree(1);
    s.push(Vec3::Z, 0.01, 0.5, [0.5; 3]).push(Vec3::Z, 0.01, 0.5, [0.5; 3]);
    assert_eq!(s.input().check(), Ok(()));
    assert_eq!(s.input().len(), 2);
    let length = |slice, got, want| SplatInputError::Length { slice, got, want, positions: 2 };
    let mut short = s.clone();
    short.opacities.pop();
    assert_eq!(short.input().check(), Err(length("opacities", 1, 2)));
    assert_eq!(short.input().len(), 1);
    let mut short = s.clone();
    short.sh.truncate(20);
    let err = short.input().check().unwrap_err();
    assert_eq!(err, length("sh", 20, 24));
    assert_eq!(err.to_string(), "`sh` holds 20 values, but the 2 positions need 24");
    assert_eq!(short.input().len(), 1);
    let mut short = s.clone();
    short.covariances.pop();
    assert_eq!(short.input().check(), Err(length("covariances", 1, 2)));
    let mut short = s.clone();
    short.view_rotations = Some(vec![Mat3::IDENTITY]);
    assert_eq!(short.input().check(), Err(length("view_rotations", 1, 2)));
    assert_eq!(short.input().len(), 1);
    let mut deg = s.clone();
    deg.sh_degree = 4;
    assert_eq!(deg.input().check(), Err(SplatInputError::ShDegree(4)));
    deg.sh_degree = u32::MAX;
    let err = deg.input().check().unwrap_err();
    assert_eq!(err, SplatInputError::ShDegree(u32::MAX));
    assert!(err.to_string().starts_with("the SH degree is 4294967295, but"), "{err}");
    assert_eq!(deg.input().len(), 0);
}

#[test]
fn antialiased_opacity_is_compensated_for_the_dilation() {
    // An isotropic Gaussian of world variance v at depth z on the axis has the undilated screen
    // covariance s·I, s = (f / z)² v, so with the compensation its centre's α is o·s / (s + d)
    // for the dilation d (√ of the determinants' ratio), and o without; a pixel one to the side
    // has α · exp(−½ / (s + d)).
    let cam = camera(33, 33, 40.0, 16.5, 16.5);
    for dilation in [DILATION, 0.043, 2.0] {
        let plain = RenderOptions {
            filter: ScreenFilter { dilation, antialiased: false },
            ..RenderOptions::default()
        };
        let aa = RenderOptions { filter: ScreenFilter { dilation, antialiased: true }, ..plain };
        for v in [1e-4f32, 4e-4, 1e-2, 1.0] {
            let mut s = Scene::with_degree(0);
            s.push(Vec3::new(0.0, 0.0, 2.0), v, 0.8, [1.0, 1.0, 1.0]);
            let image = rasterize(&s.input(), &cam, &plain);
            let (centre, side) = (image.pixel(16, 16)[3], image.pixel(17, 16)[3]);
            let compensated = rasterize(&s.input(), &cam, &aa).pixel(16, 16)[3];
            let sp = (40.0f32 / 2.0).powi(2) * v;
            let want = 0.8 * sp / (sp + dilation);
            let spread = (-0.5 / (sp + dilation)).exp();
            assert!((centre - 0.8).abs() < 1e-6, "{dilation} {v}: {centre}");
            if 0.8 * spread > 2.0 / 255.0 {
                let want_side = 0.8 * spread;
                assert!((side - want_side).abs() < 1e-4, "{dilation} {v}: {side}, {want_side}");
            }
            assert!((compensated - want).abs() < 1e-5, "{dilation} {v}: {compensated}, {want}");
        }
    }
}
