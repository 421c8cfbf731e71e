//! A robust 3×3 singular value decomposition and polar decomposition.
//!
//! Convention (Irving et al. 2004, "rotation-variant" SVD, as MPM codes use): A = U Σ Vᵀ with U and V
//! proper rotations (det = +1); σ₁ ≥ σ₂ ≥ |σ₃|, and σ₃ carries the sign of det A, so an inverted
//! element has σ₃ < 0 instead of a reflection hidden in U or V.
//!
//! [`svd3`] is the fast f32 path: A is first scaled by a power of two (exact) so AᵀA can neither
//! overflow nor underflow, then AᵀA is diagonalised by cyclic Jacobi rotations whose angles come
//! from the half-angle approximation of McAdams et al. (2011), the rotation built from the
//! unnormalised half angle so that it costs one division and no square root; sweeps stop once the
//! off-diagonal part is at round-off. U then comes from A V by Gram–Schmidt, which stays well
//! defined for rank-deficient A. Matrices of extreme magnitude take the f64 path, [`svd3_f64`]
//! (also the reference the tests compare with, as [`svd3_reference`]).
//!
//! One decomposition is a chain of dependent operations, so a single SVD leaves the core mostly
//! idle. [`svd3_lanes`] runs the same code on [`LANES`] matrices at once, one per SIMD lane (AVX2
//! when the CPU has it, chosen at run time): several times the throughput, and the same result as
//! [`svd3`] lane by lane, since every lane performs the same IEEE operations in the same order.
//!
//! Entries that would make the arithmetic subnormal (~100× slower on x86) are kept out of it:
//! negligible off-diagonal entries skip their rotation, and convergence is tested on max norms
//! rather than squares.

use glam::{DMat3, DVec3, Mat3, Vec3};

/// A = U diag(sigma) Vᵀ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Svd {
    pub u: Mat3,
    pub sigma: Vec3,
    pub v: Mat3,
}

impl Svd {
    /// U Σ Vᵀ.
    pub fn reconstruct(&self) -> Mat3 {
        self.u * Mat3::from_diagonal(self.sigma) * self.v.transpose()
    }
}

/// γ = (3 + 2√2): when the approximate half-angle would exceed π/8, a π/4 rotation is used instead.
const GAMMA: f32 = 5.828_427;
/// Jacobi sweeps at most; each sweep is three rotations. Random matrices converge in 4–5,
/// near-rotations in 3–4.
const MAX_SWEEPS: usize = 6;
/// Sweeps stop when the largest off-diagonal entry of AᵀA is at most this times the largest
/// diagonal entry.
const OFF_TOLERANCE: f32 = 3e-8;
/// Matrices decomposed together by [`svd3_lanes`]: two AVX2 vectors per value, so two independent
/// dependency chains keep the core busy.
pub const LANES: usize = 8;

/// The SVD of `a` in the convention above, in f32.
pub fn svd3(a: &Mat3) -> Svd {
    match prepare(a) {
        Prepared::Done(s) => s,
        Prepared::Scaled(b, unscale) => {
            let (u, sigma, v) = svd3_scaled::<f32>(&[b.x_axis, b.y_axis, b.z_axis].map(V3::from));
            let u = Mat3::from_cols(u[0].into(), u[1].into(), u[2].into());
            let v = Mat3::from_cols(v[0].into(), v[1].into(), v[2].into());
            Svd { u, sigma: Vec3::from(sigma) * unscale, v }
        }
    }
}

/// [`LANES`] 3×3 matrices stored entry by entry, `m[column][row][lane]`, the layout SIMD code
/// wants.
pub type Mat3Lanes = [[[f32; LANES]; 3]; 3];

/// [`LANES`] SVDs in the layout of [`Mat3Lanes`]: lane l of (u, sigma, v) is `svd3` of lane l of
/// the input (up to the sign of zero entries).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SvdLanes {
    pub u: Mat3Lanes,
    pub sigma: [[f32; LANES]; 3],
    pub v: Mat3Lanes,
}

/// The SVDs of the [`LANES`] matrices in `a`, computed together on SIMD lanes: several times the
/// throughput of [`svd3`], with the same result lane by lane.
pub fn svd3_lanes(a: &Mat3Lanes) -> SvdLanes {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { svd3_lanes_avx2(a) };
    }
    svd3_lanes_body(a)
}

/// Whether wide kernels may run: AVX2 only widens the vectors, the arithmetic (and so every
/// result) is the same either way. `FORCE_BASELINE` lets tests check exactly that.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn avx2() -> bool {
    !FORCE_BASELINE.load(std::sync::atomic::Ordering::Relaxed)
        && std::is_x86_feature_detected!("avx2")
}

/// Set by tests to run the baseline (SSE2) kernels even on an AVX2 machine.
pub(crate) static FORCE_BASELINE: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// Serialises the tests that set [`FORCE_BASELINE`].
#[cfg(test)]
pub(crate) static FORCE_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn svd3_lanes_avx2(a: &Mat3Lanes) -> SvdLanes {
    svd3_lanes_body(a)
}

#[inline(always)]
fn svd3_lanes_body(a: &Mat3Lanes) -> SvdLanes {
    // Power-of-two scaling as in `prepare`, lane by lane; lanes that `prepare` would not scale
    // (non-finite, zero, extreme) decompose the identity here and are redone one by one below.
    let mut unscale = [1.0f32; LANES];
    let mut special = [false; LANES];
    let mut m = [0.0f32; LANES];
    let mut finite = [true; LANES];
    for col in a {
        for row in col {
            for l in 0..LANES {
                let x = Lane::abs(row[l]);
                finite[l] &= x < f32::INFINITY;
                m[l] = Lane::max(m[l], x);
            }
        }
    }
    let mut scale = [1.0f32; LANES];
    for l in 0..LANES {
        special[l] = !(finite[l] && (1e-30..=1e30).contains(&m[l]));
        let e = ((m[l].to_bits() >> 23) & 0xff) as i32 - 127;
        let e = if special[l] { 0 } else { e };
        scale[l] = f32::from_bits(((127 - e) as u32) << 23);
        unscale[l] = f32::from_bits(((127 + e) as u32) << 23);
    }
    let mut cols = [V3 { x: Fl([0.0; LANES]), y: Fl([0.0; LANES]), z: Fl([0.0; LANES]) }; 3];
    for (dst, src) in cols.iter_mut().zip(a) {
        for l in 0..LANES {
            dst.x.0[l] = src[0][l] * scale[l];
            dst.y.0[l] = src[1][l] * scale[l];
            dst.z.0[l] = src[2][l] * scale[l];
        }
    }
    if special.contains(&true) {
        for (l, _) in special.iter().enumerate().filter(|(_, s)| **s) {
            for (c, col) in cols.iter_mut().enumerate() {
                col.x.0[l] = (c == 0) as u8 as f32;
                col.y.0[l] = (c == 1) as u8 as f32;
                col.z.0[l] = (c == 2) as u8 as f32;
            }
        }
    }
    let (u, sigma, v) = svd3_scaled::<Fl>(&cols);
    let lanes = |m: [V3<Fl>; 3]| m.map(|c| [c.x.0, c.y.0, c.z.0]);
    let mut out = SvdLanes { u: lanes(u), sigma: [sigma.x.0, sigma.y.0, sigma.z.0], v: lanes(v) };
    for l in 0..LANES {
        for k in 0..3 {
            out.sigma[k][l] *= unscale[l];
        }
        if special[l] {
            let one = Mat3::from_cols_array_2d(&a.map(|c| c.map(|r| r[l])));
            let s = svd3(&one);
            for (c, (uc, vc)) in [s.u.x_axis, s.u.y_axis, s.u.z_axis]
                .into_iter()
                .zip([s.v.x_axis, s.v.y_axis, s.v.z_axis])
                .enumerate()
            {
                for (r, (x, y)) in uc.to_array().into_iter().zip(vc.to_array()).enumerate() {
                    out.u[c][r][l] = x;
                    out.v[c][r][l] = y;
                }
            }
            for (k, x) in s.sigma.to_array().into_iter().enumerate() {
                out.sigma[k][l] = x;
            }
        }
    }
    out
}

/// The SVDs of many matrices: `out[i]` equals `svd3(&a[i])` (up to the sign of zero entries),
/// computed [`LANES`] at a time by [`svd3_lanes`].
///
/// # Panics
/// If the slices differ in length.
#[allow(clippy::needless_range_loop)] // lane-major copies read clearer with indices
pub fn svd3_many(a: &[Mat3], out: &mut [Svd]) {
    assert_eq!(a.len(), out.len(), "svd3_many: {} matrices, {} results", a.len(), out.len());
    for (a, out) in a.chunks(LANES).zip(out.chunks_mut(LANES)) {
        let mut lanes = [[[0.0f32; LANES]; 3]; 3];
        for l in 0..LANES {
            let m = a.get(l).copied().unwrap_or(Mat3::IDENTITY).to_cols_array_2d();
            for c in 0..3 {
                for r in 0..3 {
                    lanes[c][r][l] = m[c][r];
                }
            }
        }
        let s = svd3_lanes(&lanes);
        for (l, out) in out.iter_mut().enumerate() {
            let m = |m: &Mat3Lanes| {
                Mat3::from_cols_array_2d(&std::array::from_fn(|c| {
                    std::array::from_fn(|r| m[c][r][l])
                }))
            };
            let sigma = Vec3::new(s.sigma[0][l], s.sigma[1][l], s.sigma[2][l]);
            *out = Svd { u: m(&s.u), sigma, v: m(&s.v) };
        }
    }
}

/// The SVD computed in f64 and rounded to f32: slower, the reference for tests.
pub fn svd3_reference(a: &Mat3) -> Svd {
    let (u, s, v) = svd3_f64(&a.as_dmat3());
    Svd { u: u.as_mat3(), sigma: s.as_vec3(), v: v.as_mat3() }
}

/// The polar decomposition A = R S: R = U Vᵀ a rotation, S = V Σ Vᵀ symmetric.
pub fn polar(a: &Mat3) -> (Mat3, Mat3) {
    let s = svd3(a);
    let r = s.u * s.v.transpose();
    let sym = s.v * Mat3::from_diagonal(s.sigma) * s.v.transpose();
    // Rounding leaves S a few ulps from symmetric; average it so callers can rely on Sᵀ = S.
    (r, 0.5 * (sym + sym.transpose()))
}

enum Prepared {
    /// Non-finite, zero or of extreme magnitude: decomposed already.
    Done(Svd),
    /// The matrix scaled by a power of two so its largest entry lies in [1, 2), and the factor
    /// that undoes it.
    Scaled(Mat3, f32),
}

#[inline(always)]
fn prepare(a: &Mat3) -> Prepared {
    if !a.is_finite() {
        return Prepared::Done(Svd {
            u: Mat3::IDENTITY,
            sigma: Vec3::splat(f32::NAN),
            v: Mat3::IDENTITY,
        });
    }
    let m = a.abs().to_cols_array().into_iter().fold(0.0f32, f32::max);
    if m == 0.0 {
        return Prepared::Done(Svd { u: Mat3::IDENTITY, sigma: Vec3::ZERO, v: Mat3::IDENTITY });
    }
    if !(1e-30..=1e30).contains(&m) {
        return Prepared::Done(svd3_reference(a));
    }
    // 2^−e with m = 2^e·(1.x): exact, and AᵀA can then neither overflow nor underflow.
    let e = ((m.to_bits() >> 23) & 0xff) as i32 - 127;
    let scale = f32::from_bits(((127 - e) as u32) << 23);
    let unscale = f32::from_bits(((127 + e) as u32) << 23);
    Prepared::Scaled(*a * scale, unscale)
}

/// What the SVD needs of a number: one f32, or one entry of [`LANES`] matrices at once. The same
/// code runs on both, so a batched result is the scalar result, lane by lane.
trait Lane:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
{
    type Mask: Copy;
    fn splat(x: f32) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    /// max for finite values (either operand when equal).
    fn max(self, rhs: Self) -> Self;
    fn lt(self, rhs: Self) -> Self::Mask;
    fn le(self, rhs: Self) -> Self::Mask;
    /// `t` where the mask is set, else `f`.
    fn select(mask: Self::Mask, t: Self, f: Self) -> Self;
    fn all(mask: Self::Mask) -> bool;
    fn or(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// (1 − (x² + y² + z²))/2 from products and sums in f64, so its only rounding is the last.
    fn half_deficit(x: Self, y: Self, z: Self) -> Self;
}

#[inline(always)]
fn half_deficit_f64(x: f32, y: f32, z: f32) -> f32 {
    let (x, y, z) = (f64::from(x), f64::from(y), f64::from(z));
    (0.5 * (1.0 - (x * x + y * y + z * z))) as f32
}

impl Lane for f32 {
    type Mask = bool;
    #[inline(always)]
    fn splat(x: f32) -> Self {
        x
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::from_bits(self.to_bits() & 0x7fff_ffff)
    }
    #[inline(always)]
    fn max(self, rhs: Self) -> Self {
        if self < rhs { rhs } else { self }
    }

    #[inline(always)]
    fn lt(self, rhs: Self) -> bool {
        self < rhs
    }
    #[inline(always)]
    fn le(self, rhs: Self) -> bool {
        self <= rhs
    }
    #[inline(always)]
    fn select(mask: bool, t: Self, f: Self) -> Self {
        if mask { t } else { f }
    }
    #[inline(always)]
    fn all(mask: bool) -> bool {
        mask
    }
    #[inline(always)]
    fn or(a: bool, b: bool) -> bool {
        a | b
    }
    #[inline(always)]
    fn half_deficit(x: Self, y: Self, z: Self) -> Self {
        half_deficit_f64(x, y, z)
    }
}

/// [`LANES`] f32 lanes; plain loops over arrays, which the compiler turns into SIMD.
#[derive(Clone, Copy)]
struct Fl([f32; LANES]);

/// Lane masks as all-ones / all-zeros words, so selects are bitwise.
#[derive(Clone, Copy)]
struct Ml([u32; LANES]);

macro_rules! f8_op {
    ($tr:ident, $f:ident, $op:tt) => {
        #[allow(clippy::needless_range_loop)] // indexed lane loops vectorise reliably
        impl std::ops::$tr for Fl {
            type Output = Fl;
            #[inline(always)]
            fn $f(self, rhs: Fl) -> Fl {
                let mut r = [0.0; LANES];
                for i in 0..LANES {
                    r[i] = self.0[i] $op rhs.0[i];
                }
                Fl(r)
            }
        }
    };
}
f8_op!(Add, add, +);
f8_op!(Sub, sub, -);
f8_op!(Mul, mul, *);
f8_op!(Div, div, /);

impl std::ops::Neg for Fl {
    type Output = Fl;
    #[inline(always)]
    fn neg(self) -> Fl {
        Fl(self.0.map(|x| -x))
    }
}

#[allow(clippy::needless_range_loop)] // indexed lane loops vectorise reliably
impl Lane for Fl {
    type Mask = Ml;
    #[inline(always)]
    fn splat(x: f32) -> Self {
        Fl([x; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Fl(self.0.map(f32::sqrt))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Fl(self.0.map(Lane::abs))
    }
    #[inline(always)]
    fn max(self, rhs: Self) -> Self {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = Lane::max(self.0[i], rhs.0[i]);
        }
        Fl(r)
    }

    #[inline(always)]
    fn lt(self, rhs: Self) -> Ml {
        let mut m = [0u32; LANES];
        for i in 0..LANES {
            m[i] = 0u32.wrapping_sub((self.0[i] < rhs.0[i]) as u32);
        }
        Ml(m)
    }
    #[inline(always)]
    fn le(self, rhs: Self) -> Ml {
        let mut m = [0u32; LANES];
        for i in 0..LANES {
            m[i] = 0u32.wrapping_sub((self.0[i] <= rhs.0[i]) as u32);
        }
        Ml(m)
    }
    #[inline(always)]
    fn select(mask: Ml, t: Self, f: Self) -> Self {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = f32::from_bits((t.0[i].to_bits() & mask.0[i]) | (f.0[i].to_bits() & !mask.0[i]));
        }
        Fl(r)
    }
    #[inline(always)]
    fn all(mask: Ml) -> bool {
        mask.0.iter().fold(u32::MAX, |a, &m| a & m) != 0
    }
    #[inline(always)]
    fn or(a: Ml, b: Ml) -> Ml {
        let mut m = [0u32; LANES];
        for i in 0..LANES {
            m[i] = a.0[i] | b.0[i];
        }
        Ml(m)
    }
    #[inline(always)]
    fn half_deficit(x: Self, y: Self, z: Self) -> Self {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = half_deficit_f64(x.0[i], y.0[i], z.0[i]);
        }
        Fl(r)
    }
}

/// A 3-vector of lanes.
#[derive(Clone, Copy)]
struct V3<L> {
    x: L,
    y: L,
    z: L,
}

impl From<Vec3> for V3<f32> {
    #[inline(always)]
    fn from(v: Vec3) -> Self {
        V3 { x: v.x, y: v.y, z: v.z }
    }
}

impl From<V3<f32>> for Vec3 {
    #[inline(always)]
    fn from(v: V3<f32>) -> Self {
        Vec3::new(v.x, v.y, v.z)
    }
}

impl<L: Lane> V3<L> {
    #[inline(always)]
    fn axis(i: usize) -> Self {
        let (o, z) = (L::splat(1.0), L::splat(0.0));
        match i {
            0 => V3 { x: o, y: z, z },
            1 => V3 { x: z, y: o, z },
            _ => V3 { x: z, y: z, z: o },
        }
    }
    #[inline(always)]
    fn dot(self, o: Self) -> L {
        self.x * o.x + self.y * o.y + self.z * o.z
    }
    /// `self`, within a few ulp of unit length, brought to it by one Newton step for 1/|v|
    /// from 1: multiplications and additions only, which every device rounds exactly (the
    /// GPU kernels' `unit_again`). As v + v·h with the small h = (1 − |v|²)/2, so that each
    /// entry rounds on its own: v·(1 + h) would round the factor near 1, where floats below
    /// are twice as close as above, and shrink U Σ Vᵀ's volume by 1.5e-7 on average. h in
    /// f64 ([`Lane::half_deficit`]): from |v|² rounded to f32 it would come in steps of 3e-8
    /// below 1 and 6e-8 above, so a correction of one step below would never be applied and
    /// one above always, shrinking the volume by 5e-8 on average.
    #[inline(always)]
    fn unit_again(self) -> Self {
        let h = L::half_deficit(self.x, self.y, self.z);
        V3 { x: self.x + self.x * h, y: self.y + self.y * h, z: self.z + self.z * h }
    }
    #[inline(always)]
    fn scale(self, s: L) -> Self {
        V3 { x: self.x * s, y: self.y * s, z: self.z * s }
    }
    /// `self · s + o · t`.
    #[inline(always)]
    fn combine(self, s: L, o: Self, t: L) -> Self {
        V3 { x: self.x * s + o.x * t, y: self.y * s + o.y * t, z: self.z * s + o.z * t }
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        V3 { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }
    #[inline(always)]
    fn neg(self) -> Self {
        V3 { x: -self.x, y: -self.y, z: -self.z }
    }
    #[inline(always)]
    fn cross(self, o: Self) -> Self {
        V3 {
            x: self.y * o.z - self.z * o.y,
            y: self.z * o.x - self.x * o.z,
            z: self.x * o.y - self.y * o.x,
        }
    }
    #[inline(always)]
    fn select(mask: L::Mask, t: Self, f: Self) -> Self {
        V3 {
            x: L::select(mask, t.x, f.x),
            y: L::select(mask, t.y, f.y),
            z: L::select(mask, t.z, f.z),
        }
    }
    /// A product of `self` and the matrix with columns `m`: m · self.
    #[inline(always)]
    fn transform(m: &[V3<L>; 3], v: Self) -> Self {
        V3 {
            x: m[0].x * v.x + m[1].x * v.y + m[2].x * v.z,
            y: m[0].y * v.x + m[1].y * v.y + m[2].y * v.z,
            z: m[0].z * v.x + m[1].z * v.y + m[2].z * v.z,
        }
    }
}

/// One Jacobi rotation in the (p, q) plane of the symmetric matrix with entries
/// `spp, sqq, spq` and the two entries `spr, sqr` coupling p and q to the third index r.
/// The columns `vp, vq` of V rotate with it. Lanes in `done` are left as they are (up to the
/// sign of zeros).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rotate<L: Lane>(
    done: L::Mask,
    spp: &mut L,
    sqq: &mut L,
    spq: &mut L,
    spr: &mut L,
    sqr: &mut L,
    vp: &mut V3<L>,
    vq: &mut V3<L>,
) {
    let (app, aqq, apq) = (*spp, *sqq, *spq);
    let (one, zero, two) = (L::splat(1.0), L::splat(0.0), L::splat(2.0));
    // Converged lanes, and entries too small to matter (AᵀA ≤ 12 after scaling), rotate by 0.
    // This also keeps sh² out of the subnormal range, where arithmetic is ~100× slower.
    let skip = L::or(L::lt(apq.abs(), L::splat(2e-18)), done);
    // Half-angle (ch, sh) of the rotation, unnormalised: tan(θ/2) ≈ apq / (2 (app − aqq)).
    let ch = L::select(skip, one, app - aqq);
    let sh = L::select(skip, zero, L::splat(0.5) * apq);
    let (ch2, sh2) = (ch * ch, sh * sh);
    // (c, s) = (ch² − sh², 2 ch sh) / (ch² + sh²) is the rotation by θ: no square root.
    let inv = one / (ch2 + sh2);
    // Past π/8 the approximation is poor: rotate by π/4 instead (this also covers ch = sh = 0).
    let good = L::lt(L::splat(GAMMA) * sh2, ch2);
    let c = L::select(good, (ch2 - sh2) * inv, L::splat(std::f32::consts::FRAC_1_SQRT_2));
    let s = L::select(good, two * ch * sh * inv, L::splat(std::f32::consts::FRAC_1_SQRT_2));
    let (cc, ss, cs) = (c * c, s * s, c * s);
    *spp = cc * app + two * cs * apq + ss * aqq;
    *sqq = ss * app - two * cs * apq + cc * aqq;
    *spq = (cc - ss) * apq + cs * (aqq - app);
    let (apr, aqr) = (*spr, *sqr);
    *spr = c * apr + s * aqr;
    *sqr = c * aqr - s * apr;
    let (a, b) = (*vp, *vq);
    *vp = a.combine(c, b, s);
    *vq = b.combine(c, a, -s);
}

/// Swaps columns where `n1 < n2`, negating one so det V stays +1. Selects, not branches: the
/// order is data-dependent and a mispredicted branch costs more than the selects.
#[inline(always)]
fn order<L: Lane>(
    n1: &mut L,
    n2: &mut L,
    b1: &mut V3<L>,
    b2: &mut V3<L>,
    v1: &mut V3<L>,
    v2: &mut V3<L>,
) {
    let swap = L::lt(*n1, *n2);
    let (m1, m2) = (L::select(swap, *n2, *n1), L::select(swap, *n1, *n2));
    (*b1, *b2) = (V3::select(swap, *b2, *b1), V3::select(swap, b1.neg(), *b2));
    (*v1, *v2) = (V3::select(swap, *v2, *v1), V3::select(swap, v1.neg(), *v2));
    (*n1, *n2) = (m1, m2);
}

/// The SVD (U, σ, V) of finite matrices (columns `a`) whose largest entry has magnitude in [1, 2).
#[inline(always)]
fn svd3_scaled<L: Lane>(a: &[V3<L>; 3]) -> ([V3<L>; 3], V3<L>, [V3<L>; 3]) {
    let [c0, c1, c2] = *a;
    // AᵀA: entries are dot products of the columns.
    let (mut s00, mut s11, mut s22) = (c0.dot(c0), c1.dot(c1), c2.dot(c2));
    let (mut s01, mut s02, mut s12) = (c0.dot(c1), c0.dot(c2), c1.dot(c2));
    let (mut v0, mut v1, mut v2) = (V3::axis(0), V3::axis(1), V3::axis(2));
    for _ in 0..MAX_SWEEPS {
        // Max norms, not squares: squares of converged entries would be subnormal.
        let off = s01.abs().max(s02.abs()).max(s12.abs());
        let diag = s00.max(s11).max(s22);
        let done = L::le(off, L::splat(OFF_TOLERANCE) * diag);
        if L::all(done) {
            break;
        }
        rotate(done, &mut s00, &mut s11, &mut s01, &mut s02, &mut s12, &mut v0, &mut v1);
        rotate(done, &mut s00, &mut s22, &mut s02, &mut s01, &mut s12, &mut v0, &mut v2);
        rotate(done, &mut s11, &mut s22, &mut s12, &mut s01, &mut s02, &mut v1, &mut v2);
    }
    // Each rounded rotation leaves V's columns an ulp or so off unit length, and a plastic
    // return builds F_E = U Σ Vᵀ from them every substep: a GPU whose division is off the same
    // way each time would compound that into a drift of volume.
    let (mut v0, mut v1, mut v2) = (v0.unit_again(), v1.unit_again(), v2.unit_again());
    // B = A V; its column norms are the singular values, sorted decreasing.
    let (mut b0, mut b1, mut b2) =
        (V3::transform(a, v0), V3::transform(a, v1), V3::transform(a, v2));
    let (mut n0, mut n1, mut n2) = (b0.dot(b0), b1.dot(b1), b2.dot(b2));
    order(&mut n0, &mut n1, &mut b0, &mut b1, &mut v0, &mut v1);
    order(&mut n0, &mut n2, &mut b0, &mut b2, &mut v0, &mut v2);
    order(&mut n1, &mut n2, &mut b1, &mut b2, &mut v1, &mut v2);
    // Gram–Schmidt: B = U R with R upper triangular; R's off-diagonal is at round-off level.
    // Each column of U is brought to unit length as V's are, and its σ is measured with it.
    let (one, tiny) = (L::splat(1.0), L::splat(1e-30));
    let l0 = n0.sqrt();
    let ok0 = L::lt(tiny, l0);
    let u0 = V3::select(ok0, b0.scale(one / l0).unit_again(), V3::axis(0));
    let s0 = L::select(ok0, u0.dot(b0), l0);
    let r1 = b1.sub(u0.scale(u0.dot(b1)));
    let l1 = r1.dot(r1).sqrt();
    let ok1 = L::lt(tiny, l1);
    let u1 = V3::select(ok1, r1.scale(one / l1).unit_again(), any_orthonormal(u0));
    let s1 = L::select(ok1, u1.dot(r1), l1);
    let u2 = u0.cross(u1);
    let sigma = V3 { x: s0, y: s1, z: u2.dot(b2) };
    ([u0, u1, u2], sigma, [v0, v1, v2])
}

/// A unit vector orthogonal to the unit vector `v` (as glam's `any_orthonormal_vector`).
#[inline(always)]
fn any_orthonormal<L: Lane>(v: V3<L>) -> V3<L> {
    let (one, zero) = (L::splat(1.0), L::splat(0.0));
    let sign = L::select(L::lt(v.z, zero), -one, one);
    let a = -one / (sign + v.z);
    let b = v.x * v.y * a;
    V3 { x: b, y: sign + v.y * v.y * a, z: -v.y }
}

/// The SVD in f64: (U, σ, V).
pub fn svd3_f64(a: &DMat3) -> (DMat3, DVec3, DMat3) {
    if !a.is_finite() {
        return (DMat3::IDENTITY, DVec3::splat(f64::NAN), DMat3::IDENTITY);
    }
    let (lambda, mut v) = symmetric_eigen(&(a.transpose() * *a));
    // Sort eigenpairs by decreasing eigenvalue.
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| lambda[j].total_cmp(&lambda[i]));
    let cols = [v.col(order[0]), v.col(order[1]), v.col(order[2])];
    v = DMat3::from_cols(cols[0], cols[1], cols[2]);
    if v.determinant() < 0.0 {
        v.z_axis = -v.z_axis;
    }
    let scale = a.to_cols_array().iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let tiny = 1e-12 * scale.max(f64::MIN_POSITIVE);
    let av1 = *a * v.x_axis;
    let u1 = if av1.length() > tiny { av1.normalize() } else { DVec3::X };
    let av2 = *a * v.y_axis;
    let r2 = av2 - u1.dot(av2) * u1;
    let u2 = if r2.length() > tiny { r2.normalize() } else { u1.any_orthonormal_vector() };
    let u3 = u1.cross(u2);
    let u = DMat3::from_cols(u1, u2, u3);
    let sigma = DVec3::new(u1.dot(av1), u2.dot(av2), u3.dot(*a * v.z_axis));
    (u, sigma, v)
}

/// Eigenvalues and eigenvectors (columns) of a symmetric matrix by cyclic Jacobi rotations.
#[allow(clippy::needless_range_loop)]
fn symmetric_eigen(m: &DMat3) -> (DVec3, DMat3) {
    let mut a = m.to_cols_array_2d(); // a[col][row], symmetric so the layout does not matter
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
        if off <= 1e-30 * diag || off == 0.0 {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let apq = a[p][q];
            if apq == 0.0 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            // v ← v · J: columns p and q of v rotate.
            let (vp, vq) = (v[p], v[q]);
            for k in 0..3 {
                v[p][k] = c * vp[k] - s * vq[k];
                v[q][k] = s * vp[k] + c * vq[k];
            }
        }
    }
    let eig = DVec3::new(a[0][0], a[1][1], a[2][2]);
    (eig, DMat3::from_cols_array_2d(&v))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: &mut u64) -> f32 {
        *seed ^= *seed << 13;
        *seed ^= *seed >> 7;
        *seed ^= *seed << 17;
        ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    fn check(a: Mat3) {
        let s = svd3(&a);
        let err = (s.reconstruct() - a).abs().to_cols_array().iter().fold(0.0f32, |m, x| m.max(*x));
        let scale = a.abs().to_cols_array().iter().fold(1e-6f32, |m, x| m.max(*x));
        assert!(err <= 2e-5 * scale, "reconstruction error {err} for {a:?}");
        for r in [s.u, s.v] {
            assert!((r.determinant() - 1.0).abs() < 1e-4, "det {}", r.determinant());
            let o = (r.transpose() * r - Mat3::IDENTITY).abs().to_cols_array();
            assert!(o.iter().all(|x| *x < 1e-5), "not orthogonal: {r:?}");
        }
        assert!(
            s.sigma.x >= s.sigma.y - 1e-6 && s.sigma.y >= s.sigma.z.abs() - 1e-6,
            "{:?}",
            s.sigma
        );
        assert!(s.sigma.y >= 0.0);
        if a.determinant().abs() > 1e-6 * scale.powi(3) {
            assert_eq!(s.sigma.z < 0.0, a.determinant() < 0.0, "{a:?} {:?}", s.sigma);
        }
    }

    #[test]
    fn random_matrices_decompose() {
        let mut seed = 0x9e3779b97f4a7c15u64;
        for _ in 0..2000 {
            let a = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed)));
            check(a);
        }
    }

    #[test]
    fn degenerate_and_special_matrices_decompose() {
        let r = Mat3::from_rotation_x(0.3) * Mat3::from_rotation_z(1.1);
        let cases = [
            Mat3::IDENTITY,
            Mat3::ZERO,
            Mat3::from_diagonal(Vec3::new(1.0, 1.0, -1.0)),
            Mat3::from_diagonal(Vec3::new(2.0, 2.0, 2.0)) * r,
            Mat3::from_diagonal(Vec3::new(1.0, 0.0, 0.0)),
            Mat3::from_cols(Vec3::X, Vec3::X, Vec3::X),
            r * Mat3::from_diagonal(Vec3::new(3.0, 1e-7, 1e-7)),
            Mat3::IDENTITY
                + 1e-6 * Mat3::from_cols_array(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            Mat3::from_diagonal(Vec3::new(1e-20, 1e-20, 1e-20)),
            Mat3::from_diagonal(Vec3::new(1e6, 1.0, 1e-6)),
        ];
        for a in cases {
            check(a);
        }
    }

    #[test]
    fn inverted_and_ill_conditioned_matrices_decompose() {
        let mut seed = 0x51u64;
        for _ in 0..2000 {
            let r1 =
                Mat3::from_rotation_x(rng(&mut seed) * 3.0) * Mat3::from_rotation_z(rng(&mut seed));
            let r2 = Mat3::from_rotation_y(rng(&mut seed) * 3.0);
            let k = rng(&mut seed).abs() * 6.0;
            // Singular values spread over up to six decades, one of them negative (inverted).
            let d = Vec3::new(1.0, 10f32.powf(-k * 0.5), -(10f32.powf(-k)));
            check(r1 * Mat3::from_diagonal(d) * r2);
            // Repeated singular values: the SVD is not unique there, the checks still hold.
            check(r1 * Mat3::from_diagonal(Vec3::new(1.5, 1.5, 1.0 + 1e-7)) * r2);
            check(r1 * Mat3::from_diagonal(Vec3::new(0.7, 0.7, -0.7)) * r2);
        }
    }

    /// U's and V's columns are unit vectors to the rounding of their entries: their squared
    /// lengths are within 2.4e-7 of 1 here (3.5e-7 with h from |v|² in f32). Without `unit_again` they carry the rounding of
    /// every rotation and division that made them, 1.2e-6 here, and on a GPU whose division
    /// rounds up each time, more, and always the same way.
    #[test]
    fn singular_vectors_are_of_unit_length() {
        let mut seed = 0x3cu64;
        let mut worst = 0.0f64;
        for _ in 0..4000 {
            let a = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed)));
            let s = svd3(&a);
            for r in [s.u, s.v] {
                for c in [r.x_axis, r.y_axis, r.z_axis] {
                    worst = worst.max((c.as_dvec3().length_squared() - 1.0).abs());
                }
            }
        }
        println!("largest | |c|² − 1 |: {worst:.2e}");
        assert!(worst < 6e-7, "a singular vector's squared length is off by {worst:e}");
    }

    /// U Σ Vᵀ keeps the volume of near-rotations (MPM's F) without a bias of round-off: a
    /// plastic return builds F_E from it every substep, so a bias would compound. The mean of
    /// det(U Σ Vᵀ)/det A − 1 is −1.4e-9 here; with `unit_again`'s h from |v|² in f32 it was
    /// −4.9e-8, as v·(1 + h) −1.5e-7, and without it −1.7e-7.
    #[test]
    fn near_rotations_keep_their_volume_on_average() {
        let mut seed = 0x1234u64;
        let n = 20_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let r = Mat3::from_rotation_x(rng(&mut seed) * 3.0)
                * Mat3::from_rotation_y(rng(&mut seed) * 3.0);
            let e = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed) * 0.01));
            let a = r * (Mat3::IDENTITY + e);
            let s = svd3(&a);
            let kept = s.u.as_dmat3().determinant()
                * s.v.as_dmat3().determinant()
                * s.sigma.as_dvec3().element_product();
            sum += kept / a.as_dmat3().determinant() - 1.0;
        }
        let bias = sum / n as f64;
        println!("mean det(U Σ Vᵀ) / det A − 1: {bias:.2e}");
        assert!(bias.abs() < 1e-8, "U Σ Vᵀ changes the volume by {bias:e} on average");
    }

    #[test]
    fn matches_the_f64_reference_on_near_rotations() {
        // MPM's common case: F = R (I + ε) with small ε. R = U Vᵀ must agree with f64.
        let mut seed = 0x77u64;
        for eps in [1e-1f32, 1e-3, 1e-6] {
            for _ in 0..1000 {
                let n = Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed)));
                let r = Mat3::from_rotation_x(rng(&mut seed) * 3.0)
                    * Mat3::from_rotation_y(rng(&mut seed) * 3.0);
                let a = r * (Mat3::IDENTITY + eps * n);
                let (s, want) = (svd3(&a), svd3_reference(&a));
                let rot = s.u * s.v.transpose() - want.u * want.v.transpose();
                assert!(rot.abs().max_element_all() < 2e-6, "eps {eps}: R off by {rot:?}");
                let ds = (s.sigma - want.sigma).abs().max_element();
                assert!(ds < 2e-6 * want.sigma.x, "eps {eps}: σ {} vs {}", s.sigma, want.sigma);
            }
        }
    }

    #[test]
    fn lanes_equal_the_scalar_svd() {
        let mut seed = 0x99u64;
        let mut mats: Vec<Mat3> = (0..300)
            .map(|_| Mat3::from_cols_array(&std::array::from_fn(|_| rng(&mut seed))))
            .collect();
        // Every special case the lanes hand to the scalar path, and partial batches.
        mats.extend([
            Mat3::ZERO,
            Mat3::IDENTITY,
            Mat3::from_diagonal(Vec3::new(f32::NAN, 1.0, 1.0)),
            Mat3::from_diagonal(Vec3::new(f32::INFINITY, 1.0, 1.0)),
            Mat3::from_diagonal(Vec3::new(1e-35, 1e-36, 1e-37)),
            Mat3::from_diagonal(Vec3::new(1e35, 1.0, 1.0)),
            Mat3::from_cols(Vec3::X, Vec3::X, Vec3::X),
        ]);
        let mut out = vec![svd3(&Mat3::IDENTITY); mats.len()];
        let same = |a: &Svd, b: &Svd| {
            let nan_eq = |x: f32, y: f32| x == y || (x.is_nan() && y.is_nan());
            let m = |p: Mat3, q: Mat3| {
                p.to_cols_array().iter().zip(q.to_cols_array()).all(|(x, y)| nan_eq(*x, y))
            };
            m(a.u, b.u)
                && m(a.v, b.v)
                && a.sigma.to_array().iter().zip(b.sigma.to_array()).all(|(x, y)| nan_eq(*x, y))
        };
        let _lock = FORCE_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        for forced in [false, true] {
            FORCE_BASELINE.store(forced, std::sync::atomic::Ordering::Relaxed);
            svd3_many(&mats, &mut out);
            for (a, o) in mats.iter().zip(&out) {
                assert!(same(&svd3(a), o), "{a:?}: {o:?} vs {:?}", svd3(a));
            }
            let tail = &mats[..5];
            svd3_many(tail, &mut out[..5]);
            assert!(tail.iter().zip(&out).all(|(a, o)| same(&svd3(a), o)));
        }
        FORCE_BASELINE.store(false, std::sync::atomic::Ordering::Relaxed);
    }

    #[test]
    fn polar_gives_rotation_times_symmetric() {
        let a = Mat3::from_rotation_y(0.8)
            * Mat3::from_cols_array(&[1.2, 0.1, 0.0, 0.1, 0.9, 0.05, 0.0, 0.05, 1.1]);
        let (r, s) = polar(&a);
        assert!(((r * s) - a).abs().max_element_all() < 1e-5);
        assert!((s - s.transpose()).abs().max_element_all() < 1e-6);
        assert!((r - Mat3::from_rotation_y(0.8)).abs().max_element_all() < 1e-5);
    }

    trait MaxAll {
        fn max_element_all(&self) -> f32;
    }
    impl MaxAll for Mat3 {
        fn max_element_all(&self) -> f32 {
            self.to_cols_array().iter().fold(0.0f32, |m, x| m.max(*x))
        }
    }
}
