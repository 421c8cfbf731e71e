//! Stage 3, `blend`: front-to-back α blending of each tile's own pixels (3DGS `renderCUDA`).
//!
//! Tiles are independent (one GPU workgroup each), and [`blend_tile`] is the one loop both
//! rasterisers blend with. What a pass keeps beyond the colour is a [`TileSink`]: plain rendering
//! keeps nothing ([`Rgba`]); training keeps per pixel the final transmittance and the number of
//! list entries up to the last one blended. The sink and the [`Limits`] are type parameters, so
//! the rendering loop is compiled without any of training's bookkeeping.

use rayon::prelude::*;

use super::bin::{Bins, TileGrid, splat_index};
use super::project::Splat;
use super::{ALPHA_MAX, ALPHA_MIN, Limits, T_MIN, TILE_PIXELS, TILE_SIZE};

/// What a pass records of one tile's blending.
pub(crate) trait TileSink {
    /// Pixel `pixel` (tile-local, row-major) blended entry `entry` of the tile's sorted list.
    /// Called in blending order, so the last call for a pixel names its last contributor.
    fn blended(&mut self, pixel: usize, entry: usize);

    /// The tile is done: `color` is Σ cᵢ αᵢ Tᵢ before the background, `trans` the transmittance
    /// left, for every pixel of the tile (1 and 0 outside the image).
    fn finish(self, color: &[[f32; 3]; TILE_PIXELS], trans: &[f32; TILE_PIXELS]);
}

/// The rendering sink: RGBA with colour C + T·background and alpha 1 − T, tile-major.
pub(crate) struct Rgba<'a> {
    /// The tile's `TILE_PIXELS · 4` floats.
    pub(crate) out: &'a mut [f32],
    pub(crate) background: [f32; 3],
}

impl TileSink for Rgba<'_> {
    #[inline(always)]
    fn blended(&mut self, _pixel: usize, _entry: usize) {}

    fn finish(self, color: &[[f32; 3]; TILE_PIXELS], trans: &[f32; TILE_PIXELS]) {
        for (i, px) in self.out.chunks_exact_mut(4).enumerate() {
            let t = trans[i];
            for c in 0..3 {
                px[c] = color[i][c] + t * self.background[c];
            }
            px[3] = 1.0 - t;
        }
    }
}

/// A splat's blending weight at one pixel.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Alpha {
    /// α = min(0.99, opacity · G) with the limits, opacity · G without.
    pub(crate) alpha: f32,
    /// G = exp(power), the Gaussian's falloff.
    pub(crate) gauss: f32,
    /// Whether the 0.99 clamp is active (α is then flat in opacity and G).
    pub(crate) clamped: bool,
}

/// The α of splat `g` at offset (dx, dy) from its centre, or None where blending skips it.
#[inline(always)]
pub(crate) fn alpha<L: Limits>(g: &Splat, dx: f32, dy: f32) -> Option<Alpha> {
    let power = -0.5 * (g.conic_a * dx * dx + g.conic_c * dy * dy) - g.conic_b * dx * dy;
    if !L::HARD {
        if power.is_nan() {
            return None;
        }
        let gauss = power.exp();
        return Some(Alpha { alpha: g.opacity * gauss, gauss, clamped: false });
    }
    // power > 0 is skipped by 3DGS; power < power_min gives α < 1/255 anyway. Written so that a
    // NaN power is skipped too.
    if !(power <= 0.0 && power >= g.power_min) {
        return None;
    }
    let gauss = power.exp();
    let raw = g.opacity * gauss;
    let alpha = raw.min(ALPHA_MAX);
    if alpha < ALPHA_MIN {
        return None;
    }
    Some(Alpha { alpha, gauss, clamped: raw > ALPHA_MAX })
}

/// The pixels of tile [x0, x1) × [y0, y1) inside splat `g`'s reach box, as offsets
/// (bx0, bx1, by0, by1) from the tile corner; outside it α < 1/255 for sure.
#[inline(always)]
pub(crate) fn reach_box(g: &Splat, x0: u32, y0: u32, x1: u32, y1: u32) -> (u32, u32, u32, u32) {
    let bx0 = (g.x - g.reach_x).floor().max(x0 as f32) as u32 - x0;
    let bx1 = ((g.x + g.reach_x).ceil() + 1.0).min(x1 as f32).max(x0 as f32) as u32 - x0;
    let by0 = (g.y - g.reach_y).floor().max(y0 as f32) as u32 - y0;
    let by1 = ((g.y + g.reach_y).ceil() + 1.0).min(y1 as f32).max(y0 as f32) as u32 - y0;
    (bx0, bx1, by0, by1)
}

/// 3DGS `renderCUDA` for tile t, whose splats are `list`, front to back. Gaussian-major: each
/// splat updates the pixels it can reach, which gives every pixel the same front-to-back sequence
/// as a per-pixel loop.
pub(crate) fn blend_tile<L: Limits, S: TileSink>(
    list: &[Splat],
    grid: &TileGrid,
    t: usize,
    mut sink: S,
) {
    let (x0, y0, x1, y1) = grid.tile_pixels(t);
    let side = TILE_SIZE as usize;

    let mut trans = [1.0f32; TILE_PIXELS];
    let mut color = [[0.0f32; 3]; TILE_PIXELS];
    let mut done = [false; TILE_PIXELS];
    let mut active = ((x1 - x0) * (y1 - y0)) as usize;

    for (entry, g) in list.iter().enumerate() {
        if active == 0 {
            break;
        }
        let (bx0, bx1, by0, by1) = reach_box(g, x0, y0, x1, y1);
        for ly in by0..by1 {
            let dy = g.y - (y0 + ly) as f32;
            let row = ly as usize * side;
            for lx in bx0..bx1 {
                let i = row + lx as usize;
                if done[i] {
                    continue;
                }
                let dx = g.x - (x0 + lx) as f32;
                let Some(Alpha { alpha, .. }) = alpha::<L>(g, dx, dy) else { continue };
                let t = trans[i];
                let test_t = t * (1.0 - alpha);
                if L::HARD && test_t < T_MIN {
                    done[i] = true;
                    active -= 1;
                    continue;
                }
                for (c, &rgb) in color[i].iter_mut().zip(&g.rgb) {
                    *c += rgb * alpha * t;
                }
                trans[i] = test_t;
                sink.blended(i, entry);
            }
        }
    }
    sink.finish(&color, &trans);
}

/// Stage 3 over the image: every tile blended in parallel, tile t into `sinks`' t-th item.
pub(crate) fn blend_tiles<L: Limits, S: TileSink + Send>(
    splats: &[Splat],
    bins: &Bins,
    grid: &TileGrid,
    sinks: impl IndexedParallelIterator<Item = S>,
) {
    (0..grid.len()).into_par_iter().zip(sinks).for_each_init(
        Vec::new,
        |local: &mut Vec<Splat>, (t, sink)| {
            // The tile's splats in blending order, copied together for the inner loop's caches.
            local.clear();
            local.extend(bins.list(t).iter().map(|&k| splats[splat_index(k)]));
            blend_tile::<L, S>(local, grid, t, sink);
        },
    );
}

/// Copies a tile-major buffer of `C` floats a pixel into the row-major image `out`.
pub(crate) fn untile<const C: usize>(tiles: &[f32], grid: &TileGrid, out: &mut [f32]) {
    let w = grid.width as usize;
    if w == 0 {
        return;
    }
    let side = TILE_SIZE as usize;
    out.par_chunks_mut(w * C).enumerate().for_each(|(y, row)| {
        let (ty, ly) = (y / side, y % side);
        for (tx, dst) in row.chunks_mut(side * C).enumerate() {
            let src = (ty * grid.nx as usize + tx) * TILE_PIXELS * C + ly * side * C;
            dst.copy_from_slice(&tiles[src..src + dst.len()]);
        }
    });
}
