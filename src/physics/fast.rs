//! The fast substep: the physics of [`solver::step_reference`](super::solver::step_reference),
//! parallel, deterministic and sparse.
//!
//! Design:
//! - **Sorting.** Particles are kept grouped by grid block ([`BLOCK`]³ cells, keyed by the
//!   block of the stencil base node `⌊x/dx − 0.5⌋`). The sort is a stable counting sort, so the
//!   order depends only on the previous order and the positions. The [`Particles`] arrays are
//!   reordered in place; `Particles::id` maps each particle back to its original index.
//! - **Lazy re-sorting.** A particle may drift up to one cell out of its block: every substep a
//!   check pass takes, for each block, the range of its particles' stencil bases, and only when a
//!   base leaves `[4b − 1, 4b + 4]` (or the particle count changes) are the particles re-sorted.
//!   A particle has to move a whole cell for that, so sorts are rare.
//! - **Checkpoints.** Which particles sit in a drifted block depends on when the last sort
//!   happened, which a fresh [`Workspace`] cannot know; and that changes the order of P2G's sums.
//!   [`canonicalize`] at a checkpoint boundary re-sorts so that a fresh workspace resuming from the
//!   saved [`SimState`] continues bit for bit as the workspace that never stopped.
//! - **P2G without atomics.** Each block scatters its particles, in array order, into a private
//!   8³-node window on the stack (nodes `[4b − 1, 4b + 6]` per axis), then adds the window into
//!   the grid. Blocks are coloured by the parity of their coordinates (8 colours). Two blocks of
//!   one colour differ by at least 2 in some coordinate, so their windows are disjoint: the blocks
//!   of a colour run in parallel, and every grid node receives its contributions in a fixed order
//!   (colour by colour, block by block). Results are bit-identical for any thread count.
//! - **Sparse grid.** Only the blocks within reach of some particle are allocated, cleared and
//!   updated ([`SparseGrid`]); the dense domain is never swept.
//! - **G2P** gathers through the same per-block window, all blocks in parallel.
//! - **One stencil per particle.** The check pass stores each particle's fractional offset and
//!   window position; P2G and G2P reuse them (positions do not change in between).
//! - **Stress.** Fixed-corotated particles take their SVD [`svd::LANES`] at a time on SIMD lanes
//!   ([`svd::svd3_lanes`], equal to `svd3` lane by lane); other models call
//!   [`material::project_and_stress`].
//! - **Scratch.** Each block's node window lives on its task's stack (8 KiB), so there is no
//!   per-thread heap scratch; the workspace holds the grid, the bins and the sort buffers.
//! - **Wide kernels.** The per-block kernels are compiled twice, for the baseline target and for
//!   AVX2, and picked at run time. No FMA contraction is allowed in Rust, so both give the same
//!   bits; a test checks it.
//!
//! Per particle and node the arithmetic is the reference's, in the same order; only the order in
//! which contributions are summed into a node (and G2P's factored sums) differ, so the two agree to
//! round-off.

use glam::{IVec3, Mat3, Mat3A, Vec3, Vec3A, Vec4};

use super::Particles;
use super::boundary;
use super::grid::{BLOCK, BLOCK_NODES, GridSpec, SparseGrid, SparseIndex, bspline_weights};
use super::material::{self, Material, Model, PlasticState};
use super::solver::{SimParams, SimState, StepStats, rpic, without_outward_velocity};
use crate::math::svd::{self, LANES, Mat3Lanes};

/// Side of a block's node window: the block plus one node before and three after (a particle
/// drifted one cell out reaches 4b − 1 … 4b + 6).
const WIN: usize = BLOCK + 4;
const WIN3: usize = WIN * WIN * WIN;
/// Offsets in a window of the 3×3×3 stencil: a·WIN² + b·WIN + c.
const SPAN: usize = 2 * WIN * WIN + 2 * WIN + 3;
/// Stencil bases may lie this many cells before a block (and WIN − 3 − DRIFT past its start).
const DRIFT: i32 = 1;
/// Below this many particles a task is not split further.
const SPLIT_PARTICLES: u32 = 1024;

/// One non-empty particle block: its particles are `start..end` in the sorted arrays.
#[derive(Debug, Clone, Copy, Default)]
struct Bin {
    /// Block coordinates.
    coord: [i32; 3],
    start: u32,
    end: u32,
    /// Smallest and largest stencil base of its particles (set by the check pass).
    lo: [i32; 3],
    hi: [i32; 3],
}

impl Bin {
    /// First node of the block's window.
    fn origin(&self) -> IVec3 {
        IVec3::from(self.coord) * BLOCK as i32 - IVec3::splat(DRIFT)
    }

    /// Whether stencil base `base` may stay in this block: its 3×3×3 stencil then lies in the
    /// window.
    #[inline]
    fn fits(&self, base: IVec3) -> bool {
        let d = base - IVec3::from(self.coord) * BLOCK as i32;
        d.cmpge(IVec3::splat(-DRIFT)).all() && d.cmple(IVec3::splat(WIN as i32 - 3 - DRIFT)).all()
    }

    /// Whether every stencil base (as the last check pass found them) lies in the block itself,
    /// so a sort would put all of the bin's particles back in it.
    fn exact(&self) -> bool {
        let first = IVec3::from(self.coord) * BLOCK as i32;
        IVec3::from(self.lo).cmpge(first).all()
            && IVec3::from(self.hi).cmplt(first + BLOCK as i32).all()
    }

    fn colour(&self) -> usize {
        (self.coord[0] & 1) as usize
            | ((self.coord[1] & 1) as usize) << 1
            | ((self.coord[2] & 1) as usize) << 2
    }

    fn len(&self) -> u32 {
        self.end - self.start
    }
}

/// A particle's stencil as the check pass computes it for P2G and G2P: the fractional offset
/// f = x/dx − base and the position of the base node in its block's window.
#[derive(Debug, Clone, Copy, Default)]
struct Stencil {
    fx: Vec3,
    at: u32,
}

/// Reusable buffers of [`step`]: the sparse grid, the particle bins and the sort scratch. After
/// the first substeps it allocates nothing.
#[derive(Debug, Clone)]
pub struct Workspace {
    spec: GridSpec,
    grid: SparseGrid,
    bins: Vec<Bin>,
    /// Bin indices by colour, each ascending.
    colours: [Vec<u32>; 8],
    /// All bin indices, ascending.
    all: Vec<u32>,
    /// `bins` describe the particle arrays of `sorted_len` particles.
    sorted: bool,
    sorted_len: usize,
    /// Set by [`canonicalize`]: the next check keeps the bins only if every particle is still in
    /// its own block, the one case where a fresh workspace's sort would rebuild the same bins.
    canonical: bool,
    /// Per particle (sorted order), from the check pass.
    stencils: Vec<Stencil>,
    keys: Vec<u32>,
    counts: Vec<u32>,
    perm: Vec<u32>,
    /// Sorts so far, and the seconds they took.
    pub sorts: u64,
    pub sort_seconds: f64,
}

impl Workspace {
    pub fn new(params: &SimParams) -> Self {
        Self {
            spec: params.grid,
            grid: SparseGrid::new(&params.grid),
            bins: Vec::new(),
            colours: Default::default(),
            all: Vec::new(),
            sorted: false,
            sorted_len: 0,
            canonical: false,
            stencils: Vec::new(),
            keys: Vec::new(),
            counts: Vec::new(),
            perm: Vec::new(),
            sorts: 0,
            sort_seconds: 0.0,
        }
    }

    /// Bytes held (capacities), for memory reports.
    pub fn bytes(&self) -> usize {
        self.grid.bytes()
            + self.bins.capacity() * std::mem::size_of::<Bin>()
            + self.colours.iter().map(|c| c.capacity() * 4).sum::<usize>()
            + self.all.capacity() * 4
            + self.stencils.capacity() * std::mem::size_of::<Stencil>()
            + (self.keys.capacity() + self.counts.capacity() + self.perm.capacity()) * 4
    }

    /// Grid blocks active in the last substep.
    pub fn active_blocks(&self) -> usize {
        self.grid.active.len()
    }

    /// Non-empty particle blocks.
    pub fn particle_blocks(&self) -> usize {
        self.bins.len()
    }
}

/// One substep: particle conditions, return mapping and stress, P2G, grid update (gravity,
/// damping, grid conditions), G2P with RPIC, F update, advection and clamping to the grid's safe
/// region — the reference's physics. The particle arrays come back reordered by grid block; use
/// `Particles::id` for the original index.
///
/// # Panics
/// If the particle arrays differ in length, or a material index is out of range.
pub fn step(state: &mut SimState, params: &SimParams, work: &mut Workspace) -> StepStats {
    if work.spec != params.grid {
        *work = Workspace::new(params);
    }
    let dt = params.dt;
    let time = state.time as f32;
    let p = &mut state.particles;
    check_lengths(p);
    let mut stats = StepStats::default();
    boundary::apply_particles(&params.particle_boundaries, p, time, dt);
    let (clamped, sorted) = work.prepare(p);
    stats.clamped += clamped;
    stats.sorted = sorted;
    if !p.is_empty() {
        work.activate();
        p2g(p, params, work);
        grid_update(params, &mut work.grid, time);
        let g = g2p(p, params, work);
        stats.clamped += g.clamped;
        stats.non_finite = g.non_finite;
        stats.max_speed = g.max_speed;
    }
    state.time += dt as f64;
    state.substep += 1;
    stats
}

/// Puts the particles and the workspace in the canonical form of a checkpoint boundary: a full
/// stable re-sort by grid block of the current positions, with bins that match. Call it between
/// substeps, before saving `state`.
///
/// Afterwards the next [`step`] with `work` gives bit for bit what it gives with a fresh
/// `Workspace::new(params)` on a copy of `state` (which sorts on its first step), and so do all
/// later steps: a run resumed from the saved state matches the run that never stopped. Runs meant
/// to match must canonicalize at the same substeps, since the sort changes the order of P2G's sums.
///
/// It only reorders the particle arrays (ids and all); no value changes. Its cost is one sort,
/// which `work.sorts` and `work.sort_seconds` count.
///
/// # Panics
/// If the particle arrays differ in length.
pub fn canonicalize(state: &mut SimState, params: &SimParams, work: &mut Workspace) {
    if work.spec != params.grid {
        *work = Workspace::new(params);
    }
    let p = &mut state.particles;
    check_lengths(p);
    work.sort(p);
    work.canonical = true;
}

/// Every array must have one entry per particle; ids missing (a `Particles` filled without
/// `push`) are taken to be the current order.
fn check_lengths(p: &mut Particles) {
    let n = p.x.len();
    if p.id.is_empty() {
        p.id.extend(0..n as u32);
    }
    let lens = [
        p.v.len(),
        p.c.len(),
        p.f.len(),
        p.plastic.len(),
        p.volume0.len(),
        p.mass.len(),
        p.material.len(),
        p.id.len(),
    ];
    assert!(
        lens.iter().all(|&l| l == n),
        "particle arrays differ in length: {n} positions, {lens:?}"
    );
}

/// The upper clamp of the safe region, as the reference applies it.
#[inline]
fn safe_region(spec: &GridSpec) -> (Vec3, Vec3) {
    let (lo, hi) = spec.safe_bounds(0.0);
    (lo, hi - Vec3::splat(1e-4 * spec.dx))
}

/// Outcome of the check pass over one bin.
#[derive(Debug, Clone, Copy, Default)]
struct Check {
    /// Some particle is non-finite or outside the safe region.
    unsafe_position: bool,
    /// Some particle's stencil left the bin's window.
    drifted: bool,
}

impl Check {
    fn or(self, o: Check) -> Check {
        Check {
            unsafe_position: self.unsafe_position | o.unsafe_position,
            drifted: self.drifted | o.drifted,
        }
    }
}

impl Workspace {
    /// Makes positions safe and the bins valid for the current positions (re-sorting when
    /// needed), with each bin's range of stencil bases. Returns the positions clamped and whether
    /// it sorted.
    fn prepare(&mut self, p: &mut Particles) -> (usize, bool) {
        let spec = self.spec;
        let (lo, hi) = safe_region(&spec);
        let mut clamped = 0;
        if self.sorted && self.sorted_len == p.len() {
            let x = &p.x;
            let task = |bin: &mut Bin, sten: &mut [Stencil]| {
                check_bin(bin, &x[bin.start as usize..bin.end as usize], sten, &spec, lo, hi)
            };
            let check = for_bins_mut(&mut self.bins, 0, &mut self.stencils[..], &task);
            // After `canonicalize`, a fresh workspace would sort: keeping the bins is the same
            // only when that sort is the identity, i.e. no particle left its own block.
            let exact = !self.canonical || self.bins.iter().all(Bin::exact);
            self.canonical = false;
            if !check.unsafe_position && !check.drifted && exact {
                return (0, false);
            }
            if check.unsafe_position {
                clamped += clamp_positions(&mut p.x, lo, hi);
            }
        } else {
            clamped += clamp_positions(&mut p.x, lo, hi);
        }
        self.sort(p);
        (clamped, true)
    }

    /// Counting sort of the particles by block; rebuilds bins, colours and base ranges.
    fn sort(&mut self, p: &mut Particles) {
        let started = std::time::Instant::now();
        let spec = self.spec;
        let n = p.len();
        let blocks = self.grid.blocks;
        let block_count = blocks[0] * blocks[1] * blocks[2];
        self.keys.clear();
        self.keys.extend(p.x.iter().map(|&x| {
            let b = base_of(&spec, x).as_uvec3() / BLOCK as u32;
            ((b.x as usize * blocks[1] + b.y as usize) * blocks[2] + b.z as usize) as u32
        }));
        self.counts.clear();
        self.counts.resize(block_count, 0);
        for &k in &self.keys {
            self.counts[k as usize] += 1;
        }
        self.bins.clear();
        let mut offset = 0u32;
        for (b, count) in self.counts.iter_mut().enumerate() {
            let c = *count;
            if c > 0 {
                let [i, j, k] = self.grid.block_of(b);
                self.bins.push(Bin {
                    coord: [i as i32, j as i32, k as i32],
                    start: offset,
                    end: offset + c,
                    ..Bin::default()
                });
            }
            // From here on the count holds the next free position of the block.
            *count = offset;
            offset += c;
        }
        self.perm.clear();
        self.perm.resize(n, 0);
        for (i, &k) in self.keys.iter().enumerate() {
            let dst = &mut self.counts[k as usize];
            self.perm[*dst as usize] = i as u32;
            *dst += 1;
        }
        permute(&mut self.perm, p);
        for c in &mut self.colours {
            c.clear();
        }
        for (i, bin) in self.bins.iter().enumerate() {
            self.colours[bin.colour()].push(i as u32);
        }
        self.all.clear();
        self.all.extend(0..self.bins.len() as u32);
        let (lo, hi) = safe_region(&spec);
        self.stencils.clear();
        self.stencils.resize(n, Stencil::default());
        let x = &p.x;
        let task = |bin: &mut Bin, sten: &mut [Stencil]| {
            check_bin(bin, &x[bin.start as usize..bin.end as usize], sten, &spec, lo, hi)
        };
        let check = for_bins_mut(&mut self.bins, 0, &mut self.stencils[..], &task);
        // `canonicalize` sorts without clamping first; the next substep clamps and re-sorts.
        debug_assert!(!check.drifted);
        self.sorted = true;
        self.sorted_len = n;
        self.canonical = false;
        self.sorts += 1;
        self.sort_seconds += started.elapsed().as_secs_f64();
    }

    /// Activates the grid blocks the particles' stencils reach, and zeroes them.
    fn activate(&mut self) {
        let grid = &mut self.grid;
        grid.deactivate_all();
        for bin in &self.bins {
            let b0 = IVec3::from(bin.lo) / BLOCK as i32;
            let b1 = (IVec3::from(bin.hi) + 2) / BLOCK as i32;
            for i in b0.x..=b1.x {
                for j in b0.y..=b1.y {
                    for k in b0.z..=b1.z {
                        let b = grid.block_index([i as usize, j as usize, k as usize]);
                        grid.activate(b);
                    }
                }
            }
        }
        grid.clear_active();
    }
}

/// Stencil base of a position.
#[inline]
fn base_of(spec: &GridSpec, x: Vec3) -> IVec3 {
    spec.stencil(x).0
}

/// Checks one bin's particles and records their range of stencil bases.
fn check_bin(
    bin: &mut Bin,
    x: &[Vec3],
    sten: &mut [Stencil],
    spec: &GridSpec,
    lo: Vec3,
    hi: Vec3,
) -> Check {
    #[cfg(target_arch = "x86_64")]
    if svd::avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { check_bin_avx2(bin, x, sten, spec, lo, hi) };
    }
    check_bin_body(bin, x, sten, spec, lo, hi)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn check_bin_avx2(
    bin: &mut Bin,
    x: &[Vec3],
    sten: &mut [Stencil],
    spec: &GridSpec,
    lo: Vec3,
    hi: Vec3,
) -> Check {
    check_bin_body(bin, x, sten, spec, lo, hi)
}

#[inline(always)]
fn check_bin_body(
    bin: &mut Bin,
    x: &[Vec3],
    sten: &mut [Stencil],
    spec: &GridSpec,
    lo: Vec3,
    hi: Vec3,
) -> Check {
    let mut check = Check::default();
    let (mut bmin, mut bmax) = (IVec3::MAX, IVec3::MIN);
    let origin = bin.origin();
    for (&x, sten) in x.iter().zip(sten) {
        // NaN fails both comparisons.
        if !(x.cmpge(lo).all() && x.cmple(hi).all()) {
            check.unsafe_position = true;
        }
        let (base, fx) = spec.stencil(x);
        bmin = bmin.min(base);
        bmax = bmax.max(base);
        // Meaningful only when the bin fits (else the particles are re-sorted and this redone).
        let lb = (base - origin).as_uvec3();
        let at = (lb.x.wrapping_mul(WIN as u32).wrapping_add(lb.y))
            .wrapping_mul(WIN as u32)
            .wrapping_add(lb.z);
        *sten = Stencil { fx, at };
    }
    check.drifted = !(bin.fits(bmin) && bin.fits(bmax));
    bin.lo = bmin.to_array();
    bin.hi = bmax.to_array();
    check
}

/// Clamps positions to the safe region as the reference does after advection (a NaN coordinate
/// goes to the low bound); returns how many moved.
fn clamp_positions(x: &mut [Vec3], lo: Vec3, hi: Vec3) -> usize {
    let mut moved = 0;
    for x in x {
        let c = x.clamp(lo, hi);
        if c != *x {
            moved += 1;
            *x = c;
        }
    }
    moved
}

/// Reorders every particle array in place so that new position j holds old particle `perm[j]`
/// (following the permutation's cycles; `perm` is consumed).
fn permute(perm: &mut [u32], p: &mut Particles) {
    // Listing every field (no `..`) makes a new field a compile error here, not a silent bug.
    let Particles { x, v, c, f, plastic, volume0, mass, material, id } = p;
    for start in 0..perm.len() {
        if perm[start] as usize == start {
            continue;
        }
        let tmp = (
            x[start],
            v[start],
            c[start],
            f[start],
            plastic[start],
            volume0[start],
            mass[start],
            material[start],
            id[start],
        );
        let mut j = start;
        loop {
            let k = perm[j] as usize;
            perm[j] = j as u32;
            if k == start {
                (x[j], v[j], c[j], f[j], plastic[j], volume0[j], mass[j], material[j], id[j]) = tmp;
                break;
            }
            x[j] = x[k];
            v[j] = v[k];
            c[j] = c[k];
            f[j] = f[k];
            plastic[j] = plastic[k];
            volume0[j] = volume0[k];
            mass[j] = mass[k];
            material[j] = material[k];
            id[j] = id[k];
            j = k;
        }
    }
}

/// Mutable per-particle data that splits at a particle index, so parallel tasks over disjoint
/// bins get disjoint slices.
trait Split: Sized + Send {
    fn split_at(self, mid: usize) -> (Self, Self);
}

impl<T: Send> Split for &mut [T] {
    fn split_at(self, mid: usize) -> (Self, Self) {
        self.split_at_mut(mid)
    }
}

impl<A: Split, B: Split> Split for (A, B) {
    fn split_at(self, mid: usize) -> (Self, Self) {
        let (a0, a1) = self.0.split_at(mid);
        let (b0, b1) = self.1.split_at(mid);
        ((a0, b0), (a1, b1))
    }
}

/// Runs `task` on every bin of `list` (ascending, disjoint particle ranges) with the part of
/// `data` covering that bin's particles; `data` starts at particle `offset`. Bins run in parallel;
/// the results are combined in a fixed tree, so exact reductions are deterministic.
fn for_bins<D, R, F>(bins: &[Bin], list: &[u32], offset: u32, data: D, task: &F) -> R
where
    D: Split,
    R: Combine,
    F: Fn(&Bin, D) -> R + Sync,
{
    let particles = match (list.first(), list.last()) {
        (Some(&a), Some(&b)) => bins[b as usize].end - bins[a as usize].start,
        _ => 0,
    };
    if list.len() > 1 && particles > SPLIT_PARTICLES {
        let mid = list.len() / 2;
        let at = bins[list[mid] as usize].start;
        let (left, right) = data.split_at((at - offset) as usize);
        let (a, b) = rayon::join(
            || for_bins(bins, &list[..mid], offset, left, task),
            || for_bins(bins, &list[mid..], at, right, task),
        );
        return a.combine(b);
    }
    let mut result = R::default();
    let (mut data, mut offset) = (data, offset);
    for &b in list {
        let bin = &bins[b as usize];
        let (_, rest) = data.split_at((bin.start - offset) as usize);
        let (mine, rest) = rest.split_at(bin.len() as usize);
        result = result.combine(task(bin, mine));
        data = rest;
        offset = bin.end;
    }
    result
}

/// [`for_bins`] over all bins, contiguous and in order, with the bins themselves mutable.
fn for_bins_mut<D, R, F>(bins: &mut [Bin], offset: u32, data: D, task: &F) -> R
where
    D: Split,
    R: Combine,
    F: Fn(&mut Bin, D) -> R + Sync,
{
    let particles = match (bins.first(), bins.last()) {
        (Some(a), Some(b)) => b.end - a.start,
        _ => 0,
    };
    if bins.len() > 1 && particles > SPLIT_PARTICLES {
        let mid = bins.len() / 2;
        let at = bins[mid].start;
        let (left, right) = data.split_at((at - offset) as usize);
        let (lb, rb) = bins.split_at_mut(mid);
        let (a, b) = rayon::join(
            || for_bins_mut(lb, offset, left, task),
            || for_bins_mut(rb, at, right, task),
        );
        return a.combine(b);
    }
    let mut result = R::default();
    let (mut data, mut offset) = (data, offset);
    for bin in bins {
        let (_, rest) = data.split_at((bin.start - offset) as usize);
        let (mine, rest) = rest.split_at(bin.len() as usize);
        offset = bin.end;
        result = result.combine(task(bin, mine));
        data = rest;
    }
    result
}

/// An exact, associative reduction.
trait Combine: Default + Send {
    fn combine(self, other: Self) -> Self;
}

impl Combine for () {
    fn combine(self, _: ()) {}
}

impl Combine for Check {
    fn combine(self, o: Check) -> Check {
        self.or(o)
    }
}

/// What G2P reports.
#[derive(Debug, Clone, Copy, Default)]
struct G2pStats {
    clamped: usize,
    non_finite: usize,
    max_speed: f32,
}

impl Combine for G2pStats {
    fn combine(self, o: Self) -> Self {
        G2pStats {
            clamped: self.clamped + o.clamped,
            non_finite: self.non_finite + o.non_finite,
            max_speed: self.max_speed.max(o.max_speed),
        }
    }
}

/// The grid's nodes, written by the P2G tasks of one colour at once.
struct SharedNodes<'a> {
    ptr: *mut Vec4,
    len: usize,
    _nodes: std::marker::PhantomData<&'a mut [Vec4]>,
}

// SAFETY: tasks write disjoint nodes (see `add`); the pointer comes from a `&mut [Vec4]` that
// outlives the struct.
unsafe impl Send for SharedNodes<'_> {}
unsafe impl Sync for SharedNodes<'_> {}

impl<'a> SharedNodes<'a> {
    fn new(nodes: &'a mut [Vec4]) -> Self {
        Self { ptr: nodes.as_mut_ptr(), len: nodes.len(), _nodes: std::marker::PhantomData }
    }

    /// Adds `v` to node `i`.
    ///
    /// # Safety
    /// No other thread may access node `i` during the call. P2G guarantees it: a task writes only
    /// inside its block's window (asserted in `flush`), the windows of blocks of one colour are
    /// disjoint, and colours run one after another.
    #[inline]
    unsafe fn add(&self, i: usize, v: Vec4) {
        assert!(i < self.len, "grid node {i} out of {}", self.len);
        // SAFETY: in bounds (just checked) and unaliased (the caller's contract).
        unsafe { *self.ptr.add(i) += v };
    }
}

/// Read-only particle data P2G needs (the full arrays; tasks index their bin's range).
struct P2gInput<'a> {
    sten: &'a [Stencil],
    v: &'a [Vec3],
    c: &'a [Mat3],
    volume0: &'a [f32],
    mass: &'a [f32],
    material: &'a [u32],
}

fn p2g(p: &mut Particles, params: &SimParams, work: &mut Workspace) {
    let Particles { v, c, f, plastic, volume0, mass, material, .. } = p;
    let Workspace { grid, bins, colours, stencils, .. } = work;
    let input = P2gInput { sten: stencils, v, c, volume0, mass, material };
    let (index, nodes) = grid.split_mut();
    let nodes = SharedNodes::new(nodes);
    for colour in colours.iter() {
        let task = |bin: &Bin, (f, plastic): (&mut [Mat3], &mut [PlasticState])| {
            p2g_bin(bin, &input, f, plastic, params, &index, &nodes);
        };
        for_bins(bins, colour, 0, (&mut f[..], &mut plastic[..]), &task);
    }
}

/// Return mapping, stress and scatter of one bin's particles, then its window into the grid.
fn p2g_bin(
    bin: &Bin,
    input: &P2gInput,
    f: &mut [Mat3],
    plastic: &mut [PlasticState],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &SharedNodes,
) {
    #[cfg(target_arch = "x86_64")]
    if svd::avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { p2g_bin_avx2(bin, input, f, plastic, params, index, nodes) };
    }
    p2g_bin_body(bin, input, f, plastic, params, index, nodes)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn p2g_bin_avx2(
    bin: &Bin,
    input: &P2gInput,
    f: &mut [Mat3],
    plastic: &mut [PlasticState],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &SharedNodes,
) {
    p2g_bin_body(bin, input, f, plastic, params, index, nodes)
}

#[inline(always)]
fn p2g_bin_body(
    bin: &Bin,
    input: &P2gInput,
    f: &mut [Mat3],
    plastic: &mut [PlasticState],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &SharedNodes,
) {
    let spec = &params.grid;
    let (dt, dx) = (params.dt, spec.dx);
    let inv_dx = 1.0 / dx;
    let range = bin.start as usize..bin.end as usize;
    let (sten, v, c) =
        (&input.sten[range.clone()], &input.v[range.clone()], &input.c[range.clone()]);
    let (volume0, mass) = (&input.volume0[range.clone()], &input.mass[range.clone()]);
    let material = &input.material[range];
    let mut win = [Vec4::ZERO; WIN3];
    let mut tau = [Mat3::ZERO; LANES];
    let mut start = 0;
    while start < sten.len() {
        let end = (start + LANES).min(sten.len());
        stresses(
            &params.materials,
            &material[start..end],
            &mut f[start..end],
            &mut plastic[start..end],
            dt,
            &mut tau[..end - start],
        );
        for (l, i) in (start..end).enumerate() {
            let Stencil { fx, at } = sten[i];
            let w = bspline_weights(fx);
            let m = mass[i];
            // The transfer carries the RPIC-damped C; the stored C stays the velocity gradient.
            let affine = m * rpic(c[i], params.rpic_damping)
                - (dt * volume0[i] * 4.0 * inv_dx * inv_dx) * tau[l];
            let mv = (m * v[i]).extend(m);
            // affine · dpos, split per axis as the reference's Mat3 × Vec3 evaluates it.
            let axis = |col: Vec3, k: usize| {
                [0, 1, 2].map(|a| (col * ((a as f32 - fx[k]) * dx)).extend(0.0))
            };
            let (ax, ay, az) =
                (axis(affine.x_axis, 0), axis(affine.y_axis, 1), axis(affine.z_axis, 2));
            let at = at as usize;
            let s = &mut win[at..at + SPAN];
            for a in 0..3 {
                for b in 0..3 {
                    let wab = w[a].x * w[b].y;
                    let t = ax[a] + ay[b];
                    let row = &mut s[(a * WIN + b) * WIN..(a * WIN + b) * WIN + 3];
                    for (cz, node) in row.iter_mut().enumerate() {
                        let weight = wab * w[cz].z;
                        *node += weight * (mv + (t + az[cz]));
                    }
                }
            }
        }
        start = end;
    }
    flush(bin, &win, index, nodes);
}

/// Adds a bin's window into the grid, over the nodes its particles reach.
fn flush(bin: &Bin, win: &[Vec4; WIN3], index: &SparseIndex, nodes: &SharedNodes) {
    let origin = bin.origin();
    let (lo, hi) = (IVec3::from(bin.lo), IVec3::from(bin.hi) + 2);
    // The disjointness `SharedNodes::add` relies on: every node written lies in this window.
    assert!(
        lo.cmpge(origin).all() && hi.cmplt(origin + WIN as i32).all(),
        "particles outside their block's window"
    );
    for i in lo.x..=hi.x {
        for j in lo.y..=hi.y {
            let row = (((i - origin.x) as usize * WIN) + (j - origin.y) as usize) * WIN;
            for k in lo.z..=hi.z {
                let node = [i as usize, j as usize, k as usize];
                let n = index.node_index(node).expect("an active block holds every reached node");
                // SAFETY: `node` is in this bin's window (asserted above); see `SharedNodes::add`.
                unsafe { nodes.add(n, win[row + (k - origin.z) as usize]) };
            }
        }
    }
}

/// Return mapping and Kirchhoff stress of up to [`LANES`] particles.
#[inline(always)]
fn stresses(
    materials: &[Material],
    material: &[u32],
    f: &mut [Mat3],
    plastic: &mut [PlasticState],
    dt: f32,
    tau: &mut [Mat3],
) {
    let mut batched = [false; LANES];
    let mut lanes: Mat3Lanes = [[[0.0; LANES]; 3]; 3];
    for l in 0..f.len() {
        let mat = &materials[material[l] as usize];
        if mat.model == Model::FixedCorotated {
            // Elastic: the return mapping is the identity (`fixed_corotated_has_no_plasticity`
            // checks it against `material::return_mapping`), and the call would cost more
            // than the transfer of the matrix it returns unchanged.
            batched[l] = true;
        } else {
            (f[l], tau[l]) = material::project_and_stress(mat, f[l], &mut plastic[l], dt);
        }
    }
    if !batched.contains(&true) {
        return;
    }
    for (l, fl) in f.iter().enumerate() {
        let m = if batched[l] { *fl } else { Mat3::IDENTITY };
        for (col, src) in lanes.iter_mut().zip([m.x_axis, m.y_axis, m.z_axis]) {
            col[0][l] = src.x;
            col[1][l] = src.y;
            col[2][l] = src.z;
        }
    }
    for l in f.len()..LANES {
        for (c, col) in lanes.iter_mut().enumerate() {
            col[c][l] = 1.0;
        }
    }
    let s = svd::svd3_lanes(&lanes);
    let (mut mu, mut lambda) = ([0.0f64; LANES], [0.0f64; LANES]);
    for l in 0..f.len() {
        let mat = &materials[material[l] as usize];
        (mu[l], lambda[l]) = (mat.mu as f64, mat.lambda as f64);
    }
    let t = fixed_corotated_stress(&mu, &lambda, &s);
    for l in 0..f.len() {
        if batched[l] {
            let e = |c: usize| Vec3::new(t[c][0][l], t[c][1][l], t[c][2][l]);
            tau[l] = Mat3::from_cols(e(0), e(1), e(2));
        }
    }
}

/// Fixed-corotated Kirchhoff stresses from the SVDs of F, on lanes, operation for operation as
/// `material::kirchhoff_stress` computes them (`fixed_corotated_principal` in f64, clamped, then
/// `rotate_diagonal`); the test `fixed_corotated_stress_matches_material` keeps the two equal.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // indexed lane loops vectorise reliably
fn fixed_corotated_stress(
    mu: &[f64; LANES],
    lambda: &[f64; LANES],
    s: &svd::SvdLanes,
) -> Mat3Lanes {
    let mut d = [[0.0f32; LANES]; 3];
    for l in 0..LANES {
        let sig = [0, 1, 2].map(|k| s.sigma[k][l] as f64);
        let j = sig[0] * sig[1] * sig[2];
        let p = lambda[l] * j * (j - 1.0);
        for k in 0..3 {
            let t = 2.0 * mu[l] * (sig[k] - 1.0) * sig[k] + p;
            // DVec3::clamp: f64::max (NaN gives the bound), then f64::min.
            let t = if t >= -1e30 { t } else { -1e30 };
            d[k][l] = (if t > 1e30 { 1e30 } else { t }) as f32;
        }
    }
    // τ_ij = Σ_k U_ik U_jk d_k, summed k = 0, 1, 2 as rotate_diagonal does; u[col][row].
    let u = &s.u;
    let mut tau = [[[0.0f32; LANES]; 3]; 3];
    for l in 0..LANES {
        for i in 0..3 {
            for jj in i..3 {
                let e = u[0][i][l] * u[0][jj][l] * d[0][l]
                    + u[1][i][l] * u[1][jj][l] * d[1][l]
                    + u[2][i][l] * u[2][jj][l] * d[2][l];
                tau[jj][i][l] = e;
                tau[i][jj][l] = e;
            }
        }
    }
    tau
}

/// Momentum to velocity, gravity, damping and grid conditions on every active node with mass.
fn grid_update(params: &SimParams, grid: &mut SparseGrid, time: f32) {
    use rayon::prelude::*;
    let spec = &params.grid;
    let dt = params.dt;
    let (index, nodes) = grid.split_mut();
    let active = index.active();
    nodes.par_chunks_mut(BLOCK_NODES).zip(active.par_iter()).with_min_len(4).for_each(
        |(block, &b)| {
            let first = index.block_of(b as usize).map(|c| c * BLOCK);
            for (local, node) in block.iter_mut().enumerate() {
                let m = node.w;
                if m <= 0.0 {
                    continue;
                }
                let at = [
                    first[0] + local / (BLOCK * BLOCK),
                    first[1] + (local / BLOCK) % BLOCK,
                    first[2] + local % BLOCK,
                ];
                let mut v = node.truncate() / m + dt * params.gravity;
                v *= params.grid_velocity_damping;
                boundary::apply_grid(&params.grid_boundaries, spec, at, time, &mut v);
                *node = v.extend(m);
            }
        },
    );
}

/// The particle arrays G2P writes: x, v, C and F.
type G2pData<'a> = ((&'a mut [Vec3], &'a mut [Vec3]), (&'a mut [Mat3], &'a mut [Mat3]));

fn g2p(p: &mut Particles, params: &SimParams, work: &Workspace) -> G2pStats {
    let Particles { x, v, c, f, .. } = p;
    let index = work.grid.index();
    let nodes = &work.grid.nodes;
    let stencils = &work.stencils;
    let task = |bin: &Bin, ((x, v), (c, f)): G2pData| {
        let sten = &stencils[bin.start as usize..bin.end as usize];
        g2p_bin(bin, sten, x, v, c, f, params, &index, nodes)
    };
    for_bins(&work.bins, &work.all, 0, ((&mut x[..], &mut v[..]), (&mut c[..], &mut f[..])), &task)
}

/// Gather, RPIC, F update, advection and clamping for one bin's particles.
#[allow(clippy::too_many_arguments)]
fn g2p_bin(
    bin: &Bin,
    sten: &[Stencil],
    x: &mut [Vec3],
    v: &mut [Vec3],
    c: &mut [Mat3],
    f: &mut [Mat3],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &[Vec4],
) -> G2pStats {
    #[cfg(target_arch = "x86_64")]
    if svd::avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { g2p_bin_avx2(bin, sten, x, v, c, f, params, index, nodes) };
    }
    g2p_bin_body(bin, sten, x, v, c, f, params, index, nodes)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn g2p_bin_avx2(
    bin: &Bin,
    sten: &[Stencil],
    x: &mut [Vec3],
    v: &mut [Vec3],
    c: &mut [Mat3],
    f: &mut [Mat3],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &[Vec4],
) -> G2pStats {
    g2p_bin_body(bin, sten, x, v, c, f, params, index, nodes)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn g2p_bin_body(
    bin: &Bin,
    sten: &[Stencil],
    x: &mut [Vec3],
    v: &mut [Vec3],
    c: &mut [Mat3],
    f: &mut [Mat3],
    params: &SimParams,
    index: &SparseIndex,
    nodes: &[Vec4],
) -> G2pStats {
    let spec = &params.grid;
    let dt = params.dt;
    let inv_dx = 1.0 / spec.dx;
    let origin = bin.origin();
    let mut win = [Vec4::ZERO; WIN3];
    let (lo, hi) = (IVec3::from(bin.lo), IVec3::from(bin.hi) + 2);
    for i in lo.x..=hi.x {
        for j in lo.y..=hi.y {
            let row = (((i - origin.x) as usize * WIN) + (j - origin.y) as usize) * WIN;
            for k in lo.z..=hi.z {
                let n = index.node_index([i as usize, j as usize, k as usize]);
                win[row + (k - origin.z) as usize] = nodes[n.expect("active node")];
            }
        }
    }
    let (safe_lo, safe_hi) = safe_region(spec);
    let mut stats = G2pStats::default();
    for i in 0..x.len() {
        let Stencil { fx, at } = sten[i];
        let w = bspline_weights(fx);
        let d = [0, 1, 2].map(|a| Vec3::splat(a as f32) - fx);
        let at = at as usize;
        let s = &win[at..at + SPAN];
        // Σ w v and Σ w v (xᵢ − x)ᵀ, factored axis by axis.
        let (mut vel, mut cx, mut cy, mut cz) = (Vec4::ZERO, Vec4::ZERO, Vec4::ZERO, Vec4::ZERO);
        for a in 0..3 {
            let (mut ua, mut uy, mut uz) = (Vec4::ZERO, Vec4::ZERO, Vec4::ZERO);
            for b in 0..3 {
                let row = &s[(a * WIN + b) * WIN..(a * WIN + b) * WIN + 3];
                let t = row[0] * w[0].z + row[1] * w[1].z + row[2] * w[2].z;
                let tz = row[0] * (w[0].z * d[0].z)
                    + row[1] * (w[1].z * d[1].z)
                    + row[2] * (w[2].z * d[2].z);
                ua += t * w[b].y;
                uy += t * (w[b].y * d[b].y);
                uz += tz * w[b].y;
            }
            vel += ua * w[a].x;
            cx += ua * (w[a].x * d[a].x);
            cy += uy * w[a].x;
            cz += uz * w[a].x;
        }
        let k = 4.0 * inv_dx;
        // The velocity gradient ∇v: F and the kinematics use it as it is; only the next P2G
        // transfer damps it (RPIC), as the official code does.
        let cm = Mat3::from_cols(cx.truncate() * k, cy.truncate() * k, cz.truncate() * k);
        let mut vel = vel.truncate();
        c[i] = cm;
        // Mat3A evaluates the product in the same order as Mat3, on SIMD lanes.
        let fa = (Mat3A::IDENTITY + dt * Mat3A::from(cm)) * Mat3A::from(f[i]);
        f[i] = Mat3::from(fa);
        let xn = x[i] + dt * vel;
        let clamped = xn.clamp(safe_lo, safe_hi);
        if clamped != xn {
            stats.clamped += 1;
            vel = without_outward_velocity(vel, xn, safe_lo, safe_hi);
        }
        v[i] = vel;
        x[i] = clamped;
        // x · 0 is 0 for finite x and NaN otherwise, and sums of zeros cannot overflow.
        let zero = Vec3A::ZERO;
        let cma = Mat3A::from(cm);
        let probe = Vec3A::from(vel) * zero
            + (cma.x_axis * zero + cma.y_axis * zero + cma.z_axis * zero)
            + (fa.x_axis * zero + fa.y_axis * zero + fa.z_axis * zero);
        if probe.is_nan() {
            stats.non_finite += 1;
        }
        stats.max_speed = stats.max_speed.max(vel.length());
    }
    stats
}

/// The peer benchmarks' standard problem (`shared/peers/*_mpm3d.py`): domain [0, 1]³ with
/// `n_grid`³ nodes, an elastic fixed-corotated cube of `m`³ particles at 8 per cell falling at
/// 3 m/s onto the floor, E = 1e5, ν = 0.3, ρ = 1000, dt = 1e-4, walls 3 nodes thick that remove
/// the outward velocity (the peers' rule, `Surface::Separate`), placed as the peers place it.
pub fn falling_cube(m: usize, n_grid: usize) -> (SimState, SimParams) {
    use super::boundary::{GridBoundary, Surface};
    let grid = GridSpec::cube(n_grid, 1.0);
    let mat = Material::new(Model::FixedCorotated, 1e5, 0.3, 1000.0);
    let dx = 1.0 / n_grid as f64;
    let h = 0.5 * dx;
    let x0 = 0.5 - 0.5 * m as f64 * h;
    let z0 = 5.0 * dx + 0.02;
    let mut particles = Particles::default();
    let vol = (h * h * h) as f32;
    for i in 0..m {
        for j in 0..m {
            for k in 0..m {
                let at = |o: f64, i: usize| (o + (i as f64 + 0.5) * h) as f32;
                let x = Vec3::new(at(x0, i), at(x0, j), at(z0, k));
                particles.push(x, Vec3::new(0.0, 0.0, -3.0), vol, 0, &mat);
            }
        }
    }
    let params = SimParams {
        grid,
        dt: 1e-4,
        gravity: Vec3::new(0.0, 0.0, -9.8),
        grid_velocity_damping: 1.0,
        rpic_damping: 0.0,
        materials: vec![mat],
        grid_boundaries: vec![GridBoundary::Walls { thickness: 3, surface: Surface::Separate }],
        particle_boundaries: vec![],
    };
    (SimState { particles, time: 0.0, substep: 0 }, params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::grid::Grid;
    use crate::physics::solver::step_reference;

    fn rng(seed: &mut u64) -> f32 {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// Shuffles the particle order (Fisher–Yates), ids and all.
    fn shuffle(p: &mut Particles, seed: u64) {
        let mut s = seed;
        let n = p.len();
        let mut perm: Vec<u32> = (0..n as u32).collect();
        for i in (1..n).rev() {
            let j = ((rng(&mut s) * 0.5 + 0.5) * (i + 1) as f32) as usize;
            perm.swap(i, j.min(i));
        }
        permute(&mut perm, p);
    }

    /// A ball of particles (8 per cell) spinning about `axis` at `omega` rad/s around `center`.
    fn spinning_ball(n_grid: usize, radius: f32, omega: Vec3) -> (SimState, SimParams) {
        let grid = GridSpec::cube(n_grid, 1.0);
        let mat = Material::new(Model::FixedCorotated, 2e4, 0.3, 1000.0);
        let h = 0.5 * grid.dx;
        let center = Vec3::splat(0.5);
        let mut particles = Particles::default();
        let n = (2.0 * radius / h).ceil() as i32;
        for i in -n..=n {
            for j in -n..=n {
                for k in -n..=n {
                    let x = center + h * (Vec3::new(i as f32, j as f32, k as f32) + 0.5);
                    if (x - center).length() <= radius {
                        particles.push(x, omega.cross(x - center), h * h * h, 0, &mat);
                    }
                }
            }
        }
        let params = SimParams {
            grid,
            dt: 1e-4,
            gravity: Vec3::ZERO,
            grid_velocity_damping: 1.0,
            rpic_damping: 0.0,
            materials: vec![mat],
            grid_boundaries: vec![],
            particle_boundaries: vec![],
        };
        (SimState { particles, time: 0.0, substep: 0 }, params)
    }

    /// Runs `steps` substeps of both solvers and returns the largest position difference
    /// (matched by id) relative to the largest position.
    fn compare_with_reference(state: SimState, params: &SimParams, steps: usize) -> (f32, u64) {
        let mut fast = state.clone();
        shuffle(&mut fast.particles, 7);
        let mut slow = state;
        let mut grid = Grid::new(&params.grid);
        let mut work = Workspace::new(params);
        for _ in 0..steps {
            step_reference(&mut slow, params, &mut grid);
            step(&mut fast, params, &mut work);
        }
        let scale = slow.particles.x.iter().fold(0.0f32, |m, x| m.max(x.abs().max_element()));
        let mut worst = 0.0f32;
        for (p, &id) in fast.particles.id.iter().enumerate() {
            let d = (fast.particles.x[p] - slow.particles.x[id as usize]).abs().max_element();
            worst = worst.max(d / scale);
        }
        assert_eq!(fast.time, slow.time);
        (worst, work.sorts)
    }

    #[test]
    fn falling_cube_agrees_with_the_reference() {
        // 12³ particles on a 32³ grid: falls ~3 cells and hits the floor within 300 substeps.
        let (state, params) = falling_cube(12, 32);
        let (worst, sorts) = compare_with_reference(state, &params, 300);
        assert!(worst < 1e-5, "positions differ by {worst} (relative)");
        assert!(sorts > 1, "the cube crosses blocks, so it is re-sorted ({sorts} sorts)");
    }

    #[test]
    fn spinning_ball_with_rpic_agrees_with_the_reference() {
        let (state, mut params) = spinning_ball(32, 0.15, Vec3::new(0.0, 4.0, 10.0));
        params.rpic_damping = 0.3;
        params.gravity = Vec3::new(0.0, 0.0, -9.8);
        let (worst, _) = compare_with_reference(state, &params, 200);
        assert!(worst < 1e-5, "positions differ by {worst} (relative)");
    }

    #[test]
    fn plastic_and_neo_hookean_materials_agree_with_the_reference() {
        // Other models go through `material::project_and_stress`, the reference through
        // `return_mapping` then `kirchhoff_stress`.
        let (mut state, mut params) = falling_cube(10, 32);
        let metal =
            Material::new(Model::VonMises { yield_stress: 2e3, hardening: 0.0 }, 1e5, 0.3, 1000.0);
        let jelly = Material::new(Model::NeoHookean, 1e5, 0.3, 1000.0);
        params.materials = vec![params.materials[0], metal, jelly];
        let p = &mut state.particles;
        for i in 0..p.len() {
            let m = (i % 3) as u32;
            p.material[i] = m;
            p.plastic[i] = PlasticState::initial(&params.materials[m as usize]);
        }
        let (worst, _) = compare_with_reference(state, &params, 250);
        assert!(worst < 1e-5, "positions differ by {worst} (relative)");
    }

    fn bits(s: &SimState) -> Vec<u32> {
        let p = &s.particles;
        let mut b: Vec<u32> = Vec::new();
        b.extend(p.x.iter().flat_map(|v| v.to_array()).map(f32::to_bits));
        b.extend(p.v.iter().flat_map(|v| v.to_array()).map(f32::to_bits));
        b.extend(p.c.iter().flat_map(|m| m.to_cols_array()).map(f32::to_bits));
        b.extend(p.f.iter().flat_map(|m| m.to_cols_array()).map(f32::to_bits));
        b.extend(p.id.iter().copied());
        b
    }

    #[test]
    fn result_is_bit_identical_for_1_2_and_3_threads() {
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                // Big enough that every colour's blocks are split over the threads.
                let (mut state, params) = falling_cube(24, 48);
                shuffle(&mut state.particles, 3);
                let mut work = Workspace::new(&params);
                for _ in 0..150 {
                    step(&mut state, &params, &mut work);
                }
                bits(&state)
            })
        };
        let one = run(1);
        assert_eq!(one, run(2), "2 threads differ from 1");
        assert_eq!(one, run(3), "3 threads differ from 1");
    }

    #[test]
    fn wide_and_baseline_kernels_agree_bit_for_bit() {
        use std::sync::atomic::Ordering;
        let _lock = svd::FORCE_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let run = |baseline: bool| {
            svd::FORCE_BASELINE.store(baseline, Ordering::Relaxed);
            let (mut state, params) = falling_cube(10, 32);
            let mut work = Workspace::new(&params);
            for _ in 0..60 {
                step(&mut state, &params, &mut work);
            }
            bits(&state)
        };
        let (wide, baseline) = (run(false), run(true));
        svd::FORCE_BASELINE.store(false, Ordering::Relaxed);
        assert!(wide == baseline, "AVX2 and SSE2 kernels differ");
    }

    #[test]
    fn reproduces_the_peers_reference_state() {
        // The peers print mean_z=0.132326 min_z=0.038383 mean_vz=-1.68932 after 320 substeps.
        let (mut state, params) = falling_cube(32, 64);
        let mut work = Workspace::new(&params);
        for _ in 0..320 {
            step(&mut state, &params, &mut work);
        }
        let p = &state.particles;
        let n = p.len() as f64;
        let mean_z = p.x.iter().map(|x| x.z as f64).sum::<f64>() / n;
        let min_z = p.x.iter().map(|x| x.z).fold(f32::INFINITY, f32::min) as f64;
        let mean_vz = p.v.iter().map(|v| v.z as f64).sum::<f64>() / n;
        let close = |got: f64, want: f64| ((got - want) / want).abs() < 1e-3;
        assert!(close(mean_z, 0.132326), "mean_z {mean_z}");
        assert!(close(min_z, 0.038383), "min_z {min_z}");
        assert!(close(mean_vz, -1.68932), "mean_vz {mean_vz}");
    }

    #[test]
    fn free_flight_conserves_momentum() {
        let (mut state, mut params) = spinning_ball(32, 0.12, Vec3::new(3.0, -2.0, 5.0));
        params.gravity = Vec3::ZERO;
        params.grid_boundaries.clear();
        // A drift and a squeeze so the elastic forces work too.
        for (x, v) in state.particles.x.iter().zip(&mut state.particles.v) {
            *v += Vec3::new(0.5, -0.3, 0.2)
                + 2.0 * (*x - Vec3::splat(0.5)) * Vec3::new(1.0, -1.0, 0.5);
        }
        let p0 = state.particles.momentum();
        let scale = p0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let mut work = Workspace::new(&params);
        for _ in 0..300 {
            let s = step(&mut state, &params, &mut work);
            assert_eq!(s.clamped, 0);
        }
        let p1 = state.particles.momentum();
        for k in 0..3 {
            assert!((p1[k] - p0[k]).abs() <= 1e-5 * scale, "momentum {p0:?} → {p1:?}");
        }
    }

    #[test]
    fn spinning_ball_conserves_angular_momentum() {
        let (mut state, params) = spinning_ball(32, 0.15, Vec3::new(0.0, 3.0, 6.0));
        let dx = params.grid.dx;
        let l0 = state.particles.angular_momentum(dx);
        let norm = |l: [f64; 3]| (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
        let mut work = Workspace::new(&params);
        for _ in 0..1000 {
            step(&mut state, &params, &mut work);
        }
        let l1 = state.particles.angular_momentum(dx);
        let diff = [l1[0] - l0[0], l1[1] - l0[1], l1[2] - l0[2]];
        assert!(norm(diff) <= 1e-3 * norm(l0), "angular momentum {l0:?} → {l1:?}");
        // PIC (C = 0) loses it: the test would notice a broken affine transfer.
        assert!(state.particles.c.iter().any(|c| *c != Mat3::ZERO));
    }

    #[test]
    fn non_finite_particles_neither_panic_nor_spread_out_of_the_grid() {
        let (mut state, params) = falling_cube(8, 32);
        let p = &mut state.particles;
        p.x[3] = Vec3::new(f32::NAN, 0.5, 0.5);
        p.x[10] = Vec3::new(f32::INFINITY, -f32::INFINITY, 0.5);
        p.x[20] = Vec3::new(5.0, -3.0, 0.5);
        p.v[30] = Vec3::new(0.0, f32::NAN, 0.0);
        p.f[40] = Mat3::from_diagonal(Vec3::new(f32::INFINITY, 1.0, 1.0));
        let mut work = Workspace::new(&params);
        let first = step(&mut state, &params, &mut work);
        assert!(first.clamped >= 3, "{first:?}");
        assert!(first.non_finite >= 2, "{first:?}");
        for _ in 0..20 {
            step(&mut state, &params, &mut work);
        }
        let (lo, hi) = safe_region(&params.grid);
        assert!(state.particles.x.iter().all(|x| x.cmpge(lo).all() && x.cmple(hi).all()));
    }

    #[test]
    fn fixed_corotated_stress_matches_material() {
        let mat = Material::new(Model::FixedCorotated, 1e5, 0.3, 1000.0);
        let mut seed = 11u64;
        let mut fs = vec![
            Mat3::IDENTITY,
            Mat3::from_diagonal(Vec3::new(1.0, 1.0, -1.0)),
            Mat3::from_diagonal(Vec3::new(0.5, 2.0, 1e-4)),
            Mat3::ZERO,
        ];
        for _ in 0..500 {
            let n = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed)));
            fs.push(Mat3::from_rotation_z(rng(&mut seed) * 3.0) * (Mat3::IDENTITY + 0.3 * n));
        }
        let materials = [mat];
        for chunk in fs.chunks(LANES) {
            let mut f = chunk.to_vec();
            let mut plastic = vec![PlasticState::initial(&mat); f.len()];
            let mut tau = vec![Mat3::ZERO; f.len()];
            stresses(&materials, &vec![0; f.len()], &mut f, &mut plastic, 1e-4, &mut tau);
            for (fi, ti) in chunk.iter().zip(&tau) {
                let want = material::kirchhoff_stress(&mat, fi, &PlasticState::initial(&mat));
                assert_eq!(*ti, want, "F = {fi:?}");
            }
            assert_eq!(f, chunk);
        }
    }

    #[test]
    fn fixed_corotated_has_no_plasticity() {
        let mat = Material::new(Model::FixedCorotated, 1e5, 0.3, 1000.0);
        let mut seed = 5u64;
        for _ in 0..200 {
            let f = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed))) * 2.0;
            let mut state = PlasticState::initial(&mat);
            assert_eq!(material::return_mapping(&mat, f, &mut state, 1e-4), f);
            assert_eq!(state, PlasticState::initial(&mat));
        }
    }

    /// Every particle array and the clock, as bits, array by array.
    fn state_bits(s: &SimState) -> Vec<(&'static str, Vec<u32>)> {
        let p = &s.particles;
        let v3 = |a: &[Vec3]| a.iter().flat_map(|v| v.to_array()).map(f32::to_bits).collect();
        let m3 = |a: &[Mat3]| a.iter().flat_map(|m| m.to_cols_array()).map(f32::to_bits).collect();
        let f1 = |a: &[f32]| a.iter().map(|x| x.to_bits()).collect();
        let plastic = p.plastic.iter().flat_map(|s| [s.yield_stress, s.log_jp]);
        let time = s.time.to_bits();
        vec![
            ("x", v3(&p.x)),
            ("v", v3(&p.v)),
            ("c", m3(&p.c)),
            ("f", m3(&p.f)),
            ("plastic", plastic.map(f32::to_bits).collect()),
            ("volume0", f1(&p.volume0)),
            ("mass", f1(&p.mass)),
            ("material", p.material.clone()),
            ("id", p.id.clone()),
            ("time, substep", vec![time as u32, (time >> 32) as u32, s.substep as u32]),
        ]
    }

    /// Asserts two states equal bit for bit, naming the first array that differs.
    fn assert_same_bits(a: &SimState, b: &SimState, what: &str) {
        for ((name, x), (_, y)) in state_bits(a).into_iter().zip(state_bits(b)) {
            assert!(x == y, "{what}: `{name}` differs");
        }
    }

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap()
    }

    /// Runs `steps` substeps; returns which of them re-sorted.
    fn run(
        state: &mut SimState,
        params: &SimParams,
        work: &mut Workspace,
        steps: usize,
    ) -> Vec<bool> {
        (0..steps).map(|_| step(state, params, work).sorted).collect()
    }

    /// The cube of the resume tests: it falls through blocks and hits the floor in 300 substeps.
    fn resume_cube() -> (SimState, SimParams) {
        falling_cube(12, 32)
    }

    /// Runs `split` substeps on `before` threads, optionally canonicalizes, then goes on to 300
    /// substeps twice: with the same workspace (the run that never stopped) and, on `after`
    /// threads, from a copy of the state with a fresh workspace (the resumed run).
    fn continued_and_resumed(
        split: usize,
        canonical: bool,
        before: usize,
        after: usize,
    ) -> (SimState, SimState) {
        let (mut state, params) = resume_cube();
        let mut work = Workspace::new(&params);
        pool(before).install(|| {
            run(&mut state, &params, &mut work, split);
            if canonical {
                canonicalize(&mut state, &params, &mut work);
            }
        });
        // The checkpoint round trip: only the state survives.
        let mut resumed = state.clone();
        pool(before).install(|| run(&mut state, &params, &mut work, 300 - split));
        pool(after).install(|| {
            let mut fresh = Workspace::new(&params);
            run(&mut resumed, &params, &mut fresh, 300 - split)
        });
        (state, resumed)
    }

    /// Split points: a plain one, and right after and right before lazy re-sorts.
    fn resume_splits() -> Vec<usize> {
        let (mut state, params) = resume_cube();
        let sorted = run(&mut state, &params, &mut Workspace::new(&params), 300);
        // `sorted[s]` is substep s + 1; substep 1 always sorts (the workspace is fresh).
        let lazy: Vec<usize> = (1..300).filter(|&s| sorted[s]).map(|s| s + 1).collect();
        assert!(lazy.len() >= 2, "the cube re-sorts lazily at least twice: {lazy:?}");
        let mut splits = vec![137];
        for &s in &lazy[..2] {
            splits.extend([s, s - 1]);
        }
        splits
    }

    #[test]
    fn resuming_from_a_canonical_checkpoint_is_bit_identical() {
        for split in resume_splits() {
            for (before, after) in [(1, 2), (2, 1)] {
                let (continued, resumed) = continued_and_resumed(split, true, before, after);
                assert_eq!(continued.substep, 300);
                let what = format!("split at {split}, {before} then {after} threads");
                assert_same_bits(&continued, &resumed, &what);
            }
        }
    }

    #[test]
    fn resuming_without_canonicalizing_is_not_bit_identical() {
        // Keeps the test above meaningful: its cube has particles in drifted blocks at 137.
        let (continued, resumed) = continued_and_resumed(137, false, 1, 1);
        assert!(state_bits(&continued) != state_bits(&resumed), "the resume tests see no drift");
    }

    #[test]
    fn positions_moved_after_canonicalize_still_resume_bit_for_bit() {
        // Whatever moves particles between `canonicalize` and the next substep (an edit of the
        // saved state, a particle condition) must not let the two workspaces part.
        let (mut state, params) = resume_cube();
        let mut work = Workspace::new(&params);
        run(&mut state, &params, &mut work, 137);
        canonicalize(&mut state, &params, &mut work);
        let dx = params.grid.dx;
        let mut moved = 0;
        for x in &mut state.particles.x {
            // One cell back from a block's first cell: into the previous block, within the drift.
            if base_of(&params.grid, *x).x % BLOCK as i32 == 0 && moved < 20 {
                x.x -= dx;
                moved += 1;
            }
        }
        assert_eq!(moved, 20);
        let mut resumed = state.clone();
        run(&mut state, &params, &mut work, 163);
        run(&mut resumed, &params, &mut Workspace::new(&params), 163);
        assert_same_bits(&state, &resumed, "moved after canonicalize");
    }

    #[test]
    fn canonicalize_accepts_positions_outside_the_safe_region() {
        // It sorts them as they are; the next substep clamps and re-sorts in both runs.
        let (mut state, params) = resume_cube();
        let mut work = Workspace::new(&params);
        run(&mut state, &params, &mut work, 137);
        state.particles.x[5] = Vec3::new(f32::NAN, 0.5, 0.5);
        state.particles.x[6] = Vec3::new(5.0, -3.0, 0.5);
        canonicalize(&mut state, &params, &mut work);
        let mut resumed = state.clone();
        let first = step(&mut state, &params, &mut work);
        assert!(first.sorted && first.clamped >= 2, "{first:?}");
        run(&mut state, &params, &mut work, 20);
        run(&mut resumed, &params, &mut Workspace::new(&params), 21);
        assert_same_bits(&state, &resumed, "unsafe positions at canonicalize");
    }

    /// The resume cube as a simulation of frames of 23 substeps, so that frame ends fall at
    /// every stage between lazy sorts.
    fn cube_simulation() -> crate::physics::Simulation {
        use crate::physics::clock::{CflBound, Clock};
        let (state, params) = resume_cube();
        let dt = params.dt;
        let n = state.particles.len();
        crate::physics::Simulation {
            state,
            clock: Clock { substep_dt: dt, substeps_per_frame: 23, frame_dt: 23.0 * dt as f64 },
            cfl: CflBound { dx: params.grid.dx, wave_speed: 11.6, max_speed: 3.0, cfl: 0.4 },
            params,
            kinematics: crate::physics::Kinematics::TotalF,
            rest_covariances: vec![Default::default(); n],
        }
    }

    #[test]
    fn resuming_at_any_frame_of_advance_frame_is_bit_identical() {
        use crate::physics::{CpuSimulation, SimulationBackend};
        const FRAMES: u32 = 13;
        let mut sim = CpuSimulation::new(cube_simulation());
        // After frame k, what a checkpoint of frame k holds.
        let mut saved = Vec::new();
        for frame in 1..=FRAMES {
            sim.advance_frame(frame).unwrap();
            saved.push(sim.checkpoint_state().unwrap().0);
        }
        assert_eq!(sim.substep(), 13 * 23);
        for (k, state) in saved.into_iter().enumerate().take(FRAMES as usize - 1) {
            let done = k as u32 + 1;
            let mut resumed = CpuSimulation::new(cube_simulation());
            resumed.load_state(state, None).unwrap();
            pool(1 + k % 2).install(|| {
                for frame in done + 1..=FRAMES {
                    resumed.advance_frame(frame).unwrap();
                }
            });
            assert_same_bits(
                &sim.simulation().state,
                &resumed.simulation().state,
                &format!("resumed after frame {done}"),
            );
        }
    }

    #[test]
    fn canonicalize_only_reorders_the_particles_by_block() {
        let (mut state, params) = resume_cube();
        let mut work = Workspace::new(&params);
        run(&mut state, &params, &mut work, 137);
        let before = state.clone();
        canonicalize(&mut state, &params, &mut work);
        let p = &state.particles;
        let by_id = |s: &SimState| {
            let mut order: Vec<usize> = (0..s.particles.len()).collect();
            order.sort_by_key(|&i| s.particles.id[i]);
            let mut sorted = s.clone();
            let mut perm: Vec<u32> = order.iter().map(|&i| i as u32).collect();
            permute(&mut perm, &mut sorted.particles);
            sorted
        };
        assert_same_bits(&by_id(&before), &by_id(&state), "canonicalize changed a value");
        let block = |x: Vec3| {
            let b = base_of(&params.grid, x) / BLOCK as i32;
            (b.x, b.y, b.z)
        };
        assert!(p.x.windows(2).all(|w| block(w[0]) <= block(w[1])), "not sorted by block");
        assert!(work.bins.iter().all(Bin::exact), "bins do not match the blocks");
    }

    #[test]
    fn workspace_reaches_a_steady_state() {
        let (mut state, params) = falling_cube(10, 32);
        let mut work = Workspace::new(&params);
        for _ in 0..50 {
            step(&mut state, &params, &mut work);
        }
        assert!(work.particle_blocks() > 0 && work.active_blocks() >= work.particle_blocks());
        // The active grid is a small part of the 8³ blocks of the domain.
        assert!(work.active_blocks() < 8 * 8 * 8 / 4, "{} active", work.active_blocks());
    }
}
