// Stage 1 of the GPU rasteriser, one thread per Gaussian: 3DGS `preprocessCUDA` as the CPU
// reference (`render::rasterize::project`) writes it, step for step and in the same float order,
// so the two agree to the last bits wherever the GPU's exp/log/sqrt do.
//
// Out per Gaussian i: its splat (three vec4), tile rectangle, tile count (0 when culled), the
// depth sort key (0xffffffff when culled) and i itself as the sort value. Counters: visible and
// non-finite Gaussians.

struct Params {
    // Columns of the world-to-camera rotation, then translation (w unused).
    rot0: vec4<f32>,
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    translation: vec4<f32>,
    // Camera centre in the world (w unused).
    position: vec4<f32>,
    // fx, fy, cx, cy
    intrinsics: vec4<f32>,
    // lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos
    limits: vec4<f32>,
    near_plane: f32,
    count: u32,
    sh_degree: u32,
    // SH coefficients a Gaussian holds ((degree + 1)², RGB each).
    sh_coeffs: u32,
    tiles_x: u32,
    tiles_y: u32,
    has_rotations: u32,
    // Threads per row of the 2D dispatch grid.
    row_threads: u32,
    // Index of this dispatch's first Gaussian: a scene whose inputs exceed one binding is
    // projected in chunks, each reading windows of the inputs (local index j) and writing the
    // outputs at first + j. `count` is the chunk's length.
    first: u32,
    // Nonzero: opacities compensated for the dilation (`project::compensation`).
    antialiased: u32,
    dilation: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> positions: array<f32>;
@group(0) @binding(2) var<storage, read> covariances: array<f32>;
@group(0) @binding(3) var<storage, read> opacities: array<f32>;
@group(0) @binding(4) var<storage, read> sh: array<f32>;
@group(0) @binding(5) var<storage, read> rotations: array<f32>;
// The splat in three arrays, so that none holds more than 16 bytes a Gaussian: (x, y,
// opacity, depth), (conic a, b, c, power_min), (r, g, b, 0).
@group(0) @binding(6) var<storage, read_write> splat_a: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> splat_b: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> splat_c: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read_write> rects: array<vec4<u32>>;
@group(0) @binding(10) var<storage, read_write> tile_counts: array<u32>;
@group(0) @binding(11) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(12) var<storage, read_write> indices: array<u32>;
// [visible, non_finite]
@group(0) @binding(13) var<storage, read_write> counters: array<atomic<u32>>;

const ALPHA_MIN: f32 = 0.003921569; // 1 / 255
const TILE: f32 = 16.0;

const C0: f32 = 0.28209479177387814;
const C1: f32 = 0.4886025119029199;
const C2_0: f32 = 1.0925484305920792;
const C2_1: f32 = -1.0925484305920792;
const C2_2: f32 = 0.31539156525252005;
const C2_3: f32 = -1.0925484305920792;
const C2_4: f32 = 0.5462742152960396;
const C3_0: f32 = -0.5900435899266435;
const C3_1: f32 = 2.890611442640554;
const C3_2: f32 = -0.4570457994644658;
const C3_3: f32 = 0.3731763325901154;
const C3_4: f32 = -0.4570457994644658;
const C3_5: f32 = 1.445305721320277;
const C3_6: f32 = -0.5900435899266435;

// By the bits: compilers may assume that NaN and infinity never occur in float comparisons.
fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

fn finite3(v: vec3<f32>) -> bool {
    return finite(v.x) && finite(v.y) && finite(v.z);
}

// M·v as glam sums it: column by column.
fn mul3(c0: vec3<f32>, c1: vec3<f32>, c2: vec3<f32>, v: vec3<f32>) -> vec3<f32> {
    return c0 * v.x + c1 * v.y + c2 * v.z;
}

fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn coeff(base: u32, k: u32) -> vec3<f32> {
    let o = base + k * 3u;
    return vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
}

// `render::sh::eval_sh`: same terms, signs and grouping as 3DGS `computeColorFromSH`.
fn eval_sh(degree: u32, base: u32, dir: vec3<f32>) -> vec3<f32> {
    var result = C0 * coeff(base, 0u);
    if degree > 0u {
        let x = dir.x;
        let y = dir.y;
        let z = dir.z;
        result = result - C1 * y * coeff(base, 1u) + C1 * z * coeff(base, 2u) - C1 * x * coeff(base, 3u);
        if degree > 1u {
            let xx = x * x;
            let yy = y * y;
            let zz = z * z;
            let xy = x * y;
            let yz = y * z;
            let xz = x * z;
            result = result + C2_0 * xy * coeff(base, 4u) + C2_1 * yz * coeff(base, 5u)
                + C2_2 * (2.0 * zz - xx - yy) * coeff(base, 6u) + C2_3 * xz * coeff(base, 7u)
                + C2_4 * (xx - yy) * coeff(base, 8u);
            if degree > 2u {
                result = result + C3_0 * y * (3.0 * xx - yy) * coeff(base, 9u)
                    + C3_1 * xy * z * coeff(base, 10u)
                    + C3_2 * y * (4.0 * zz - xx - yy) * coeff(base, 11u)
                    + C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * coeff(base, 12u)
                    + C3_4 * x * (4.0 * zz - xx - yy) * coeff(base, 13u)
                    + C3_5 * z * (xx - yy) * coeff(base, 14u)
                    + C3_6 * x * (xx - 3.0 * yy) * coeff(base, 15u);
            }
        }
    }
    return result;
}

// 3DGS `getRect` with the CPU's truncation and clamping.
fn tile_lo(v: f32, radius: f32, n: u32) -> u32 {
    return u32(clamp(i32((v - radius) / TILE), 0, i32(n)));
}

fn tile_hi(v: f32, radius: f32, n: u32) -> u32 {
    return u32(clamp(i32((v + radius + TILE - 1.0) / TILE), 0, i32(n)));
}

fn cull(i: u32, non_finite: bool) {
    tile_counts[i] = 0u;
    depth_keys[i] = 0xffffffffu;
    if non_finite {
        atomicAdd(&counters[1], 1u);
    }
}

@compute @workgroup_size(256)
fn project(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.y * p.row_threads + gid.x;
    if j >= p.count {
        return;
    }
    let i = p.first + j;
    indices[i] = i;
    let pos = vec3<f32>(positions[3u * j], positions[3u * j + 1u], positions[3u * j + 2u]);
    let c = 6u * j;
    let cxx = covariances[c];
    let cxy = covariances[c + 1u];
    let cxz = covariances[c + 2u];
    let cyy = covariances[c + 3u];
    let cyz = covariances[c + 4u];
    let czz = covariances[c + 5u];
    let opacity_in = opacities[j];
    let r0 = p.rot0.xyz;
    let r1 = p.rot1.xyz;
    let r2 = p.rot2.xyz;
    let t = mul3(r0, r1, r2, pos) + p.translation.xyz;
    let cov_finite = finite(cxx) && finite(cxy) && finite(cxz) && finite(cyy) && finite(cyz) && finite(czz);
    if !(finite3(t) && finite(opacity_in) && cov_finite) {
        cull(i, true);
        return;
    }
    if !(t.z > p.near_plane && opacity_in >= ALPHA_MIN) {
        cull(i, false);
        return;
    }

    // EWA (`ViewProjection::ewa`), the mean's x/z and y/z clamped as gsplat does.
    let fx = p.intrinsics.x;
    let fy = p.intrinsics.y;
    let rx = t.x / t.z;
    let ry = t.y / t.z;
    let txtz = min(max(rx, -p.limits.x), p.limits.y);
    let tytz = min(max(ry, -p.limits.z), p.limits.w);
    let tx = txtz * t.z;
    let ty = tytz * t.z;
    let tz2 = t.z * t.z;
    let j0 = vec3<f32>(fx / t.z, 0.0, -(fx * tx) / tz2);
    let j1 = vec3<f32>(0.0, fy / t.z, -(fy * ty) / tz2);
    // Wᵀ's columns are the rows of W.
    let w0 = vec3<f32>(r0.x, r1.x, r2.x);
    let w1 = vec3<f32>(r0.y, r1.y, r2.y);
    let w2 = vec3<f32>(r0.z, r1.z, r2.z);
    let m0 = mul3(w0, w1, w2, j0);
    let m1 = mul3(w0, w1, w2, j1);
    let s0c = vec3<f32>(cxx, cxy, cxz);
    let s1c = vec3<f32>(cxy, cyy, cyz);
    let s2c = vec3<f32>(cxz, cyz, czz);
    let s0 = mul3(s0c, s1c, s2c, m0);
    let s1 = mul3(s0c, s1c, s2c, m1);
    let cov_xx = dot3(m0, s0) + p.dilation;
    let cov_xy = dot3(m0, s1);
    let cov_yy = dot3(m1, s1) + p.dilation;

    let det = cov_xx * cov_yy - cov_xy * cov_xy;
    if !finite(det) {
        cull(i, true);
        return;
    }
    if det <= 0.0 {
        cull(i, false);
        return;
    }
    // `project::compensation`: √(det of the undilated covariance / det), 0 when degenerate.
    var opacity = opacity_in;
    if p.antialiased != 0u {
        let raw = (cov_xx - p.dilation) * (cov_yy - p.dilation) - cov_xy * cov_xy;
        opacity = opacity_in * sqrt(max(raw / det, 0.0));
    }
    if !(opacity >= ALPHA_MIN) {
        cull(i, false);
        return;
    }
    let det_inv = 1.0 / det;
    let conic_a = cov_yy * det_inv;
    let conic_b = -cov_xy * det_inv;
    let conic_c = cov_xx * det_inv;
    let mid = 0.5 * (cov_xx + cov_yy);
    let lambda1 = mid + sqrt(max(mid * mid - det, 0.1));
    let lambda2 = mid - sqrt(max(mid * mid - det, 0.1));
    let radius = ceil(3.0 * sqrt(max(lambda1, lambda2)));
    if !(finite(radius) && finite(conic_a) && finite(conic_b) && finite(conic_c)) {
        cull(i, true);
        return;
    }

    let x = fx * t.x / t.z + p.intrinsics.z - 0.5;
    let y = fy * t.y / t.z + p.intrinsics.w - 0.5;
    let x0 = tile_lo(x, radius, p.tiles_x);
    let y0 = tile_lo(y, radius, p.tiles_y);
    let x1 = max(tile_hi(x, radius, p.tiles_x), x0);
    let y1 = max(tile_hi(y, radius, p.tiles_y), y0);
    if x0 == x1 || y0 == y1 {
        cull(i, false);
        return;
    }

    let d = pos - p.position.xyz;
    var dir = d * (1.0 / sqrt(dot3(d, d)));
    if p.has_rotations != 0u {
        let r = 9u * j;
        // d' = Rᵀ d: the dot products of d with R's columns.
        let c0 = vec3<f32>(rotations[r], rotations[r + 1u], rotations[r + 2u]);
        let c1 = vec3<f32>(rotations[r + 3u], rotations[r + 4u], rotations[r + 5u]);
        let c2 = vec3<f32>(rotations[r + 6u], rotations[r + 7u], rotations[r + 8u]);
        dir = vec3<f32>(dot3(c0, dir), dot3(c1, dir), dot3(c2, dir));
    }
    let raw = eval_sh(p.sh_degree, j * p.sh_coeffs * 3u, dir);
    if !finite3(raw) {
        cull(i, true);
        return;
    }
    let rgb = max(raw + 0.5, vec3<f32>(0.0));
    let power_min = log(ALPHA_MIN / opacity) - 0.01;

    splat_a[i] = vec4<f32>(x, y, opacity, t.z);
    splat_b[i] = vec4<f32>(conic_a, conic_b, conic_c, power_min);
    splat_c[i] = vec4<f32>(rgb, 0.0);
    rects[i] = vec4<u32>(x0, y0, x1, y1);
    let tiles = (x1 - x0) * (y1 - y0);
    tile_counts[i] = tiles;
    // Depths here are > near_plane > 0, so the float bits order as the floats do.
    depth_keys[i] = bitcast<u32>(t.z);
    atomicAdd(&counters[0], 1u);
    // The scan sums the tile counts in u32, which wraps past 2³² entries (half a million
    // splats over a whole 1080p image). The large splats' counts, in 256s and rounded down, make
    // a bound that does not: total ≤ 256 · counters[2] + 255 · visible. Only splats of 256 tiles
    // or more add to it, so it costs few atomics.
    if tiles >= 256u {
        atomicAdd(&counters[2], tiles >> 8u);
    }
}
