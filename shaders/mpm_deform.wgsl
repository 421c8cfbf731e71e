// A frame's deformed Gaussians, by particle id, in the host's layout (DeformedGaussians::fill):
// the position, the covariance F A⁰ Fᵀ (or the incremental state's) as six numbers, and the
// harmonics' rotation polar(F) = U Vᵀ (or the incremental R) as nine, by columns. Only these
// cross to the host each frame, not the particle state. Like the particle arrays, each output
// holds at most 16 bytes a Gaussian: the covariance in two arrays (xx, xy, xz | yy, yz, zz),
// the rotation in three (its columns); the host interleaves them.

struct DeformParams {
    count: u32,
    gaussians: u32,
    incremental: u32,
    row_threads: u32,
}

@group(0) @binding(0) var<uniform> d: DeformParams;
@group(0) @binding(1) var<storage, read> pos: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> f0: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> f1: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> f2: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> aux: array<vec4<u32>>;
// The rest covariances by id, as the outputs: xx, xy, xz | yy, yz, zz.
@group(0) @binding(6) var<storage, read> rest0: array<f32>;
@group(0) @binding(7) var<storage, read> rest1: array<f32>;
@group(0) @binding(8) var<storage, read> k0: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read> k1: array<vec4<f32>>;
@group(0) @binding(10) var<storage, read> k2: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read> k3: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read_write> out_positions: array<f32>;
@group(0) @binding(13) var<storage, read_write> out_cov0: array<f32>;
@group(0) @binding(14) var<storage, read_write> out_cov1: array<f32>;
@group(0) @binding(15) var<storage, read_write> out_rot0: array<f32>;
@group(0) @binding(16) var<storage, read_write> out_rot1: array<f32>;
@group(0) @binding(17) var<storage, read_write> out_rot2: array<f32>;

fn symmetric(xx: f32, xy: f32, xz: f32, yy: f32, yz: f32, zz: f32) -> mat3x3<f32> {
    return mat3x3<f32>(vec3<f32>(xx, xy, xz), vec3<f32>(xy, yy, yz), vec3<f32>(xz, yz, zz));
}

@compute @workgroup_size(64)
fn deform_gaussians(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = linear_id(gid, d.row_threads);
    if i >= d.count {
        return;
    }
    let id = aux[i].w;
    if id >= d.gaussians {
        return;
    }
    var a: mat3x3<f32>;
    var r: mat3x3<f32>;
    if d.incremental == 1u {
        let r0 = k0[id];
        let r1 = k1[id];
        let r2 = k2[id];
        a = kin_covariance(r0, r1, r2, k3[id]);
        r = kin_rotation(r0, r1, r2);
    } else {
        let f = columns(f0[i], f1[i], f2[i]);
        let b = id * 3u;
        let a0 = symmetric(rest0[b], rest0[b + 1u], rest0[b + 2u], rest1[b], rest1[b + 1u], rest1[b + 2u]);
        a = f * a0 * transpose(f);
        let svd = svd3(f);
        r = svd.u * transpose(svd.v);
    }
    let o = id * 3u;
    let x = pos[i].xyz;
    let cov0 = vec3<f32>(a[0].x, a[1].x, a[2].x);
    let cov1 = vec3<f32>(a[1].y, a[2].y, a[2].z);
    for (var j = 0u; j < 3u; j++) {
        out_positions[o + j] = x[j];
        out_cov0[o + j] = cov0[j];
        out_cov1[o + j] = cov1[j];
        out_rot0[o + j] = r[0][j];
        out_rot1[o + j] = r[1][j];
        out_rot2[o + j] = r[2][j];
    }
}
