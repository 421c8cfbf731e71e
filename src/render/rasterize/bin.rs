//! Stage 2, `bin`: every splat listed in each 16×16 tile its rectangle covers, and each tile's
//! list sorted front to back.
//!
//! 3DGS `duplicateWithKeys`, the radix sort and `identifyTileRanges`, written as a count, a prefix
//! sum, a scatter and a sort per tile, the steps a GPU version runs as separate kernels. The
//! sorted lists are the whole interface to blending, and the training backward pass walks the
//! same lists back to front.

use rayon::prelude::*;

use super::TILE_SIZE;

/// The 16×16 tile grid covering the image (3DGS `tile_grid`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct TileGrid {
    pub(crate) width: u32,
    pub(crate) height: u32,
    /// Tiles across and down, rounded up.
    pub(crate) nx: u32,
    pub(crate) ny: u32,
}

impl TileGrid {
    pub(crate) fn new(width: u32, height: u32) -> Self {
        Self { width, height, nx: width.div_ceil(TILE_SIZE), ny: height.div_ceil(TILE_SIZE) }
    }

    pub(crate) fn len(&self) -> usize {
        self.nx as usize * self.ny as usize
    }

    /// 3DGS `getRect`: the tiles of the square of half side `radius` around (x, y), with the
    /// same float arithmetic and truncation.
    pub(crate) fn rect(&self, x: f32, y: f32, radius: f32) -> [u32; 4] {
        let tile = TILE_SIZE as f32;
        let lo = |p: f32, n: u32| (((p - radius) / tile) as i32).max(0).min(n as i32) as u32;
        let hi = |p: f32, n: u32| {
            (((p + radius + tile - 1.0) / tile) as i32).max(0).min(n as i32) as u32
        };
        let (x0, y0) = (lo(x, self.nx), lo(y, self.ny));
        // Never below the lower bound, even where huge centres absorb the radius.
        [x0, y0, hi(x, self.nx).max(x0), hi(y, self.ny).max(y0)]
    }

    /// Pixel bounds [x0, x1) × [y0, y1) of tile t (row-major), clipped to the image.
    pub(crate) fn tile_pixels(&self, t: usize) -> (u32, u32, u32, u32) {
        let x0 = (t % self.nx as usize) as u32 * TILE_SIZE;
        let y0 = (t / self.nx as usize) as u32 * TILE_SIZE;
        (x0, y0, (x0 + TILE_SIZE).min(self.width), (y0 + TILE_SIZE).min(self.height))
    }
}

/// Sorted tile lists: `keys[offsets[t]..offsets[t + 1]]` are tile t's entries, front to back.
pub(crate) struct Bins {
    pub(crate) offsets: Vec<usize>,
    /// [`entry_key`]s, ascending within each tile.
    pub(crate) keys: Vec<u64>,
}

impl Bins {
    /// Tile t's entries, front to back.
    pub(crate) fn list(&self, t: usize) -> &[u64] {
        &self.keys[self.offsets[t]..self.offsets[t + 1]]
    }
}

/// A u32 whose unsigned order is the total order of the float (negative depths included).
pub(crate) fn depth_key(depth: f32) -> u32 {
    let bits = depth.to_bits();
    if bits & 0x8000_0000 != 0 { !bits } else { bits | 0x8000_0000 }
}

/// The sort key of splat `splat` at `depth`: (depth key << 32) | splat. Equal depths fall back to
/// the splat index, i.e. input order, as the stable radix sort of 3DGS leaves them; the keys are
/// unique, so an unstable sort gives that same order.
pub(crate) fn entry_key(depth: f32, splat: usize) -> u64 {
    (depth_key(depth) as u64) << 32 | splat as u64
}

/// The splat a tile-list entry refers to.
pub(crate) fn splat_index(key: u64) -> usize {
    (key & 0xffff_ffff) as usize
}

/// Stage 2: splat `i` (tile rectangle `rects[i]`, depth `depths[i]`) listed in each tile of its
/// rectangle, by counting and a prefix sum, then every tile's list sorted in parallel.
pub(crate) fn bin(rects: &[[u32; 4]], depths: &[f32], grid: &TileGrid) -> Bins {
    let nx = grid.nx as usize;
    let mut counts = vec![0usize; grid.len()];
    for r in rects {
        for ty in r[1] as usize..r[3] as usize {
            for c in &mut counts[ty * nx + r[0] as usize..ty * nx + r[2] as usize] {
                *c += 1;
            }
        }
    }
    let mut offsets = Vec::with_capacity(counts.len() + 1);
    let mut total = 0usize;
    offsets.push(0);
    for c in &mut counts {
        let start = total;
        total += *c;
        offsets.push(total);
        // From here on `counts` holds each tile's write cursor.
        *c = start;
    }
    let mut keys = vec![0u64; total];
    for (i, (r, &depth)) in rects.iter().zip(depths).enumerate() {
        let key = entry_key(depth, i);
        for ty in r[1] as usize..r[3] as usize {
            for cursor in &mut counts[ty * nx + r[0] as usize..ty * nx + r[2] as usize] {
                keys[*cursor] = key;
                *cursor += 1;
            }
        }
    }
    tile_lists(&mut keys, &offsets).into_par_iter().for_each(|list| list.sort_unstable());
    Bins { offsets, keys }
}

/// Splits `keys` into each tile's list.
fn tile_lists<'a>(mut keys: &'a mut [u64], offsets: &[usize]) -> Vec<&'a mut [u64]> {
    let mut lists = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (list, rest) = std::mem::take(&mut keys).split_at_mut(w[1] - w[0]);
        lists.push(list);
        keys = rest;
    }
    lists
}
