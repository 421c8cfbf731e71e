//! The background grid: node layout and the per-node arrays a substep accumulates into.
//!
//! [`Grid`] is the plain dense grid of the reference substep. [`SparseGrid`] stores nodes by
//! blocks of [`BLOCK`]³ and only for the blocks a substep touches, so clearing and updating cost
//! in proportion to the material, not to the domain.

use glam::{IVec3, Vec3, Vec4};

/// A regular grid of `n` nodes per axis with spacing `dx`; node (i, j, k) sits at
/// `origin + dx (i, j, k)`. The domain is `[origin, origin + dx (n − 1)]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    pub n: [usize; 3],
    pub dx: f32,
    pub origin: Vec3,
}

impl GridSpec {
    /// A cube domain `[0, size]³` with `n` nodes per axis (PhysGaussian's `n_grid`, `grid_lim`).
    pub fn cube(n: usize, size: f32) -> Self {
        Self { n: [n; 3], dx: size / n as f32, origin: Vec3::ZERO }
    }

    /// 1/dx, rounded once: the GPU kernels' `inv_dx`.
    #[inline]
    pub fn inv_dx(&self) -> f32 {
        1.0 / self.dx
    }

    pub fn node_count(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    /// Linear index of node (i, j, k); x varies slowest, z fastest (matches `[i][j][k]` loops).
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.n[1] + j) * self.n[2] + k
    }

    /// Inverse of [`Self::index`].
    pub fn node_of(&self, index: usize) -> [usize; 3] {
        let k = index % self.n[2];
        let j = (index / self.n[2]) % self.n[1];
        let i = index / (self.n[1] * self.n[2]);
        [i, j, k]
    }

    /// Position of node (i, j, k).
    pub fn node_position(&self, node: [usize; 3]) -> Vec3 {
        self.origin + self.dx * Vec3::new(node[0] as f32, node[1] as f32, node[2] as f32)
    }

    /// The quadratic B-spline stencil base ⌊x/dx − 0.5⌋, kept inside the grid (so its 3×3×3
    /// nodes exist), and the offset f = x/dx − base from that base.
    ///
    /// x/dx is computed as x·(1/dx), as the GPU kernels do: a multiplication is rounded exactly
    /// on every Vulkan device, where a division may be 2.5 ulp off, so both backends find the
    /// same base and offset.
    ///
    /// The safe region's low edge sits where x/dx is 0.5, and the rounding of the origin's sum
    /// can put a particle clamped there a hair below it, at base −1. Measured from the kept
    /// base 0, its f (just under 0.5) still gives the weights of the nodes it is between.
    #[inline]
    pub fn stencil(&self, x: Vec3) -> (IVec3, Vec3) {
        let xg = (x - self.origin) * self.inv_dx();
        let h = xg - 0.5;
        let base = IVec3::new(floor_i32(h.x), floor_i32(h.y), floor_i32(h.z));
        let top = IVec3::new(self.n[0] as i32, self.n[1] as i32, self.n[2] as i32) - 3;
        let base = base.clamp(IVec3::ZERO, top);
        (base, xg - base.as_vec3())
    }

    /// Lowest and highest positions a particle may take so its 3×3×3 stencil stays inside the grid,
    /// with `margin` extra cells inside.
    pub fn safe_bounds(&self, margin: f32) -> (Vec3, Vec3) {
        let n = Vec3::new(self.n[0] as f32, self.n[1] as f32, self.n[2] as f32);
        // base ≥ 0 needs x/dx ≥ 0.5; base + 2 ≤ n − 1 needs x/dx < n − 1.5.
        let lo = self.origin + self.dx * (0.5 + margin);
        let hi = self.origin + self.dx * (n - 1.5 - margin);
        (lo, hi)
    }
}

/// ⌊v⌋ as an integer, for |v| < 2³¹: `v.floor() as i32` without the call into libm that the
/// baseline x86-64 target makes for `floor` (it has no rounding instruction), which cost several
/// percent of a substep. NaN gives 0, as `as` does; out of range saturates.
#[inline]
pub fn floor_i32(v: f32) -> i32 {
    let t = v as i32;
    t.saturating_sub(((t as f32) > v) as i32)
}

/// Quadratic B-spline weights for the three nodes of one axis (paper Sec. 3.3 / Jiang et al.).
#[inline]
pub fn bspline_weights(f: Vec3) -> [Vec3; 3] {
    let a = Vec3::splat(1.5) - f;
    let b = f - Vec3::ONE;
    let c = f - Vec3::splat(0.5);
    [0.5 * a * a, Vec3::splat(0.75) - b * b, 0.5 * c * c]
}

/// Per-node arrays: mass and momentum, then velocity after the grid update.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Grid {
    pub mass: Vec<f32>,
    /// Momentum during P2G; velocity after the grid update.
    pub velocity: Vec<Vec3>,
}

impl Grid {
    pub fn new(spec: &GridSpec) -> Self {
        let n = spec.node_count();
        Self { mass: vec![0.0; n], velocity: vec![Vec3::ZERO; n] }
    }

    pub fn clear(&mut self) {
        self.mass.fill(0.0);
        self.velocity.fill(Vec3::ZERO);
    }
}

/// Side of a grid block, in nodes.
pub const BLOCK: usize = 4;
/// Nodes in a block.
pub const BLOCK_NODES: usize = BLOCK * BLOCK * BLOCK;
const NO_SLOT: u32 = u32::MAX;

/// Grid nodes kept by blocks of [`BLOCK`]³ for the active blocks only. Block (i, j, k) holds nodes
/// `BLOCK·(i, j, k) + (0..BLOCK)³`; within a block x varies slowest, z fastest. Each node is a
/// `Vec4`: momentum (then velocity) in xyz and mass in w.
#[derive(Debug, Clone, Default)]
pub struct SparseGrid {
    /// Blocks per axis (the last block of an axis may reach past the grid).
    pub blocks: [usize; 3],
    /// Per block: its position in `active`, or `NO_SLOT`.
    slot: Vec<u32>,
    /// Linear indices of the active blocks; block `active[s]` owns `nodes[64 s..64 (s + 1)]`.
    pub active: Vec<u32>,
    /// The nodes of the active blocks.
    pub nodes: Vec<Vec4>,
}

impl SparseGrid {
    pub fn new(spec: &GridSpec) -> Self {
        let blocks = spec.n.map(|n| n.div_ceil(BLOCK));
        let count = blocks[0] * blocks[1] * blocks[2];
        Self { blocks, slot: vec![NO_SLOT; count], active: Vec::new(), nodes: Vec::new() }
    }

    /// Linear index of block (i, j, k); x slowest, z fastest.
    #[inline]
    pub fn block_index(&self, b: [usize; 3]) -> usize {
        self.index().block_index(b)
    }

    /// Block coordinates of a linear block index.
    #[inline]
    pub fn block_of(&self, index: usize) -> [usize; 3] {
        self.index().block_of(index)
    }

    /// Forgets the active set (touching only the blocks that were active).
    pub fn deactivate_all(&mut self) {
        for &b in &self.active {
            self.slot[b as usize] = NO_SLOT;
        }
        self.active.clear();
    }

    /// Makes block `b` (linear index) active; a no-op when it already is.
    #[inline]
    pub fn activate(&mut self, b: usize) {
        if self.slot[b] == NO_SLOT {
            self.slot[b] = self.active.len() as u32;
            self.active.push(b as u32);
        }
    }

    /// Zeroes the nodes of the active blocks (and only those), after the last `activate`.
    pub fn clear_active(&mut self) {
        self.nodes.clear();
        self.nodes.resize(self.active.len() * BLOCK_NODES, Vec4::ZERO);
    }

    /// Position in `nodes` of node (i, j, k), if its block is active.
    #[inline]
    pub fn node_index(&self, node: [usize; 3]) -> Option<usize> {
        self.index().node_index(node)
    }

    /// The block lookup, borrowed.
    pub fn index(&self) -> SparseIndex<'_> {
        SparseIndex { blocks: self.blocks, slot: &self.slot, active: &self.active }
    }

    /// The block lookup and the nodes, borrowed together so nodes can be written while looked up.
    pub fn split_mut(&mut self) -> (SparseIndex<'_>, &mut [Vec4]) {
        let index = SparseIndex { blocks: self.blocks, slot: &self.slot, active: &self.active };
        (index, &mut self.nodes)
    }

    /// Bytes held (capacity), for memory reports.
    pub fn bytes(&self) -> usize {
        self.slot.capacity() * 4 + self.active.capacity() * 4 + self.nodes.capacity() * 16
    }
}

/// Where a [`SparseGrid`]'s nodes are, without the nodes themselves.
#[derive(Debug, Clone, Copy)]
pub struct SparseIndex<'a> {
    blocks: [usize; 3],
    slot: &'a [u32],
    active: &'a [u32],
}

impl SparseIndex<'_> {
    /// Linear index of block (i, j, k); x slowest, z fastest.
    #[inline]
    pub fn block_index(&self, b: [usize; 3]) -> usize {
        (b[0] * self.blocks[1] + b[1]) * self.blocks[2] + b[2]
    }

    /// Block coordinates of a linear block index.
    #[inline]
    pub fn block_of(&self, index: usize) -> [usize; 3] {
        let k = index % self.blocks[2];
        let j = (index / self.blocks[2]) % self.blocks[1];
        [index / (self.blocks[1] * self.blocks[2]), j, k]
    }

    /// The active blocks; block `active()[s]` owns nodes `64 s .. 64 (s + 1)`.
    pub fn active(&self) -> &[u32] {
        self.active
    }

    /// Position in the nodes of node (i, j, k), if its block is active.
    #[inline]
    pub fn node_index(&self, node: [usize; 3]) -> Option<usize> {
        let b = node.map(|i| i / BLOCK);
        // A block coordinate past the end would alias another block's linear index.
        if (0..3).any(|k| b[k] >= self.blocks[k]) {
            return None;
        }
        let s = self.slot[self.block_index(b)];
        let local = ((node[0] % BLOCK) * BLOCK + node[1] % BLOCK) * BLOCK + node[2] % BLOCK;
        (s != NO_SLOT).then_some(s as usize * BLOCK_NODES + local)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bspline_weights_partition_unity_and_reproduce_linear_fields() {
        for f in [0.5f32, 0.7, 1.0, 1.3, 1.4999] {
            let w = bspline_weights(Vec3::splat(f));
            let sum = w[0].x + w[1].x + w[2].x;
            assert!((sum - 1.0).abs() < 1e-6, "f = {f}: {sum}");
            // Σ w_i (i − f) = 0: the weights reproduce the particle position.
            let first = w[0].x * (0.0 - f) + w[1].x * (1.0 - f) + w[2].x * (2.0 - f);
            assert!(first.abs() < 1e-6, "f = {f}: {first}");
        }
    }

    #[test]
    fn floor_i32_matches_the_standard_floor() {
        let mut v = -1e9f32;
        while v < 1e9 {
            for x in [v, -v, v * 0.999, v + 0.5, v - 0.5] {
                assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
            }
            v = if v.abs() < 1e-3 {
                1e-3
            } else if v < 0.0 {
                v * 0.93
            } else {
                v * 1.07
            };
        }
        for x in [0.0, -0.0, 0.3, -0.3, 0.999_999_9, -1.0, 8_388_607.5, -8_388_607.5, 16_777_217.0]
        {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
        }
        assert_eq!(floor_i32(f32::NAN), 0);
        assert_eq!(floor_i32(f32::INFINITY), i32::MAX);
        assert_eq!(floor_i32(f32::NEG_INFINITY), i32::MIN);
    }

    /// The quadratic B-spline reproduces linear functions: the weighted mean of a stencil's node
    /// coordinates is the particle's own, x/dx. So the weights belong to the base they are
    /// applied at, at the safe region's edges too, where the base is kept inside the grid.
    #[test]
    fn stencil_weights_reproduce_the_position_on_the_safe_edges() {
        let mut below_half = 0;
        for n in [16usize, 20, 64, 100, 200, 504] {
            for origin in [0.0f32, -0.3, -1.0, 0.7, -2.5, 13.1] {
                let mut g = GridSpec::cube(n, 1.0);
                g.origin = Vec3::splat(origin);
                let (lo, hi) = g.safe_bounds(0.0);
                let hi = hi - Vec3::splat(1e-4 * g.dx);
                for x in [lo, hi] {
                    let xg = (x - g.origin) / g.dx;
                    below_half += usize::from(xg.x < 0.5);
                    let (base, f) = g.stencil(x);
                    let inside = base.min_element() >= 0 && base.max_element() + 3 <= n as i32;
                    assert!(inside, "n {n}, origin {origin}: base {base}");
                    let w = bspline_weights(f);
                    let mean: Vec3 =
                        (0..3).map(|a| w[a] * (base.as_vec3() + Vec3::splat(a as f32))).sum();
                    let err = (mean - xg).abs().max_element();
                    assert!(
                        err < 1e-5 * xg.max_element().max(1.0),
                        "n {n}, origin {origin}: {mean} for {xg}"
                    );
                }
            }
        }
        // Some edges did round below x/dx = 0.5, where the unclamped base is −1.
        assert!(below_half > 0, "no case exercised the clamp");
    }

    #[test]
    fn stencil_stays_inside_for_safe_positions() {
        let g = GridSpec::cube(16, 1.0);
        let (lo, hi) = g.safe_bounds(0.0);
        for x in [lo, hi - Vec3::splat(1e-4)] {
            let (base, f) = g.stencil(x);
            assert!(base.min_element() >= 0 && base.max_element() + 2 <= 15, "{x} → {base}");
            assert!(f.min_element() >= 0.5 - 1e-4 && f.max_element() < 1.5 + 1e-4);
        }
        assert_eq!(g.node_of(g.index(3, 4, 5)), [3, 4, 5]);
    }

    #[test]
    fn sparse_grid_activates_and_forgets_blocks() {
        let spec = GridSpec::cube(10, 1.0);
        let mut g = SparseGrid::new(&spec);
        assert_eq!(g.blocks, [3, 3, 3]);
        let b = g.block_index([1, 2, 0]);
        assert_eq!(g.block_of(b), [1, 2, 0]);
        g.activate(b);
        g.activate(b);
        g.activate(g.block_index([0, 0, 0]));
        g.clear_active();
        assert_eq!(g.active.len(), 2);
        assert_eq!(g.nodes.len(), 2 * BLOCK_NODES);
        assert_eq!(g.node_index([4, 8, 1]), Some(1));
        assert_eq!(g.node_index([5, 10, 3]), Some((4 + 2) * 4 + 3));
        assert_eq!(g.node_index([3, 3, 3]), Some(BLOCK_NODES + 63));
        assert_eq!(g.node_index([9, 9, 9]), None);
        assert_eq!(g.node_index([0, 0, 12]), None, "block (0, 0, 3) is past the end");
        g.deactivate_all();
        assert_eq!(g.node_index([4, 8, 1]), None);
        assert!(g.active.is_empty());
    }
}
