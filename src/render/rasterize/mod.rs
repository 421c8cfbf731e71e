//! The CPU reference rasteriser (tile-based EWA splatting, 3DGS conventions).
//!
//! It follows the 3DGS CUDA forward pass (`preprocessCUDA` and `renderCUDA`) step by step, with the
//! Jacobian clamp of gsplat for off-centre principal points. Three stages, one submodule each,
//! where a GPU version splits into kernels:
//!
//! 1. `project`: per Gaussian, in parallel: cull, project, EWA 2D covariance, conic, radius,
//!    tile rectangle and colour from SH, into a compact array of splats (input order kept);
//! 2. `bin`: every splat is listed in each 16×16 tile of its rectangle (count, prefix sum,
//!    scatter), and each tile's list is sorted by (depth, index);
//! 3. `blend`: per tile, in parallel: front-to-back alpha blending of its own pixels.
//!
//! The training rasteriser (`crate::train::diff_raster`) runs the same three stages, with a sink
//! that keeps what its backward pass needs and optionally without the 3DGS limits.
//!
//! Every pixel sees the same operations in the same order whatever the thread count, so the output
//! is bitwise deterministic.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::{Camera, Image};
use crate::scene::Covariance;

pub(crate) mod bin;
pub(crate) mod blend;
pub(crate) mod project;

pub(crate) use bin::{Bins, TileGrid, bin, entry_key, splat_index};
pub(crate) use blend::{Alpha, Rgba, TileSink, alpha, blend_tiles, reach_box, untile};
pub(crate) use project::{Gaussian3d, Projected, Projector, Splat, compensation};

/// Tile side in pixels (3DGS `BLOCK_X`, `BLOCK_Y`).
pub const TILE_SIZE: u32 = 16;
pub(crate) const TILE_PIXELS: usize = (TILE_SIZE * TILE_SIZE) as usize;

/// Smallest α that is blended (3DGS `renderCUDA`).
pub(crate) const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Largest α, so a single Gaussian never makes a pixel fully opaque (3DGS).
pub(crate) const ALPHA_MAX: f32 = 0.99;
/// A pixel stops before the Gaussian that would take its transmittance below this (3DGS).
pub(crate) const T_MIN: f32 = 0.0001;
/// Low-pass dilation added to the 2D covariance's diagonal (3DGS `computeCov2D`), pixels².
pub const DILATION: f32 = 0.3;
/// The largest dilation accepted (pixels²): past a few pixels² the filter, not the scene,
/// sets what every splat looks like.
pub const MAX_DILATION: f32 = 16.0;

/// The screen-space filter of every projected Gaussian: `dilation` pixels² added to its 2D
/// covariance's diagonal (3DGS: 0.3, [`DILATION`]), and with `antialiased` its opacity
/// compensated for it (gsplat's `antialiased` mode), so a footprint smaller than the filter
/// keeps its integral. A scene renders best with the filter it was trained with; one that
/// matches the pixel filter of the training images (Cycles' default Blackman–Harris of width
/// 1.5 has a variance of 0.043 pixels²) lets the Gaussians hold the object's own edges rather
/// than the images' blur.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScreenFilter {
    pub dilation: f32,
    pub antialiased: bool,
}

impl Default for ScreenFilter {
    fn default() -> Self {
        Self { dilation: DILATION, antialiased: false }
    }
}

impl ScreenFilter {
    /// gsplat's `antialiased` mode with the 3DGS dilation.
    pub fn antialiased() -> Self {
        Self { antialiased: true, ..Self::default() }
    }

    /// How the filter differs from 3DGS's, for labels: "" for the default,
    /// else e.g. "antialiased, dilation 0.043".
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.antialiased {
            parts.push("antialiased".to_string());
        }
        if self.dilation != DILATION {
            parts.push(format!("dilation {}", self.dilation));
        }
        parts.join(", ")
    }
}

/// Which of the 3DGS cuts a pass applies. A type parameter rather than a flag, so the reference
/// path is compiled without a branch on it.
pub(crate) trait Limits {
    /// True: the 3DGS limits (opacity culling, 3σ tile rectangles and reach boxes, α ∈ [1/255,
    /// 0.99], the stop at T < 1e-4). False: none of them, and every splat covers the whole image,
    /// which makes the image a smooth function of the Gaussians (for finite-difference checks).
    const HARD: bool;
}

/// The 3DGS limits, as every rendered frame uses them.
pub(crate) enum HardLimits {}

impl Limits for HardLimits {
    const HARD: bool = true;
}

/// No cut at all.
pub(crate) enum NoLimits {}

impl Limits for NoLimits {
    const HARD: bool = false;
}

/// What the rasteriser needs per Gaussian. All slices have one entry per Gaussian.
///
/// The lengths must agree (see [`SplatInput::check`]): `positions`, `covariances`, `opacities` and
/// `view_rotations` hold `n` entries and `sh` holds `n · (sh_degree + 1)² · 3`. [`rasterize`]
/// checks this in debug builds; in release builds it renders the first `n` Gaussians, `n` the
/// shortest count the slices agree on, and never reads out of bounds.
#[derive(Debug, Clone, Copy)]
pub struct SplatInput<'a> {
    /// Centres, world frame.
    pub positions: &'a [Vec3],
    /// World covariances (after any deformation, paper Eq. 8).
    pub covariances: &'a [Covariance],
    /// Activated opacities in [0, 1].
    pub opacities: &'a [f32],
    /// SH degree of `sh`.
    pub sh_degree: u32,
    /// SH coefficients, layout of [`crate::scene::GaussianScene::sh`].
    pub sh: &'a [f32],
    /// Optional per-Gaussian rotation R; the SH are evaluated at d' = Rᵀ d, d the unit view direction
    /// from the camera centre to the Gaussian (paper Eq. 9).
    pub view_rotations: Option<&'a [Mat3]>,
    /// Which parts are unchanged since an earlier input, for renderers that keep inputs on a
    /// device. The CPU rasteriser ignores it.
    pub keys: InputKeys,
}

/// Keys of an input's parts: a renderer that keeps inputs on a device (the GPU one) copies a
/// part again only when its key, or the address or length of its slices, differs from the
/// copy it holds. The key is the caller's promise that a part's contents are those of every
/// earlier input that had the same key at the same addresses. `None`: copy every frame.
/// Keys come from [`InputKeys::fresh`], so two owners never share one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputKeys {
    /// Opacities, SH degree and coefficients.
    pub appearance: Option<u64>,
    /// Positions, covariances and view rotations.
    pub geometry: Option<u64>,
}

impl InputKeys {
    /// A key never handed out before in this process.
    pub fn fresh() -> u64 {
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    }
}

impl SplatInput<'_> {
    /// SH values per Gaussian, `(sh_degree + 1)² · 3`, saturating for absurd degrees.
    fn sh_stride(&self) -> usize {
        let k = (self.sh_degree as usize).saturating_add(1);
        k.saturating_mul(k).saturating_mul(3)
    }

    /// The number of Gaussians every slice holds an entry for.
    pub fn len(&self) -> usize {
        let mut n = self.positions.len().min(self.covariances.len()).min(self.opacities.len());
        n = n.min(self.sh.len() / self.sh_stride());
        if let Some(r) = self.view_rotations {
            n = n.min(r.len());
        }
        n
    }

    /// True when there is nothing to render.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that the slice lengths agree and that the SH degree is at most 3.
    pub fn check(&self) -> Result<(), SplatInputError> {
        let n = self.positions.len();
        if self.sh_degree > crate::scene::MAX_SH_DEGREE {
            return Err(SplatInputError::ShDegree(self.sh_degree));
        }
        let check = |slice: &'static str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(SplatInputError::Length { slice, got, want, positions: n })
            }
        };
        check("covariances", self.covariances.len(), n)?;
        check("opacities", self.opacities.len(), n)?;
        // Saturating, so that an absurd count reports a mismatch rather than overflowing.
        check("sh", self.sh.len(), n.saturating_mul(self.sh_stride()))?;
        if let Some(r) = self.view_rotations {
            check("view_rotations", r.len(), n)?;
        }
        Ok(())
    }

    /// Gaussian `i` as projection reads it; `stride` is [`Self::sh_stride`], hoisted by callers.
    fn gaussian(&self, i: usize, stride: usize) -> Gaussian3d<'_> {
        Gaussian3d {
            position: self.positions[i],
            covariance: self.covariances[i],
            opacity: self.opacities[i],
            sh: &self.sh[i * stride..(i + 1) * stride],
            view_rotation: self.view_rotations.map(|r| &r[i]),
        }
    }
}

/// Why a [`SplatInput`] is inconsistent.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SplatInputError {
    #[error("the SH degree is {0}, but spherical harmonics above degree 3 are not supported")]
    ShDegree(u32),
    #[error("`{slice}` holds {got} values, but the {positions} positions need {want}")]
    Length {
        /// The field of [`SplatInput`] whose length is wrong.
        slice: &'static str,
        got: usize,
        want: usize,
        positions: usize,
    },
}

/// A scene as it was trained, ready to splat: the activated covariances and opacities that
/// [`SplatInput`] borrows, computed once. `SceneSplats::new(&scene).input()`.
#[derive(Debug, Clone)]
pub struct SceneSplats<'a> {
    scene: &'a crate::scene::GaussianScene,
    covariances: Vec<Covariance>,
    opacities: Vec<f32>,
    /// Everything here is fixed while the scene is borrowed: one key for both parts.
    key: u64,
}

impl<'a> SceneSplats<'a> {
    pub fn new(scene: &'a crate::scene::GaussianScene) -> Self {
        let key = InputKeys::fresh();
        Self { scene, covariances: scene.covariances(), opacities: scene.opacities(), key }
    }

    /// The rasteriser's input: the scene's Gaussians, undeformed.
    pub fn input(&self) -> SplatInput<'_> {
        SplatInput {
            positions: &self.scene.positions,
            covariances: &self.covariances,
            opacities: &self.opacities,
            sh_degree: self.scene.sh_degree,
            sh: &self.scene.sh,
            view_rotations: None,
            keys: InputKeys { appearance: Some(self.key), geometry: Some(self.key) },
        }
    }
}

/// Rasteriser settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Colour behind everything, blended with the final transmittance.
    pub background: Vec3,
    /// Gaussians with view-space depth ≤ this are culled (3DGS: 0.2).
    pub near_plane: f32,
    /// Evaluate SH only up to this degree (None: the input's degree).
    pub max_sh_degree: Option<u32>,
    /// The screen-space filter: the scene's training filter (`physsplat train --antialiased
    /// --dilation`).
    pub filter: ScreenFilter,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            background: Vec3::ZERO,
            near_plane: 0.2,
            max_sh_degree: None,
            filter: ScreenFilter::default(),
        }
    }
}

/// Counts from one render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RenderStats {
    /// Gaussians in the input (the shortest consistent count, see [`SplatInput`]).
    pub gaussians: usize,
    /// Gaussians that survived culling and touch at least one tile.
    pub visible: usize,
    /// Gaussians culled because a position, covariance or opacity was not finite, or because their
    /// colour was not (colour is only evaluated for Gaussians that are otherwise visible).
    pub non_finite: usize,
    /// Tile–Gaussian pairs, the length of all tile lists together.
    pub tile_gaussian_pairs: usize,
}

/// Renders the Gaussians seen by `camera` as 3DGS does: RGBA with colour C + T·background and
/// alpha 1 − T, T the transmittance left after front-to-back blending.
pub fn rasterize(input: &SplatInput, camera: &Camera, options: &RenderOptions) -> Image {
    rasterize_with_stats(input, camera, options).0
}

/// Renders the Gaussians seen by `camera` and reports what it did.
pub fn rasterize_with_stats(
    input: &SplatInput,
    camera: &Camera,
    options: &RenderOptions,
) -> (Image, RenderStats) {
    debug_assert_eq!(input.check(), Ok(()), "inconsistent SplatInput");
    let grid = TileGrid::new(camera.width, camera.height);
    let projected = project_input(input, camera, options, &grid);
    let bins = bin(&projected.rects, &projected.depths, &grid);
    let stats = RenderStats {
        gaussians: input.len(),
        visible: projected.splats.len(),
        non_finite: projected.non_finite,
        tile_gaussian_pairs: bins.keys.len(),
    };

    let mut tiles = vec![0.0f32; grid.len() * TILE_PIXELS * 4];
    let background = options.background.to_array();
    let sinks = tiles.par_chunks_mut(TILE_PIXELS * 4).map(|out| Rgba { out, background });
    blend_tiles::<HardLimits, _>(&projected.splats, &bins, &grid, sinks);
    let mut img = Image::new(camera.width, camera.height);
    untile::<4>(&tiles, &grid, &mut img.rgba);
    (img, stats)
}

/// Stage 1 for a [`SplatInput`], with the 3DGS limits.
fn project_input(
    input: &SplatInput,
    camera: &Camera,
    options: &RenderOptions,
    grid: &TileGrid,
) -> Projected {
    let sh_degree = input.sh_degree.min(options.max_sh_degree.unwrap_or(u32::MAX));
    let projector = Projector::new(camera, options.near_plane, sh_degree, options.filter, grid);
    let stride = input.sh_stride();
    projector.project_all::<HardLimits>(input.len(), |i| input.gaussian(i, stride), |_, _| {})
}

#[cfg(test)]
pub(crate) mod tests;
