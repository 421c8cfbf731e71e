// Shared by the MPM kernels (`mpm_*.wgsl`; each is this file followed by the kernel's own
// bindings and entry point): the layouts of the buffers, the 3×3 SVD, the constitutive models
// and the boundary conditions, each a port of the CPU code it names, operation for operation
// where f32 allows (the CPU takes some steps in f64; WGSL has none).
//
// Finiteness is tested on the bits: WGSL compilers may assume that no float is NaN or infinite.

struct Params {
    n: vec3<u32>,
    count: u32,
    origin: vec3<f32>,
    dx: f32,
    gravity: vec3<f32>,
    dt: f32,
    // The safe region of positions (physics::fast::safe_region).
    safe_lo: vec3<f32>,
    inv_dx: f32,
    safe_hi: vec3<f32>,
    damping: f32,
    rpic: f32,
    grid_boundaries: u32,
    particle_boundaries: u32,
    row_threads: u32,
}

// Every per-particle and per-Gaussian array holds at most 16 bytes an element, so one storage
// binding holds as many particles as it can (the binding limit over 16): physics::Particles as
// `pos` (x, mass), `vel` (v, V⁰), C and F as three arrays of columns each (`c0`..`c2`,
// `f0`..`f2`, w unused), `aux` (bits of the yield stress and log J_P, material, id).
//
// What P2G gathers of a particle, in cell order, in four arrays (`t0`..`t3`): the fractional
// offset and mass, the momentum, and the affine matrix m C − dt V⁰ (4/dx²) τ packed by
// columns into the remaining nine numbers (`pack_affine`, `affine_of`).
fn pack_affine(a: mat3x3<f32>, momentum: vec3<f32>) -> array<vec4<f32>, 3> {
    return array<vec4<f32>, 3>(
        vec4<f32>(momentum, a[0].x),
        vec4<f32>(a[0].y, a[0].z, a[1].x, a[1].y),
        vec4<f32>(a[1].z, a[2].x, a[2].y, a[2].z),
    );
}

fn affine_of(t1: vec4<f32>, t2: vec4<f32>, t3: vec4<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(t1.w, t2.x, t2.y), vec3<f32>(t2.z, t2.w, t3.x), t3.yzw);
}

fn columns(a: vec4<f32>, b: vec4<f32>, c: vec4<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a.xyz, b.xyz, c.xyz);
}

// physics::Material: model code (MODEL_*), Lamé parameters, density, model parameters.
struct Material {
    model: u32,
    mu: f32,
    lambda: f32,
    density: f32,
    p: vec4<f32>,
}

// A grid or particle condition (physics::boundary), fields by kind (see gpu/mpm.rs).
struct Boundary {
    kind: u32,
    surface: u32,
    count: u32,
    friction: f32,
    a: vec4<f32>,
    b: vec4<f32>,
    c: vec4<f32>,
    d: vec4<f32>,
}

// The incremental kinematics of one Gaussian (by id) in four arrays (`k0`..`k3`): the
// columns of its rotation R with the covariance a's xx, xy, xz, then a's yy, yz, zz.
fn kin_rotation(k0: vec4<f32>, k1: vec4<f32>, k2: vec4<f32>) -> mat3x3<f32> {
    return columns(k0, k1, k2);
}

fn kin_covariance(k0: vec4<f32>, k1: vec4<f32>, k2: vec4<f32>, k3: vec4<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(
        vec3<f32>(k0.w, k1.w, k2.w),
        vec3<f32>(k1.w, k3.x, k3.y),
        vec3<f32>(k2.w, k3.y, k3.z),
    );
}

const MODEL_FIXED_COROTATED: u32 = 0u;
const MODEL_NEO_HOOKEAN: u32 = 1u;
const MODEL_VON_MISES: u32 = 2u;
const MODEL_DRUCKER_PRAGER: u32 = 3u;
const MODEL_HERSCHEL_BULKLEY: u32 = 4u;
const MODEL_SNOW: u32 = 5u;
const MODEL_PLASTICINE: u32 = 6u;
const MODEL_FLUID: u32 = 7u;

// The model of every particle of a job that has one (`ANY_MODEL` when it has several): the
// transfer kernel is compiled for it, so a GPU keeps no registers for the other models' code and
// a software adapter, running every case of a switch under a mask, skips theirs.
const ANY_MODEL: u32 = 4294967295u;
override ONLY_MODEL: u32 = ANY_MODEL;

fn model_of(mat: Material) -> u32 {
    return select(mat.model, ONLY_MODEL, ONLY_MODEL != ANY_MODEL);
}

const SURFACE_STICKY: u32 = 0u;
const SURFACE_SLIP: u32 = 1u;
const SURFACE_SEPARATE: u32 = 2u;
const SURFACE_FRICTION: u32 = 3u;

const GRID_WALLS: u32 = 0u;
const GRID_HALF_SPACE: u32 = 1u;
const GRID_SPHERE: u32 = 2u;
const GRID_CUBOID: u32 = 3u;
const GRID_RELEASE: u32 = 4u;

const PARTICLE_IMPULSE: u32 = 0u;
const PARTICLE_KICK: u32 = 1u;
const PARTICLE_TRANSLATION: u32 = 2u;
const PARTICLE_ROTATION: u32 = 3u;
const PARTICLE_RELEASE: u32 = 4u;

// Stats words: clamped particles, non-finite particles at the frame's last substep, the
// largest speed (f32 bits; non-negative floats order as their bits), the first substep with a
// non-finite particle and the first with a particle faster than a cell a substep.
const STAT_CLAMPED: u32 = 0u;
const STAT_NON_FINITE: u32 = 1u;
const STAT_MAX_SPEED: u32 = 2u;
const STAT_FIRST_NON_FINITE: u32 = 3u;
const STAT_FIRST_RUNAWAY: u32 = 4u;

fn linear_id(gid: vec3<u32>, row_threads: u32) -> u32 {
    return gid.y * row_threads + gid.x;
}

// Bit for bit, so that a NaN equals itself and -0 differs from 0.
fn same_bits(a: vec3<f32>, b: vec3<f32>) -> bool {
    return all(bitcast<vec3<u32>>(a) == bitcast<vec3<u32>>(b));
}

fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

fn finite3(v: vec3<f32>) -> bool {
    return finite(v.x) && finite(v.y) && finite(v.z);
}

fn finite_mat(m: mat3x3<f32>) -> bool {
    return finite3(m[0]) && finite3(m[1]) && finite3(m[2]);
}

fn nan() -> f32 {
    return bitcast<f32>(0x7fc00000u);
}

// x clamped to [lo, hi], a NaN coordinate to lo (glam's clamp, as the CPU applies it).
fn clamp_safe(x: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>) -> vec3<f32> {
    var r = x;
    for (var k = 0; k < 3; k++) {
        if !finite(r[k]) && (bitcast<u32>(r[k]) & 0x007fffffu) != 0u {
            r[k] = lo[k];
        }
        r[k] = min(max(r[k], lo[k]), hi[k]);
    }
    return r;
}

// GridSpec::stencil: the B-spline base ⌊x/dx − 0.5⌋, kept inside a grid of n nodes a side (so
// its 3×3×3 nodes exist), and the offset x/dx − base from that base. x/dx is x·(1/dx), as on the
// CPU: a multiplication is rounded exactly on every Vulkan device, a division may be 2.5 ulp off.
// A particle clamped to the safe region's low edge has x/dx = 0.5 but for the rounding, which
// may take it below, to base −1: from the kept base 0 its offset still gives the right weights.
struct Stencil {
    base: vec3<u32>,
    fx: vec3<f32>,
}

fn stencil(x: vec3<f32>, origin: vec3<f32>, inv_dx: f32, n: vec3<u32>) -> Stencil {
    let xg = (x - origin) * inv_dx;
    let base = clamp(vec3<i32>(floor(xg - vec3<f32>(0.5))), vec3<i32>(0), vec3<i32>(n) - vec3<i32>(3));
    return Stencil(vec3<u32>(base), xg - vec3<f32>(base));
}

// The base cell of a key (node_index's inverse).
fn cell_of_key(key: u32, n: vec3<u32>) -> vec3<u32> {
    let xy = key / n.z;
    return vec3<u32>(xy / n.y, xy % n.y, key % n.z);
}

// A node's index in the grid's arrays; of a base cell, its key for the sort by cell.
fn node_index(node: vec3<u32>, n: vec3<u32>) -> u32 {
    return (node.x * n.y + node.y) * n.z + node.z;
}

// grid::bspline_weights, axis by axis: w[a] for the nodes base + a.
fn bspline(f: vec3<f32>) -> array<vec3<f32>, 3> {
    let a = vec3<f32>(1.5) - f;
    let b = f - vec3<f32>(1.0);
    let c = f - vec3<f32>(0.5);
    return array<vec3<f32>, 3>(0.5 * a * a, vec3<f32>(0.75) - b * b, 0.5 * c * c);
}

// bspline(f)[o.x].x, [o.y].y, [o.z].z: the weights along each axis of the node at offset o from
// the base node, the same arithmetic as `bspline`, without an array indexed by a variable
// (which a GPU keeps in slow local memory rather than registers).
fn bspline_at(f: vec3<f32>, o: vec3<u32>) -> vec3<f32> {
    let a = vec3<f32>(1.5) - f;
    let b = f - vec3<f32>(1.0);
    let c = f - vec3<f32>(0.5);
    let middle = select(0.5 * c * c, vec3<f32>(0.75) - b * b, o == vec3<u32>(1u));
    return select(middle, 0.5 * a * a, o == vec3<u32>(0u));
}

fn identity3() -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
}

fn diagonal3(d: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(d.x, 0.0, 0.0), vec3<f32>(0.0, d.y, 0.0), vec3<f32>(0.0, 0.0, d.z));
}

// solver::rpic.
fn rpic(c: mat3x3<f32>, r: f32) -> mat3x3<f32> {
    if r < -0.001 {
        return mat3x3<f32>();
    }
    if r == 0.0 {
        return c;
    }
    return (1.0 - r) * c + (0.5 * r) * (c - transpose(c));
}

// ---- SVD (math::svd::svd3: scaled by a power of two, cyclic Jacobi on AᵀA with McAdams'
// half-angle rotations, U by Gram–Schmidt of A V; U, V proper rotations, σ₃ signed).

struct Svd {
    u: mat3x3<f32>,
    s: vec3<f32>,
    v: mat3x3<f32>,
}

const SVD_GAMMA: f32 = 5.828427;
const SVD_SWEEPS: i32 = 6;
const SVD_OFF_TOLERANCE: f32 = 3e-8;
const FRAC_1_SQRT_2: f32 = 0.70710677;

fn jacobi(
    spp: ptr<function, f32>,
    sqq: ptr<function, f32>,
    spq: ptr<function, f32>,
    spr: ptr<function, f32>,
    sqr: ptr<function, f32>,
    vp: ptr<function, vec3<f32>>,
    vq: ptr<function, vec3<f32>>,
) {
    let app = *spp;
    let aqq = *sqq;
    let apq = *spq;
    // Entries too small to matter rotate by 0 (the CPU's `skip`).
    if abs(apq) < 2e-18 {
        return;
    }
    let ch = app - aqq;
    let sh = 0.5 * apq;
    let ch2 = ch * ch;
    let sh2 = sh * sh;
    let inv = 1.0 / (ch2 + sh2);
    let good = SVD_GAMMA * sh2 < ch2;
    let c = select(FRAC_1_SQRT_2, (ch2 - sh2) * inv, good);
    let s = select(FRAC_1_SQRT_2, 2.0 * ch * sh * inv, good);
    let cc = c * c;
    let ss = s * s;
    let cs = c * s;
    *spp = cc * app + 2.0 * cs * apq + ss * aqq;
    *sqq = ss * app - 2.0 * cs * apq + cc * aqq;
    *spq = (cc - ss) * apq + cs * (aqq - app);
    let apr = *spr;
    let aqr = *sqr;
    *spr = c * apr + s * aqr;
    *sqr = c * aqr - s * apr;
    let a = *vp;
    let b = *vq;
    *vp = a * c + b * s;
    *vq = b * c + a * (-s);
}

fn svd_order(
    n1: ptr<function, f32>,
    n2: ptr<function, f32>,
    b1: ptr<function, vec3<f32>>,
    b2: ptr<function, vec3<f32>>,
    v1: ptr<function, vec3<f32>>,
    v2: ptr<function, vec3<f32>>,
) {
    if *n1 < *n2 {
        let n = *n1;
        *n1 = *n2;
        *n2 = n;
        let b = *b1;
        *b1 = *b2;
        *b2 = -b;
        let v = *v1;
        *v1 = *v2;
        *v2 = -v;
    }
}

fn any_orthonormal(v: vec3<f32>) -> vec3<f32> {
    let sign = select(1.0, -1.0, v.z < 0.0);
    let a = -1.0 / (sign + v.z);
    let b = v.x * v.y * a;
    return vec3<f32>(b, sign + v.y * v.y * a, -v.y);
}

// A vector within a few ulp of unit length brought to it by one Newton step for 1/|v| from 1
// (math::svd's `unit_again`): multiplications and additions only, which every Vulkan device
// rounds exactly, where the sqrt and division that made v may be a few ulp off, the same way
// each time on a GPU, and a plastic return compounds that every substep. As v + v·h with the
// small h = (1 − |v|²)/2, so each entry rounds on its own: a factor 1 + h rounded near 1,
// where floats below are twice as close as above, would shrink U Σ Vᵀ's volume on average.
fn unit_again(v: vec3<f32>) -> vec3<f32> {
    return v + v * half_deficit(v);
}

// (1 − |v|²)/2 for v near unit length, to some 1e-12, where |v|² rounded to f32 would leave h
// only to steps of 3e-8 below 1 and 6e-8 above: then a correction of one step below is never
// applied and one above always is, and U Σ Vᵀ loses 5e-8 of its volume on average (math::svd
// computes h in f64). Here |v|² is summed in 64-bit fixed point from integers: each entry at
// 2⁻³¹ (exact for |v_i| ≥ 2⁻⁸), squared as 16-bit halves into two words, 1 subtracted, and the
// small difference converted back. Not by Knuth's exact sums in f32: a compiler may fold
// (a + b) − a to b (lavapipe's does), and their errors come out 0.
fn half_deficit(v: vec3<f32>) -> f32 {
    // Far from unit length, or not finite: as rounded. Within, each |v_i| < 1.23, so the words
    // below cannot overflow.
    let rounded = dot(v, v);
    if !(abs(rounded - 1.0) < 0.5) {
        return 0.5 * (1.0 - rounded);
    }
    let x = vec3<u32>(round(abs(v) * 2147483648.0));
    let a = x >> vec3<u32>(16u);
    let b = x & vec3<u32>(0xffffu);
    // x² = a² 2³² + 2ab 2¹⁶ + b²: the high words a² + (ab >> 15), the low words b² and ab << 17.
    let ab = a * b;
    let high = a * a + (ab >> vec3<u32>(15u));
    let low0 = b * b;
    let low1 = ab << vec3<u32>(17u);
    var low = 0u;
    var carries = 0u;
    for (var k = 0; k < 3; k++) {
        for (var w = 0; w < 2; w++) {
            let word = select(low1[k], low0[k], w == 0);
            let sum = low + word;
            carries += select(0u, 1u, sum < word);
            low = sum;
        }
    }
    // |v|² − 1 in units of 2⁻⁶², with 1 = 2³⁰ in the high word; small, so the high word fits i32.
    let over = bitcast<i32>(high.x + high.y + high.z + carries - 0x40000000u);
    let excess = f32(over) * 4294967296.0 + f32(low);
    return ldexp(-excess, -63);
}

fn svd3(m: mat3x3<f32>) -> Svd {
    if !finite_mat(m) {
        return Svd(identity3(), vec3<f32>(nan()), identity3());
    }
    let big = max(max(max(abs(m[0]), abs(m[1])), abs(m[2])), vec3<f32>(0.0));
    let top = max(max(big.x, big.y), big.z);
    if top == 0.0 {
        return Svd(identity3(), vec3<f32>(0.0), identity3());
    }
    // 2^−e with top = 2^e·(1.x), exact; e kept where both 2^e and 2^−e are normal.
    let e = clamp(i32((bitcast<u32>(top) >> 23u) & 0xffu) - 127, -126, 126);
    let scale = bitcast<f32>(u32(127 - e) << 23u);
    let unscale = bitcast<f32>(u32(127 + e) << 23u);
    let a = m * scale;
    let c0 = a[0];
    let c1 = a[1];
    let c2 = a[2];
    var s00 = dot(c0, c0);
    var s11 = dot(c1, c1);
    var s22 = dot(c2, c2);
    var s01 = dot(c0, c1);
    var s02 = dot(c0, c2);
    var s12 = dot(c1, c2);
    var v0 = vec3<f32>(1.0, 0.0, 0.0);
    var v1 = vec3<f32>(0.0, 1.0, 0.0);
    var v2 = vec3<f32>(0.0, 0.0, 1.0);
    for (var sweep = 0; sweep < SVD_SWEEPS; sweep++) {
        let off = max(max(abs(s01), abs(s02)), abs(s12));
        let diag = max(max(s00, s11), s22);
        if off <= SVD_OFF_TOLERANCE * diag {
            break;
        }
        jacobi(&s00, &s11, &s01, &s02, &s12, &v0, &v1);
        jacobi(&s00, &s22, &s02, &s01, &s12, &v0, &v2);
        jacobi(&s11, &s22, &s12, &s01, &s02, &v1, &v2);
    }
    v0 = unit_again(v0);
    v1 = unit_again(v1);
    v2 = unit_again(v2);
    var b0 = a * v0;
    var b1 = a * v1;
    var b2 = a * v2;
    var n0 = dot(b0, b0);
    var n1 = dot(b1, b1);
    var n2 = dot(b2, b2);
    svd_order(&n0, &n1, &b0, &b1, &v0, &v1);
    svd_order(&n0, &n2, &b0, &b2, &v0, &v2);
    svd_order(&n1, &n2, &b1, &b2, &v1, &v2);
    var s0 = sqrt(n0);
    var u0 = vec3<f32>(1.0, 0.0, 0.0);
    if 1e-30 < s0 {
        u0 = unit_again(b0 * (1.0 / s0));
        s0 = dot(u0, b0);
    }
    let r1 = b1 - u0 * dot(u0, b1);
    var s1 = sqrt(dot(r1, r1));
    var u1 = any_orthonormal(u0);
    if 1e-30 < s1 {
        u1 = unit_again(r1 * (1.0 / s1));
        s1 = dot(u1, r1);
    }
    let u2 = cross(u0, u1);
    let sigma = vec3<f32>(s0, s1, dot(u2, b2));
    return Svd(mat3x3<f32>(u0, u1, u2), sigma * unscale, mat3x3<f32>(v0, v1, v2));
}

// ---- Constitutive models (physics::material::project_and_stress).

const SIGMA_FLOOR: f32 = 0.01;
const LOG_JP_LIMIT: f32 = 20.0;
const FLUID_J_MIN: f32 = 0.1;
const FLUID_J_MAX: f32 = 10.0;
const STRESS_LIMIT: f32 = 1e30;
const SQRT_2_3: f32 = 0.8164966;

// F_E, τ and the plastic state after one particle's return mapping.
struct Projected {
    f: mat3x3<f32>,
    tau: mat3x3<f32>,
    yield_stress: f32,
    log_jp: f32,
}

// A principal-space projection: whether σ changed, the new σ and the new plastic state.
struct Plastic {
    changed: bool,
    sigma: vec3<f32>,
    yield_stress: f32,
    log_jp: f32,
}

// Principal stretches e^ε of log strains ε.
fn stretch_of_strain(e: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(exp_reduced(e.x), exp_reduced(e.y), exp_reduced(e.z));
}

// Principal log strains.
fn log_strain(s: vec3<f32>) -> vec3<f32> {
    let c = max(s, vec3<f32>(SIGMA_FLOOR));
    return vec3<f32>(ln_reduced(c.x), ln_reduced(c.y), ln_reduced(c.z));
}

fn floored(s: vec3<f32>) -> bool {
    return any(s < vec3<f32>(SIGMA_FLOOR));
}

fn clamp_stress(t: vec3<f32>) -> vec3<f32> {
    return clamp(t, vec3<f32>(-STRESS_LIMIT), vec3<f32>(STRESS_LIMIT));
}

fn hencky_principal(mu: f32, lambda: f32, s: vec3<f32>) -> vec3<f32> {
    let eps = log_strain(s);
    let tr = eps.x + eps.y + eps.z;
    return clamp_stress(2.0 * mu * eps + vec3<f32>(lambda * tr));
}

fn fixed_corotated_principal(mu: f32, lambda: f32, s: vec3<f32>) -> vec3<f32> {
    let j = s.x * s.y * s.z;
    return clamp_stress(2.0 * mu * (s - vec3<f32>(1.0)) * s + vec3<f32>(lambda * j * (j - 1.0)));
}

// U diag(d) Uᵀ, exactly symmetric.
fn rotate_diagonal(u: mat3x3<f32>, d: vec3<f32>) -> mat3x3<f32> {
    var t: mat3x3<f32>;
    for (var i = 0; i < 3; i++) {
        for (var j = i; j < 3; j++) {
            let e = u[0][i] * u[0][j] * d.x + u[1][i] * u[1][j] * d.y + u[2][i] * u[2][j] * d.z;
            t[j][i] = e;
            t[i][j] = e;
        }
    }
    return t;
}

fn compose(svd: Svd, s: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(svd.u[0] * s.x, svd.u[1] * s.y, svd.u[2] * s.z) * transpose(svd.v);
}

fn von_mises(s: vec3<f32>, mu: f32, yield_stress: f32) -> Plastic {
    let eps = log_strain(s);
    let tr = eps.x + eps.y + eps.z;
    let dev = eps - vec3<f32>(tr / 3.0);
    let norm = length(dev);
    let tau_y = max(yield_stress, 0.0);
    if norm > 0.0 && 2.0 * mu * norm > tau_y {
        let dgamma = norm - tau_y / (2.0 * mu);
        // yield_stress carries Δγ back to the caller.
        return Plastic(true, stretch_of_strain(eps - (dgamma / norm) * dev), dgamma, 0.0);
    }
    return Plastic(floored(s), max(s, vec3<f32>(SIGMA_FLOOR)), 0.0, 0.0);
}

fn drucker_prager(
    s: vec3<f32>,
    mu: f32,
    lambda: f32,
    alpha: f32,
    cohesion: f32,
    log_jp: f32,
) -> Plastic {
    let eps = log_strain(s) + vec3<f32>(log_jp / 3.0);
    let shifted = eps - vec3<f32>(cohesion);
    let tr = shifted.x + shifted.y + shifted.z;
    if tr > 0.0 {
        return Plastic(true, vec3<f32>(exp_reduced(cohesion)), 0.0, min(tr, LOG_JP_LIMIT));
    }
    let dev = eps - vec3<f32>((eps.x + eps.y + eps.z) / 3.0);
    let norm = length(dev);
    let dgamma = norm + (3.0 * lambda + 2.0 * mu) / (2.0 * mu) * tr * alpha;
    if dgamma > 0.0 && norm > 0.0 {
        return Plastic(true, stretch_of_strain(eps - min(dgamma / norm, 1.0) * dev), 0.0, 0.0);
    }
    if log_jp != 0.0 || floored(s) {
        return Plastic(true, stretch_of_strain(eps), 0.0, 0.0);
    }
    return Plastic(false, s, 0.0, 0.0);
}

// material::herschel_bulkley_overstress in f32 (Newton on ln z for h ≠ 1).
fn herschel_bulkley_overstress(y: f32, eta: f32, h: f32, c: f32) -> f32 {
    if !(y > 0.0) || !(eta > 0.0) {
        return 0.0;
    }
    if !finite(eta) || !(c > 0.0) {
        return y;
    }
    if h == 1.0 || !(h > 0.0) || !finite(h) {
        return y / (1.0 + c / eta);
    }
    let p = 1.0 / h;
    let ln_k = ln_reduced(c / eta) + (p - 1.0) * ln_reduced(y / eta);
    let ln2 = 0.6931472;
    let hi = min(-ln_k / p, 0.0);
    let lo = min(-ln2, (-ln2 - ln_k) / p);
    var u = hi;
    for (var i = 0; i < 100; i++) {
        let a = exp_reduced(u);
        let b = exp_reduced(ln_k + p * u);
        let phi = a + b - 1.0;
        if phi <= 0.0 {
            break;
        }
        let step = phi / (a + p * b);
        u = max(u - step, lo);
        if step <= 1e-7 * (1.0 + abs(u)) {
            break;
        }
    }
    return y * exp_reduced(u);
}

fn herschel_bulkley(
    s: vec3<f32>,
    mu: f32,
    yield_stress: f32,
    viscosity: f32,
    flow_index: f32,
    dt: f32,
) -> Plastic {
    let eps = log_strain(s);
    let tr = eps.x + eps.y + eps.z;
    let dev = eps - vec3<f32>(tr / 3.0);
    let norm = length(dev);
    let s_norm = 2.0 * mu * norm;
    let y = s_norm - SQRT_2_3 * max(yield_stress, 0.0);
    if y > 0.0 && norm > 0.0 {
        let b_bar = vec3<f32>(exp_reduced(2.0 * dev.x), exp_reduced(2.0 * dev.y), exp_reduced(2.0 * dev.z));
        let mu_hat = mu * (b_bar.x + b_bar.y + b_bar.z) / 3.0;
        let x = herschel_bulkley_overstress(y, viscosity, flow_index, 2.0 * mu_hat * dt);
        let s_new = s_norm - y + x;
        let e = (s_new / s_norm) * dev + vec3<f32>(tr / 3.0);
        return Plastic(true, stretch_of_strain(e), yield_stress, 0.0);
    }
    return Plastic(floored(s), max(s, vec3<f32>(SIGMA_FLOOR)), yield_stress, 0.0);
}

fn snow(s: vec3<f32>, theta_c: f32, theta_s: f32, log_jp: f32) -> Plastic {
    let clamped = clamp(s, vec3<f32>(1.0 - theta_c), vec3<f32>(1.0 + theta_s));
    if all(clamped == s) {
        return Plastic(false, s, 0.0, log_jp);
    }
    let eps_trial = log_strain(s);
    let moved = (eps_trial.x + eps_trial.y + eps_trial.z)
        - (ln_reduced(clamped.x) + ln_reduced(clamped.y) + ln_reduced(clamped.z));
    return Plastic(true, clamped, 0.0, clamp(log_jp + moved, -LOG_JP_LIMIT, LOG_JP_LIMIT));
}

// exp(ξ (1 − J_P)), its exponent capped below f32 overflow.
fn snow_hardening(xi: f32, log_jp: f32) -> f32 {
    let jp = exp_reduced(clamp(log_jp, -LOG_JP_LIMIT, LOG_JP_LIMIT));
    return exp_reduced(min(xi * (1.0 - jp), 80.0));
}

// The kernels call no driver's exp or log: Vulkan lets those be 3 ulp off (a log 2⁻²¹ absolute
// within [0.5, 2], which is 5e-4 of ln J at a fluid's J ≈ 0.999), the same way each time, and a
// plastic return that takes ln σ and gives back e^ε every substep would compound that into a
// drift of volume. These reduce the argument exactly (x = m·2ᵏ) and sum a series with
// multiplications, additions and one corrected division, which every device rounds as the CPU
// does.

// ln 2 as LN2_HI + LN2_LO: LN2_HI has 15 significant bits, so k·LN2_HI is exact for |k| < 512.
const LN2_HI: f32 = 0.693145751953125;
const LN2_LO: f32 = 1.4286068e-6;
const LOG2_E: f32 = 1.442695;
const HALF_LN2: f32 = 0.34657359;
const SQRT_2: f32 = 1.4142135;
// The series' coefficients 1/n, rounded once here rather than divided by a driver.
const THIRD: f32 = 0.33333334;
const SIXTH: f32 = 0.16666667;
const SEVENTH: f32 = 0.14285715;
const NINTH: f32 = 0.11111111;
const ELEVENTH: f32 = 0.09090909;

// a / b as the CPU rounds it, but in rare ties: Vulkan lets a GPU's division be 2.5 ulp off,
// the same way each time. One Newton step, q + (a − q·b)/b, takes the quotient back to within
// the rounding of its last addition, and where the division was exact already (the residual
// under half an ulp) the sum rounds back to the same quotient. The residual is summed from
// q·b's four products of 12-bit halves, each exact in f32 and a few ulp of a from each other,
// so neither a device that fuses a multiply with an add nor one that never does changes it
// (an fma-based residual would be exact only on the first: lavapipe's fma rounds twice).
fn quotient(a: f32, b: f32) -> f32 {
    let q = a / b;
    if !(abs(q) < 1e30 && abs(b) < 1e30) {
        return q;
    }
    let qh = high_half(q);
    let ql = q - qh;
    let bh = high_half(b);
    let bl = b - bh;
    let residual = ((a - qh * bh) - (qh * bl + ql * bh)) - ql * bl;
    return q + residual / b;
}

// quotient(a, b) of each component.
fn divided(a: vec3<f32>, b: f32) -> vec3<f32> {
    return vec3<f32>(quotient(a.x, b), quotient(a.y, b), quotient(a.z, b));
}

// x with the low 12 bits of its significand cleared: 12 significant bits, so products of two
// such halves are exact in f32, and x − high_half(x) is exact too.
fn high_half(x: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(x) & 0xfffff000u);
}

// ln x for x > 0: x = m·2ᵏ with m in [√½, √2), and ln m = 2 atanh(s) with s = (m − 1)/(m + 1),
// |s| < 0.172, whose series to s¹¹ leaves out less than 6e-11 of it. m − 1 is exact there.
fn ln_reduced(x: f32) -> f32 {
    if !(x >= 1.2e-38 && x <= 3.4e38) {
        return log(x); // zero, subnormal, infinite or NaN: as the driver has it
    }
    let bits = bitcast<u32>(x);
    var k = i32((bits >> 23u) & 0xffu) - 127;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f800000u);
    if m >= SQRT_2 {
        m = m * 0.5;
        k = k + 1;
    }
    let u = m - 1.0;
    let s = quotient(u, 2.0 + u);
    let s2 = s * s;
    let series = 2.0 * s * (1.0 + s2 * (THIRD + s2 * (0.2 + s2 * (SEVENTH + s2 * (NINTH
        + s2 * ELEVENTH)))));
    let kf = f32(k);
    return kf * LN2_HI + (kf * LN2_LO + series);
}

// eˣ − 1 for |x| ≤ ln 2 / 2, without the cancellation of eˣ − 1 near 0: the Taylor series in
// Horner form, whose first term left out, x¹⁰/10!, is below 3e-11 of it.
fn expm1_series(x: f32) -> f32 {
    return x * (1.0 + x * 0.5 * (1.0 + x * THIRD * (1.0 + x * 0.25 * (1.0 + x * 0.2
        * (1.0 + x * SIXTH * (1.0 + x * SEVENTH * (1.0 + x * 0.125 * (1.0 + x * NINTH))))))));
}

// eˣ: x = k ln 2 + r with |r| ≤ ln 2 / 2, e^r from the series, and 2ᵏ applied exactly.
fn exp_reduced(x: f32) -> f32 {
    if abs(x) <= HALF_LN2 {
        return 1.0 + expm1_series(x);
    }
    if !(abs(x) < 87.0) {
        return exp(x); // overflowing, nearly underflowing or NaN: as the driver has it
    }
    let k = round(x * LOG2_E);
    let r = (x - k * LN2_HI) - k * LN2_LO;
    return ldexp(1.0 + expm1_series(r), i32(k));
}

fn exp_minus_one(x: f32) -> f32 {
    if abs(x) <= HALF_LN2 {
        return expm1_series(x);
    }
    return exp_reduced(x) - 1.0;
}

// J^(1/3) for J > 0, one Newton step after pow: a driver's pow(J, 1/3) is exp2(log2(J) / 3),
// whose error near 1 is a large part of the deviation from 1 that the fluid's pressure comes from.
fn cube_root(j: f32) -> f32 {
    let y = pow(j, 1.0 / 3.0);
    return y - (y * y * y - j) / (3.0 * y * y);
}

// −p J with p = K (J^(−γ) − 1), the CPU's fluid_pressure_term. The CPU works in f64; here
// J^(−γ) − 1 is e^(−γ ln J) − 1 from the two functions above, because pow(J, −γ) − 1 in f32
// keeps only the digits of J^(−γ) that differ from 1.
fn fluid_stress(bulk_modulus: f32, gamma: f32, j: f32) -> mat3x3<f32> {
    let p = bulk_modulus * exp_minus_one(-gamma * ln_reduced(j));
    return diagonal3(vec3<f32>(clamp(-p * j, -STRESS_LIMIT, STRESS_LIMIT)));
}

fn principal_stress(model: u32, mat: Material, sigma: vec3<f32>, log_jp: f32) -> vec3<f32> {
    switch model {
        case MODEL_FIXED_COROTATED: {
            return fixed_corotated_principal(mat.mu, mat.lambda, sigma);
        }
        case MODEL_SNOW: {
            let h = snow_hardening(mat.p.z, log_jp);
            return fixed_corotated_principal(mat.mu * h, mat.lambda * h, sigma);
        }
        default: {
            return hencky_principal(mat.mu, mat.lambda, sigma);
        }
    }
}

// Return mapping and Kirchhoff stress of one particle (material::project_and_stress).
fn project_and_stress(mat: Material, f_trial: mat3x3<f32>, yield0: f32, log_jp0: f32, dt: f32) -> Projected {
    let mu = mat.mu;
    let lambda = mat.lambda;
    let model = model_of(mat);
    switch model {
        case MODEL_NEO_HOOKEAN: {
            let j = max(determinant(f_trial), SIGMA_FLOOR * SIGMA_FLOOR * SIGMA_FLOOR);
            let b = f_trial * transpose(f_trial);
            let tau = mu * (b - identity3()) + diagonal3(vec3<f32>(lambda * ln_reduced(j)));
            return Projected(f_trial, tau, yield0, log_jp0);
        }
        case MODEL_FLUID: {
            let j = clamp(determinant(f_trial), FLUID_J_MIN, FLUID_J_MAX);
            let f_e = diagonal3(vec3<f32>(cube_root(j)));
            let je = clamp(determinant(f_e), FLUID_J_MIN, FLUID_J_MAX);
            return Projected(f_e, fluid_stress(mat.p.x, mat.p.y, je), yield0, log_jp0);
        }
        default: {}
    }
    let svd = svd3(f_trial);
    if model == MODEL_PLASTICINE && yield0 <= 0.0 {
        // Failed: stress-free debris keeping the rotation of F_trial.
        return Projected(svd.u * transpose(svd.v), mat3x3<f32>(), yield0, log_jp0);
    }
    var plastic = Plastic(false, svd.s, yield0, log_jp0);
    switch model {
        case MODEL_VON_MISES: {
            let r = von_mises(svd.s, mu, yield0);
            plastic = Plastic(r.changed, r.sigma, yield0 + 2.0 * mu * mat.p.y * r.yield_stress, log_jp0);
        }
        case MODEL_PLASTICINE: {
            let r = von_mises(svd.s, mu, yield0);
            plastic = Plastic(r.changed, r.sigma, yield0 - mat.p.y * r.yield_stress, log_jp0);
        }
        case MODEL_DRUCKER_PRAGER: {
            let r = drucker_prager(svd.s, mu, lambda, mat.p.x, mat.p.y, log_jp0);
            plastic = Plastic(r.changed, r.sigma, yield0, r.log_jp);
        }
        case MODEL_HERSCHEL_BULKLEY: {
            let r = herschel_bulkley(svd.s, mu, yield0, mat.p.y, mat.p.z, dt);
            plastic = Plastic(r.changed, r.sigma, yield0, log_jp0);
        }
        case MODEL_SNOW: {
            let r = snow(svd.s, mat.p.x, mat.p.y, log_jp0);
            plastic = Plastic(r.changed, r.sigma, yield0, r.log_jp);
        }
        default: {}
    }
    var f_e = f_trial;
    var sigma = svd.s;
    if plastic.changed {
        f_e = compose(svd, plastic.sigma);
        sigma = plastic.sigma;
    }
    var tau = mat3x3<f32>();
    if !(model == MODEL_PLASTICINE && plastic.yield_stress <= 0.0) {
        tau = rotate_diagonal(svd.u, principal_stress(model, mat, sigma, plastic.log_jp));
    }
    return Projected(f_e, tau, plastic.yield_stress, plastic.log_jp);
}

// ---- Boundary conditions (physics::boundary::{apply_surface, apply_grid, apply_particle}).

fn in_window(time: f32, start: f32, end: f32) -> bool {
    return time >= start && time < end;
}

fn apply_surface(surface: u32, friction: f32, n: vec3<f32>, v: vec3<f32>) -> vec3<f32> {
    let vn = dot(v, n);
    switch surface {
        case SURFACE_STICKY: {
            return vec3<f32>(0.0);
        }
        case SURFACE_SLIP: {
            return v - vn * n;
        }
        case SURFACE_SEPARATE: {
            if vn < 0.0 {
                return v - vn * n;
            }
            return v;
        }
        default: {
            if vn >= 0.0 {
                return v;
            }
            let vt = v - vn * n;
            let speed = length(vt);
            if speed <= -friction * vn {
                return vec3<f32>(0.0);
            }
            return vt * (1.0 + friction * vn / speed);
        }
    }
}

fn released_layers(layers: u32, start: f32, end: f32, time: f32) -> i32 {
    if layers == 0u || !in_window(time, start, end) {
        return -1;
    }
    let released = floor((time - start) / (end - start) * f32(layers));
    if released < f32(layers) {
        return i32(released);
    }
    return -1;
}

fn span_coordinate(x: vec3<f32>, normal: vec3<f32>, start: f32, end: f32) -> f32 {
    return (dot(x, normal) - start) / (end - start);
}

fn inside_box(x: vec3<f32>, center: vec3<f32>, half: vec3<f32>) -> bool {
    let d = abs(x - center) - half;
    return max(max(d.x, d.y), d.z) < 0.0;
}

fn apply_grid(b: Boundary, n: vec3<u32>, node: vec3<u32>, x: vec3<f32>, dx: f32, time: f32, v0: vec3<f32>) -> vec3<f32> {
    var v = v0;
    switch b.kind {
        case GRID_WALLS: {
            for (var axis = 0; axis < 3; axis++) {
                var normal = vec3<f32>(0.0);
                if node[axis] < b.count {
                    normal[axis] = 1.0;
                } else if node[axis] + b.count >= n[axis] {
                    normal[axis] = -1.0;
                } else {
                    continue;
                }
                v = apply_surface(b.surface, b.friction, normal, v);
            }
        }
        case GRID_HALF_SPACE: {
            if in_window(time, b.d.x, b.d.y) {
                let p = b.a.xyz + b.c.xyz * (time - b.d.x);
                if dot(x - p, b.b.xyz) < 0.0 {
                    v = apply_surface(b.surface, b.friction, b.b.xyz, v - b.c.xyz) + b.c.xyz;
                }
            }
        }
        case GRID_SPHERE: {
            if in_window(time, b.d.x, b.d.y) {
                let radius = b.a.w;
                let d = x - (b.a.xyz + b.c.xyz * (time - b.d.x));
                let d2 = dot(d, d);
                if d2 < radius * radius {
                    let len = sqrt(d2);
                    if len > 1e-6 * radius {
                        v = apply_surface(b.surface, b.friction, d / len, v - b.c.xyz) + b.c.xyz;
                    } else {
                        v = b.c.xyz;
                    }
                }
            }
        }
        case GRID_CUBOID: {
            if in_window(time, b.d.x, b.d.y) {
                if inside_box(x, b.a.xyz + b.c.xyz * (time - b.d.x), b.b.xyz) {
                    v = b.c.xyz;
                }
            }
        }
        default: {
            let released = released_layers(b.count, b.d.x, b.d.y, time);
            if released >= 0 {
                let normal = b.b.xyz;
                let reach = 1.51 * dx * (abs(normal.x) + abs(normal.y) + abs(normal.z));
                let margin = reach / abs(b.a.y - b.a.x);
                let u = span_coordinate(x, normal, b.a.x, b.a.y);
                if u >= f32(released) / f32(b.count) - margin && u <= 1.0 + margin {
                    v = vec3<f32>(0.0);
                }
            }
        }
    }
    return v;
}

fn cross_matrix(a: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(0.0, a.z, -a.y), vec3<f32>(-a.z, 0.0, a.x), vec3<f32>(a.y, -a.x, 0.0));
}

fn impulse_active(start: f32, substeps: u32, time: f32, dt: f32) -> bool {
    let k = (time - start) / dt;
    return k >= -0.5 && k < f32(substeps) - 0.5;
}

// Applies one particle condition to (v, C) of a particle at x with mass m.
fn apply_particle(
    b: Boundary,
    x: vec3<f32>,
    m: f32,
    v: ptr<function, vec3<f32>>,
    c: ptr<function, mat3x3<f32>>,
    time: f32,
    dt: f32,
) {
    switch b.kind {
        case PARTICLE_IMPULSE: {
            if impulse_active(b.d.x, b.count, time, dt) && m > 0.0 && inside_box(x, b.a.xyz, b.b.xyz) {
                *v = *v + b.c.xyz / m * dt;
            }
        }
        case PARTICLE_KICK: {
            if impulse_active(b.d.x, b.count, time, dt) && inside_box(x, b.a.xyz, b.b.xyz) {
                *v = *v + b.c.xyz * dt;
            }
        }
        case PARTICLE_TRANSLATION: {
            if in_window(time, b.d.x, b.d.y) {
                if inside_box(x, b.a.xyz + b.c.xyz * (time - b.d.x), b.b.xyz) {
                    *v = b.c.xyz;
                    *c = mat3x3<f32>();
                }
            }
        }
        case PARTICLE_ROTATION: {
            if in_window(time, b.d.x, b.d.y) {
                let axis = b.b.xyz;
                let radius = b.c.x;
                let half_height = b.c.y;
                let angular = b.c.z;
                let translation = b.c.w;
                let p = b.a.xyz + (translation * (time - b.d.x)) * axis;
                let offset = x - p;
                let h = dot(offset, axis);
                let radial = offset - h * axis;
                if abs(h) < half_height && dot(radial, radial) < radius * radius {
                    *v = angular * cross(axis, offset) + translation * axis;
                    *c = cross_matrix(angular * axis);
                }
            }
        }
        default: {
            let released = released_layers(b.count, b.d.x, b.d.y, time);
            if released >= 0 {
                let u = span_coordinate(x, b.b.xyz, b.a.x, b.a.y);
                if u >= 0.0 && u <= 1.0 {
                    let layer = min(u32(floor(u * f32(b.count))), b.count - 1u);
                    if i32(layer) >= released {
                        *v = vec3<f32>(0.0);
                        *c = mat3x3<f32>();
                    }
                }
            }
        }
    }
}

// The frame buffer: the substep in the frame, the frame's substeps, then each substep's
// start time (f32 bits).
const FRAME_SUBSTEP: u32 = 0u;
const FRAME_SUBSTEPS: u32 = 1u;
const FRAME_TIMES: u32 = 2u;
