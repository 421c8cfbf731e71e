//! A checkered ground: flat static Gaussians tiling a horizontal rectangle of simulation space in
//! two colours, so a simulated object has a visible floor to land on.
//!
//! The ground is laid out in simulation space (z up), where the floor is a plane of constant z,
//! and handed out in the scene's world frame through the simulation's transform, so it can be
//! rendered beside the scene's own Gaussians. It depends on nothing but its parameters and the
//! transform: the same job gives the same ground, bit for bit, whichever stage or machine draws it.

use glam::{Mat3, Quat, Vec3};

use crate::scene::prepare::SimTransform;
use crate::scene::splat::SH_C0;
use crate::scene::{GaussianScene, logit, sh_coeffs_for_degree};

/// Standard deviation of a Gaussian in the plane, in units of the spacing between centres: wide
/// enough that neighbours overlap into a closed, even surface, narrow enough to keep tile edges
/// within about one spacing.
const IN_PLANE_SIGMA: f32 = 0.7;
/// Standard deviation across the plane, in units of the spacing: a flat disc that still has a
/// well-conditioned covariance.
const NORMAL_SIGMA: f32 = 0.05;
/// Opacity of each Gaussian. With the overlap above, less than 3% of the background shows
/// through anywhere on the ground.
const OPACITY: f32 = 0.98;

/// A checkerboard on the plane z = `height` of simulation space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckerGround {
    /// The two tile colours, RGB in [0, 1]; the tile with its corner at the middle of `extent`
    /// on its +x, +y side takes the first.
    pub colors: [Vec3; 2],
    /// Side of a square tile, simulation units (> 0).
    pub tile_size: f32,
    /// `[xmin, xmax, ymin, ymax]` in simulation units, each min below its max.
    pub extent: [f32; 4],
    /// Simulation z of the plane.
    pub height: f32,
    /// Gaussians along each side of a tile (≥ 1).
    pub splats_per_tile: u32,
}

impl CheckerGround {
    /// Distance between neighbouring centres.
    pub fn spacing(&self) -> f32 {
        self.tile_size / self.splats_per_tile.max(1) as f32
    }

    /// The middle of `extent`, where four tiles meet.
    fn middle(&self) -> [f32; 2] {
        let [x0, x1, y0, y1] = self.extent;
        [0.5 * (x0 + x1), 0.5 * (y0 + y1)]
    }

    /// The indices i whose centre `mid + (i + ½)·spacing` lies in [lo, hi], as a range.
    fn axis(&self, lo: f32, hi: f32, mid: f32) -> (i64, i64) {
        let h = self.spacing();
        let first = ((lo - mid) / h - 0.5).ceil() as i64;
        let last = ((hi - mid) / h - 0.5).floor() as i64;
        (first, last.max(first - 1))
    }

    /// The centre indices along x and along y.
    fn axes(&self) -> [(i64, i64); 2] {
        let [x0, x1, y0, y1] = self.extent;
        let [mx, my] = self.middle();
        [self.axis(x0, x1, mx), self.axis(y0, y1, my)]
    }

    /// Number of Gaussians the ground has.
    pub fn count(&self) -> usize {
        let [(a, b), (c, d)] = self.axes();
        ((b - a + 1) * (d - c + 1)) as usize
    }

    /// Which colour (0 or 1) the ground has at a simulation-space point of its plane.
    pub fn color_index_at(&self, x: f32, y: f32) -> usize {
        let [mx, my] = self.middle();
        let tx = ((x - mx) / self.tile_size).floor() as i64;
        let ty = ((y - my) / self.tile_size).floor() as i64;
        (tx + ty).rem_euclid(2) as usize
    }

    /// The ground as scene Gaussians in the world frame of `to_world` (the simulation's
    /// world ↔ simulation transform), with `sh_degree` so it can join the scene's arrays: only
    /// the DC term is set, so its colour does not change with the view. Centres lie on a grid of
    /// pitch [`Self::spacing`] whose cells never straddle a tile edge, so each Gaussian takes
    /// exactly its tile's colour; rows run along x, then y.
    pub fn gaussians(&self, to_world: &SimTransform, sh_degree: u32) -> GaussianScene {
        let h = self.spacing();
        let [mx, my] = self.middle();
        let [(i0, i1), (j0, j1)] = self.axes();
        let n = self.count();
        let k = sh_coeffs_for_degree(sh_degree) * 3;
        let spt = self.splats_per_tile.max(1) as i64;
        // The disc's axes are the simulation's x, y (in the plane) and z (its normal); in world
        // space they are Qᵀ's columns. A reflection in Q would make that no rotation, and flipping
        // the normal axis changes nothing of a covariance, so it is flipped then.
        let mut axes = to_world.rotation.transpose();
        if axes.determinant() < 0.0 {
            axes = Mat3::from_cols(axes.x_axis, axes.y_axis, -axes.z_axis);
        }
        let q = Quat::from_mat3(&axes).normalize();
        let rotation = [q.w, q.x, q.y, q.z];
        let sigma = Vec3::new(IN_PLANE_SIGMA * h, IN_PLANE_SIGMA * h, NORMAL_SIGMA * h);
        let log_scale = Vec3::new(
            to_world.length_to_world(sigma.x).ln(),
            to_world.length_to_world(sigma.y).ln(),
            to_world.length_to_world(sigma.z).ln(),
        );
        let dc = self.colors.map(|c| (c - Vec3::splat(0.5)) / SH_C0);
        let mut scene = GaussianScene {
            positions: Vec::with_capacity(n),
            normals: None,
            sh_degree,
            sh: Vec::with_capacity(n * k),
            opacity_logits: vec![logit(OPACITY); n],
            log_scales: vec![log_scale; n],
            rotations: vec![rotation; n],
        };
        for j in j0..=j1 {
            for i in i0..=i1 {
                let x = mx + (i as f32 + 0.5) * h;
                let y = my + (j as f32 + 0.5) * h;
                scene.positions.push(to_world.point_to_world(Vec3::new(x, y, self.height)));
                // The tile of a centre follows from its indices, so rounding never puts a
                // Gaussian in its neighbour's colour.
                let parity = (i.div_euclid(spt) + j.div_euclid(spt)).rem_euclid(2) as usize;
                scene.sh.extend_from_slice(&dc[parity].to_array());
                scene.sh.resize(scene.sh.len() + k - 3, 0.0);
            }
        }
        scene
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn board() -> CheckerGround {
        CheckerGround {
            colors: [Vec3::new(0.9, 0.8, 0.7), Vec3::new(0.1, 0.2, 0.3)],
            tile_size: 0.25,
            extent: [0.0, 2.0, 0.5, 1.5],
            height: 0.125,
            splats_per_tile: 4,
        }
    }

    /// A transform with every part nontrivial: a rotation about a tilted axis, a scale and a
    /// translation.
    fn transform() -> SimTransform {
        SimTransform {
            rotation: Mat3::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 1.1),
            scale: 0.37,
            translation: Vec3::new(1.0, 0.9, 0.4),
        }
    }

    fn color(scene: &GaussianScene, i: usize) -> Vec3 {
        Vec3::from_slice(&scene.sh_of(i)[..3]) * SH_C0 + Vec3::splat(0.5)
    }

    #[test]
    fn the_ground_lies_flat_on_its_plane_in_simulation_space() {
        let g = board();
        let t = transform();
        let scene = g.gaussians(&t, 2);
        scene.check_lengths().unwrap();
        // 8 spacings across x and 4 across y per metre-long tile row: 32 × 16 centres.
        assert_eq!((scene.len(), g.count()), (32 * 16, 32 * 16));
        for i in 0..scene.len() {
            let p = t.point_to_sim(scene.positions[i]);
            assert!((p.z - g.height).abs() < 1e-5, "{p}");
            assert!(p.x > 0.0 && p.x < 2.0 && p.y > 0.5 && p.y < 1.5, "{p}");
            // In simulation space the covariance is flat across z and round in the plane.
            let a = t.covariance_to_sim(&scene.covariance(i)).to_mat3();
            let h = g.spacing();
            assert!((a.z_axis.z.sqrt() - NORMAL_SIGMA * h).abs() < 1e-5 * h.max(1.0), "{a}");
            assert!((a.x_axis.x.sqrt() - IN_PLANE_SIGMA * h).abs() < 1e-4, "{a}");
            assert!((a.y_axis.y.sqrt() - IN_PLANE_SIGMA * h).abs() < 1e-4, "{a}");
            assert!(a.x_axis.y.abs() < 1e-6 && a.x_axis.z.abs() < 1e-6 && a.y_axis.z.abs() < 1e-6);
        }
        // Centres sit half a spacing inside the covered rectangle.
        let sim: Vec<Vec3> = scene.positions.iter().map(|&p| t.point_to_sim(p)).collect();
        let min_x = sim.iter().map(|p| p.x).fold(f32::INFINITY, f32::min);
        let max_y = sim.iter().map(|p| p.y).fold(f32::NEG_INFINITY, f32::max);
        assert!(
            (min_x - g.spacing() / 2.0).abs() < 1e-5
                && (max_y - 1.5 + g.spacing() / 2.0).abs() < 1e-5
        );
    }

    #[test]
    fn colours_alternate_by_tile() {
        let g = board();
        let t = transform();
        let scene = g.gaussians(&t, 0);
        let mut seen = [0usize; 2];
        for i in 0..scene.len() {
            let p = t.point_to_sim(scene.positions[i]);
            let c = g.color_index_at(p.x, p.y);
            seen[c] += 1;
            assert!((color(&scene, i) - g.colors[c]).abs().max_element() < 1e-5, "{p}");
        }
        assert_eq!(seen, [scene.len() / 2; 2]);
        // The tile at the middle's +x, +y side takes the first colour; its neighbours the second.
        assert_eq!(g.color_index_at(1.01, 1.01), 0);
        assert_eq!(g.color_index_at(0.99, 1.01), 1);
        assert_eq!(g.color_index_at(1.01, 0.99), 1);
        assert_eq!(g.color_index_at(0.99, 0.99), 0);
        assert_eq!(g.color_index_at(1.26, 1.01), 1);
    }

    #[test]
    fn higher_sh_coefficients_are_zero_and_a_reflection_still_gives_the_covariance() {
        let g = board();
        let mut t = transform();
        // A reflected frame: Q with determinant −1.
        t.rotation *= Mat3::from_diagonal(Vec3::new(1.0, -1.0, 1.0));
        let scene = g.gaussians(&t, 3);
        assert!(scene.sh_of(5)[3..].iter().all(|&c| c == 0.0));
        let a = t.covariance_to_sim(&scene.covariance(5)).to_mat3();
        let h = g.spacing();
        assert!((a.z_axis.z.sqrt() - NORMAL_SIGMA * h).abs() < 1e-5, "{a}");
        assert!((a.x_axis.x.sqrt() - IN_PLANE_SIGMA * h).abs() < 1e-4, "{a}");
    }

    #[test]
    fn seen_from_above_the_board_is_opaque_in_its_tiles_colours() {
        use crate::render::{Camera, RenderOptions, SceneSplats, rasterize};
        let g = CheckerGround {
            colors: [Vec3::new(0.9, 0.8, 0.7), Vec3::new(0.1, 0.2, 0.3)],
            tile_size: 0.25,
            extent: [0.0, 2.0, 0.0, 2.0],
            height: 0.125,
            splats_per_tile: 8,
        };
        let scene = g.gaussians(&SimTransform::IDENTITY, 1);
        // Straight down on the middle of the board; the view stays inside it.
        let target = Vec3::new(1.0, 1.0, g.height);
        let camera = Camera::look_at(target + 2.5 * Vec3::Z, target, Vec3::Y, 30.0, 64, 64);
        let options = RenderOptions { background: Vec3::ZERO, ..RenderOptions::default() };
        let image = rasterize(&SceneSplats::new(&scene).input(), &camera, &options);
        let min_alpha = image.rgba.chunks_exact(4).map(|p| p[3]).fold(1.0, f32::min);
        assert!(min_alpha > 0.97, "{min_alpha}");
        // The middle of a tile shows that tile's colour (over the black background).
        for (x, y) in [(1.125, 1.125), (0.875, 1.125), (1.375, 1.125), (0.875, 0.875)] {
            let p = camera.to_camera(Vec3::new(x, y, g.height));
            let u = (camera.fx * p.x / p.z + camera.cx) as u32;
            let v = (camera.fy * p.y / p.z + camera.cy) as u32;
            let [r, gr, b, _] = image.pixel(u, v);
            let want = g.colors[g.color_index_at(x, y)];
            assert!((Vec3::new(r, gr, b) - want).abs().max_element() < 0.03, "({x}, {y})");
        }
    }

    #[test]
    fn a_rectangle_narrower_than_a_spacing_holds_no_gaussian() {
        let mut g = board();
        g.extent = [1.001, 1.002, 0.0, 1.0];
        assert_eq!(g.count(), 0);
        assert!(g.gaussians(&SimTransform::IDENTITY, 0).is_empty());
    }
}
