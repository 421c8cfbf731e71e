//! Stage 1, `project`: one Gaussian in, one 2D splat out, or the reason it was culled.
//!
//! This is 3DGS `preprocessCUDA`: near culling, the EWA 2D covariance with the clamped Jacobian
//! and the low-pass dilation, conic, 3σ radius, tile rectangle and colour from SH. Each Gaussian
//! is independent of every other, so it maps onto one GPU thread per Gaussian. Rendering and
//! training both go through [`Projector::project`], and the training backward pass re-derives
//! the intermediate values with [`ViewProjection::ewa`], so the two rasterisers cannot drift
//! apart.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::bin::TileGrid;
use super::{ALPHA_MIN, Limits, ScreenFilter};
use crate::render::{Camera, sh};
use crate::scene::{Covariance, MAX_SH_DEGREE};

/// A projected Gaussian: everything the blending loops read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Splat {
    /// 3DGS `point_image`: the projected centre minus half a pixel, so pixel (px, py) is at offset
    /// (x − px, y − py) from it (`ndc2Pix`).
    pub(crate) x: f32,
    pub(crate) y: f32,
    /// Inverse of the dilated 2D covariance, [a b; b c].
    pub(crate) conic_a: f32,
    pub(crate) conic_b: f32,
    pub(crate) conic_c: f32,
    pub(crate) opacity: f32,
    pub(crate) rgb: [f32; 3],
    /// exp is only evaluated where power ≥ this; below it α < 1/255 for sure.
    pub(crate) power_min: f32,
    /// Half extents in pixels of a box outside which α < 1/255 for sure (infinite: whole tile).
    pub(crate) reach_x: f32,
    pub(crate) reach_y: f32,
}

/// What projection reads of one Gaussian, in the world frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Gaussian3d<'a> {
    pub(crate) position: Vec3,
    /// World covariance, after any deformation (paper Eq. 8).
    pub(crate) covariance: Covariance,
    /// Activated opacity.
    pub(crate) opacity: f32,
    /// SH coefficients, layout of [`crate::scene::GaussianScene::sh`].
    pub(crate) sh: &'a [f32],
    /// Optional rotation R; the SH are evaluated at d' = Rᵀ d (paper Eq. 9).
    pub(crate) view_rotation: Option<&'a Mat3>,
}

/// One Gaussian's result of stage 1.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projection {
    pub(crate) splat: Splat,
    /// View-space depth, the sort key within a tile.
    pub(crate) depth: f32,
    /// Tile rectangle [x0, y0, x1, y1), exclusive upper bounds (3DGS `getRect`).
    pub(crate) rect: [u32; 4],
    /// Screen radius in pixels, ceil(3·√λ_max) (3DGS `radii`).
    pub(crate) radius: f32,
}

/// Why a Gaussian was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Cull {
    /// Outside the view or negligible: a normal outcome.
    Invisible,
    /// A NaN or infinity in its data.
    NonFinite,
}

/// The visible splats of one view in input order, with what binning needs of each.
pub(crate) struct Projected {
    pub(crate) splats: Vec<Splat>,
    pub(crate) depths: Vec<f32>,
    pub(crate) rects: Vec<[u32; 4]>,
    /// Gaussians culled because a NaN or an infinity was in their data or their colour.
    pub(crate) non_finite: usize,
}

/// A camera's constants of the EWA projection.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ViewProjection {
    pub(crate) rotation: Mat3,
    pub(crate) translation: Vec3,
    pub(crate) position: Vec3,
    pub(crate) fx: f32,
    pub(crate) fy: f32,
    pub(crate) cx: f32,
    pub(crate) cy: f32,
    /// Bounds of t.x/t.z and t.y/t.z for the Jacobian (gsplat `persp_proj`).
    pub(crate) lim_x_neg: f32,
    pub(crate) lim_x_pos: f32,
    pub(crate) lim_y_neg: f32,
    pub(crate) lim_y_pos: f32,
}

/// The EWA 2D covariance of one Gaussian and the intermediate values its gradient needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ewa {
    /// The clamped t.x/t.z and t.y/t.z, times t.z (gsplat `persp_proj`).
    pub(crate) tx: f32,
    pub(crate) ty: f32,
    /// Whether each clamp was active; the Jacobian is flat in that coordinate there.
    pub(crate) clamped_x: bool,
    pub(crate) clamped_y: bool,
    /// Rows of the 2×3 matrix J·W (the third row of J is zero).
    pub(crate) m0: Vec3,
    pub(crate) m1: Vec3,
    /// The dilated 2D covariance [xx xy; xy yy].
    pub(crate) cov_xx: f32,
    pub(crate) cov_xy: f32,
    pub(crate) cov_yy: f32,
}

impl ViewProjection {
    pub(crate) fn new(camera: &Camera) -> Self {
        let (w, h) = (camera.width as f32, camera.height as f32);
        let tan_fovx = 0.5 * w / camera.fx;
        let tan_fovy = 0.5 * h / camera.fy;
        Self {
            rotation: camera.rotation,
            translation: camera.translation,
            position: camera.position(),
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            lim_x_neg: camera.cx / camera.fx + 0.3 * tan_fovx,
            lim_x_pos: (w - camera.cx) / camera.fx + 0.3 * tan_fovx,
            lim_y_neg: camera.cy / camera.fy + 0.3 * tan_fovy,
            lim_y_pos: (h - camera.cy) / camera.fy + 0.3 * tan_fovy,
        }
    }

    /// A world point in the camera frame.
    pub(crate) fn view_space(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// EWA splatting (Zwicker et al. 2002, 3DGS Eq. 5): Σ' = J W Σ Wᵀ Jᵀ plus the dilation, for
    /// the view-space centre `t` and world covariance `sigma`. The mean's x/z and y/z are clamped
    /// before forming J so that off-screen Gaussians do not blow up.
    pub(crate) fn ewa(&self, t: Vec3, sigma: &Mat3, dilation: f32) -> Ewa {
        let rx = t.x / t.z;
        let ry = t.y / t.z;
        let txtz = rx.max(-self.lim_x_neg).min(self.lim_x_pos);
        let tytz = ry.max(-self.lim_y_neg).min(self.lim_y_pos);
        let (tx, ty) = (txtz * t.z, tytz * t.z);
        let tz2 = t.z * t.z;
        let j0 = Vec3::new(self.fx / t.z, 0.0, -(self.fx * tx) / tz2);
        let j1 = Vec3::new(0.0, self.fy / t.z, -(self.fy * ty) / tz2);
        let wt = self.rotation.transpose();
        let (m0, m1) = (wt * j0, wt * j1);
        let (s0, s1) = (*sigma * m0, *sigma * m1);
        Ewa {
            tx,
            ty,
            clamped_x: txtz != rx,
            clamped_y: tytz != ry,
            m0,
            m1,
            cov_xx: m0.dot(s0) + dilation,
            cov_xy: m0.dot(s1),
            cov_yy: m1.dot(s1) + dilation,
        }
    }
}

/// Per-camera constants of stage 1.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    pub(crate) view: ViewProjection,
    near_plane: f32,
    /// SH degree evaluated, at most 3.
    pub(crate) sh_degree: u32,
    /// The dilation, and whether opacities are compensated for it ([`compensation`]).
    pub(crate) filter: ScreenFilter,
    grid: TileGrid,
}

/// The factor that keeps a Gaussian's integral through the screen-space dilation (gsplat's
/// `antialiased` mode, Mip-Splatting's 2D filter): √(det Σ′ / det(Σ′ + dilation·I)) for the
/// undilated 2D covariance Σ′, given the dilated entries. Without it, a Gaussian whose footprint
/// shrinks below the dilation (a zoom-out, or a deformation that compresses it) draws a wider
/// edge than it should. 0 for a degenerate Σ′.
pub(crate) fn compensation(cov_xx: f32, cov_xy: f32, cov_yy: f32, dilation: f32) -> f32 {
    let det = cov_xx * cov_yy - cov_xy * cov_xy;
    let raw = (cov_xx - dilation) * (cov_yy - dilation) - cov_xy * cov_xy;
    (raw / det).max(0.0).sqrt()
}

impl Projector {
    pub(crate) fn new(
        camera: &Camera,
        near_plane: f32,
        sh_degree: u32,
        filter: ScreenFilter,
        grid: &TileGrid,
    ) -> Self {
        Self {
            view: ViewProjection::new(camera),
            near_plane,
            sh_degree: sh_degree.min(MAX_SH_DEGREE),
            filter,
            grid: *grid,
        }
    }

    /// 3DGS `preprocessCUDA` for one Gaussian. Every test is written so that NaN fails it.
    ///
    /// Without the 3DGS limits ([`Limits::HARD`] false) no Gaussian is culled for its opacity and
    /// every splat covers the whole image, so the image is a smooth function of the Gaussians.
    pub(crate) fn project<L: Limits>(&self, g: &Gaussian3d) -> Result<Projection, Cull> {
        let t = self.view.view_space(g.position);
        if !(t.is_finite() && g.opacity.is_finite() && g.covariance.is_finite()) {
            return Err(Cull::NonFinite);
        }
        // Near culling (3DGS `in_frustum`); a NaN near plane culls everything.
        let in_front = t.z > self.near_plane;
        // α ≤ opacity everywhere, so a Gaussian below the blending threshold never shows.
        let can_show = !L::HARD || g.opacity >= ALPHA_MIN;
        if !(in_front && can_show) {
            return Err(Cull::Invisible);
        }

        let Ewa { cov_xx, cov_xy, cov_yy, .. } =
            self.view.ewa(t, &g.covariance.to_mat3(), self.filter.dilation);

        // Conic and radius (3DGS `preprocessCUDA`).
        let det = cov_xx * cov_yy - cov_xy * cov_xy;
        if det.is_nan() {
            return Err(Cull::NonFinite);
        }
        if det <= 0.0 {
            return Err(Cull::Invisible);
        }
        let opacity = if self.filter.antialiased {
            g.opacity * compensation(cov_xx, cov_xy, cov_yy, self.filter.dilation)
        } else {
            g.opacity
        };
        if L::HARD && opacity < ALPHA_MIN {
            return Err(Cull::Invisible);
        }
        let det_inv = 1.0 / det;
        let (conic_a, conic_b, conic_c) = (cov_yy * det_inv, -cov_xy * det_inv, cov_xx * det_inv);
        let mid = 0.5 * (cov_xx + cov_yy);
        let lambda1 = mid + (mid * mid - det).max(0.1).sqrt();
        let lambda2 = mid - (mid * mid - det).max(0.1).sqrt();
        let radius = (3.0 * lambda1.max(lambda2).sqrt()).ceil();
        if !(radius.is_finite()
            && conic_a.is_finite()
            && conic_b.is_finite()
            && conic_c.is_finite())
        {
            return Err(Cull::NonFinite);
        }

        // Projected centre u = fx·x/z + cx, minus half a pixel as 3DGS `ndc2Pix` does.
        let x = self.view.fx * t.x / t.z + self.view.cx - 0.5;
        let y = self.view.fy * t.y / t.z + self.view.cy - 0.5;
        let rect =
            if L::HARD { self.grid.rect(x, y, radius) } else { [0, 0, self.grid.nx, self.grid.ny] };
        if rect[0] == rect[2] || rect[1] == rect[3] {
            return Err(Cull::Invisible);
        }

        // Colour at the (optionally rotated) view direction (3DGS `computeColorFromSH`, paper Eq. 9).
        let mut dir = (g.position - self.view.position).normalize();
        if let Some(r) = g.view_rotation {
            dir = r.transpose() * dir;
        }
        let raw = sh::eval_sh(self.sh_degree, g.sh, dir);
        if !raw.is_finite() {
            return Err(Cull::NonFinite);
        }
        let rgb = (raw + 0.5).max(Vec3::ZERO);

        let (power_min, (reach_x, reach_y)) = if L::HARD {
            ((ALPHA_MIN / opacity).ln() - 0.01, reach(conic_a, conic_b, conic_c, opacity))
        } else {
            (f32::NEG_INFINITY, (f32::INFINITY, f32::INFINITY))
        };
        let splat = Splat {
            x,
            y,
            conic_a,
            conic_b,
            conic_c,
            opacity,
            rgb: rgb.to_array(),
            power_min,
            reach_x,
            reach_y,
        };
        Ok(Projection { splat, depth: t.z, rect, radius })
    }

    /// Stage 1 over a view: projects Gaussians `0..n` in parallel and keeps the visible ones in
    /// input order, which the depth keys' tie-break relies on. `visible(i, projection)` sees each
    /// kept one, in that order, for what a pass records beyond the splats (the training pass:
    /// Gaussian indices and radii).
    pub(crate) fn project_all<'a, L: Limits>(
        &self,
        n: usize,
        gaussian: impl Fn(usize) -> Gaussian3d<'a> + Sync,
        mut visible: impl FnMut(usize, &Projection),
    ) -> Projected {
        // Splat indices share a u64 sort key with the depth, 32 bits each.
        let n = n.min(u32::MAX as usize);
        let results: Vec<Result<Projection, Cull>> = (0..n)
            .into_par_iter()
            .with_min_len(1024)
            .map(|i| self.project::<L>(&gaussian(i)))
            .collect();
        let mut out =
            Projected { splats: Vec::new(), depths: Vec::new(), rects: Vec::new(), non_finite: 0 };
        for (i, r) in results.into_iter().enumerate() {
            match r {
                Ok(p) => {
                    visible(i, &p);
                    out.splats.push(p.splat);
                    out.depths.push(p.depth);
                    out.rects.push(p.rect);
                }
                Err(Cull::NonFinite) => out.non_finite += 1,
                Err(Cull::Invisible) => {}
            }
        }
        out
    }
}

/// Half extents of a box that holds every pixel where the blending loop could compute α ≥ 1/255.
///
/// The ellipse power ≥ 1.05·(ln(1/(255·o)) − 1) bounds it: its box is exact in f64 from the f32
/// conic, and for a conic with condition number ≤ 1e4 the f32 evaluation of the power is within
/// 1% of the exact value (each term has relative error ≤ 4·2⁻²⁴, and the terms sum to at most
/// 4·cond·|power|), which that margin covers. Worse-conditioned conics get the whole tile.
pub(crate) fn reach(a: f32, b: f32, c: f32, opacity: f32) -> (f32, f32) {
    let (a, b, c) = (a as f64, b as f64, c as f64);
    let det = a * c - b * b;
    let mid = 0.5 * (a + c);
    let disc = (mid * mid - det).max(0.0).sqrt();
    let (l_max, l_min) = (mid + disc, mid - disc);
    if !(det > 0.0 && l_min > 0.0 && l_max <= 1e4 * l_min) {
        return (f32::INFINITY, f32::INFINITY);
    }
    let power = 1.05 * ((ALPHA_MIN as f64 / opacity as f64).ln() - 1.0);
    // dᵀ Q d ≤ s has |dx| ≤ √(s·c/det) and |dy| ≤ √(s·a/det).
    let s = -2.0 * power;
    (((s * c / det).sqrt() + 1.0) as f32, ((s * a / det).sqrt() + 1.0) as f32)
}
